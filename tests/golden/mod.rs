//! Helpers of the parity tests against golden data exported by `train/`.
#![allow(dead_code)]

use std::path::Path;

use focusreg::learned::inputs::NetInputs;
use focusreg::learned::npy::Array;

pub fn f32s(dir: &Path, name: &str) -> Array<f32> {
    Array::<f32>::read(&dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

pub fn i64s(dir: &Path, name: &str) -> Array<i64> {
    Array::<i64>::read(&dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// The same pyramid, neighbour tables and graph quantities (floats within rounding).
pub fn assert_same_inputs(a: &NetInputs, b: &NetInputs) {
    assert_eq!(a.levels.len(), b.levels.len());
    for (x, y) in a.levels.iter().zip(&b.levels) {
        assert_eq!(x.len(), y.len(), "level sizes");
        let d = x.points.iter().zip(&y.points).map(|(p, q)| (p - q).norm()).fold(0.0, f32::max);
        assert!(d < 1e-5, "level points differ by {d}");
        assert_eq!(x.neighbors, y.neighbors);
    }
    for (x, y) in a.pools.iter().zip(&b.pools) {
        assert_eq!(x.indices, y.indices);
    }
    assert_eq!(a.graph.knn, b.graph.knn);
    assert!(max_abs_diff(&a.graph.dist, &b.graph.dist) < 1e-5);
    assert!(max_abs_diff(&a.graph.angle, &b.graph.angle) < 1e-4);
    match (&a.graph.geodesic, &b.graph.geodesic) {
        (Some(x), Some(y)) => assert!(max_abs_diff(x, y) < 1e-5),
        (None, None) => {}
        _ => panic!("geodesic present on one side only"),
    }
}
