//! Inputs of the matching network for one proposal: the crop centred on the proposal center
//! and scaled to model diameters, the same pyramid and superpoint graph as focusing (with the
//! geodesic embedding on both sides, which both mask heads read), and for every level-1 point
//! its parent superpoint, which groups the fine points into the patches that point matching
//! works on.
//!
//! Training samples are written with this code (`focusreg train-match-data`) and
//! serving builds its inputs with it, so both see the same numbers.

use nalgebra::{Point3, Vector3};

use super::config::FocusNetConfig;
use super::inputs::{NetInputs, build};
use crate::geometry::kdtree::KdIndex;

/// One side of the matching network: pyramid + graph + level-1 parents.
#[derive(Debug, Clone, PartialEq)]
pub struct MatchSide {
    pub inputs: NetInputs,
    /// For each level-1 point, the index of its nearest level-2 node.
    pub up_1: Vec<i64>,
}

impl MatchSide {
    /// Builds one side from points already in the frame and units the network expects.
    pub fn build(points: &[Point3<f32>], cfg: &FocusNetConfig) -> Option<Self> {
        let inputs = build(points, cfg, true)?;
        let up_1 = parents(&inputs.levels[1].points, inputs.nodes());
        Some(Self { inputs, up_1 })
    }

    pub fn level(&self, l: usize) -> &[Point3<f32>] {
        &self.inputs.levels[l].points
    }
}

/// For each fine point, the index of the nearest coarse point (ties: the k-d tree's order).
pub fn parents(fine: &[Point3<f32>], coarse: &[Point3<f32>]) -> Vec<i64> {
    let index = KdIndex::new(coarse);
    fine.iter().map(|p| index.nearest(p).map_or(0, |n| n.index as i64)).collect()
}

/// Scene points (metres) of a crop, moved to the crop center and scaled to model diameters.
pub fn crop_frame(points: &[Point3<f32>], center: &Point3<f64>, diameter: f64) -> Vec<Point3<f32>> {
    let s = 1.0 / diameter;
    points
        .iter()
        .map(|p| {
            let v: Vector3<f64> = (p.cast::<f64>() - center) * s;
            Point3::new(v.x as f32, v.y as f32, v.z as f32)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parents_are_nearest_nodes() {
        let coarse = [Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0)];
        let fine = [Point3::new(0.1, 0.0, 0.0), Point3::new(0.9, 0.1, 0.0), Point3::new(0.45, 0.0, 0.0)];
        assert_eq!(parents(&fine, &coarse), vec![0, 1, 0]);
    }

    #[test]
    fn crop_frame_centres_and_scales() {
        let c = Point3::new(1.0, 2.0, 3.0);
        let out = crop_frame(&[Point3::new(1.1, 2.0, 2.8)], &c, 0.1);
        assert!((out[0] - Point3::new(1.0, 0.0, -2.0)).norm() < 1e-5);
    }

    #[test]
    fn a_side_has_one_parent_per_level_1_point() {
        let cfg = FocusNetConfig::default();
        // A 1 x 1 diameter patch of a plane on the level-0 grid.
        let pts: Vec<Point3<f32>> =
            (0..400).map(|i| Point3::new((i % 20) as f32 * 0.05, (i / 20) as f32 * 0.05, 0.0)).collect();
        let side = MatchSide::build(&pts, &cfg).unwrap();
        assert_eq!(side.up_1.len(), side.level(1).len());
        let n2 = side.inputs.nodes().len() as i64;
        assert!(side.up_1.iter().all(|&u| (0..n2).contains(&u)));
        assert!(side.inputs.graph.geodesic.is_some());
    }
}
