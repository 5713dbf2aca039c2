//! Property tests (proptest) of the geometry kernels against brute-force versions written
//! here: voxel grid, k nearest neighbours and radius search, DBSCAN, weighted Procrustes.
//! Inputs include duplicates, collinear and coplanar sets and tiny sizes, which is where
//! the seeded random tests in `src/geometry` rarely go.

use focusreg::geometry::dbscan::dbscan;
use focusreg::geometry::kdtree::KdIndex;
use focusreg::geometry::procrustes::weighted_procrustes;
use focusreg::geometry::transform::{Pose, transform_points};
use focusreg::geometry::voxel::{grid_origin, voxel_grid_indexed};
use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;

fn point(r: f32) -> impl Strategy<Value = Point3<f32>> {
    (-r..r, -r..r, -r..r).prop_map(|(x, y, z)| Point3::new(x, y, z))
}

/// Random clouds with some exact duplicates and, half the time, all on the plane z = 0.3.
fn cloud(max: usize) -> impl Strategy<Value = Vec<Point3<f32>>> {
    (prop::collection::vec(point(2.0), 1..max), any::<bool>(), 0usize..5).prop_map(|(mut pts, flat, dups)| {
        if flat {
            pts.iter_mut().for_each(|p| p.z = 0.3);
        }
        for k in 0..dups.min(pts.len()) {
            let p = pts[k];
            pts.push(p);
        }
        pts
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    /// One output per occupied cell of the KPConv grid, at the mean of its points, in order of
    /// first occurrence; `cell_of` and `counts` agree with the grouping.
    #[test]
    fn voxel_grid_matches_brute_force(pts in cloud(300), dl in 0.05f64..1.0) {
        let g = voxel_grid_indexed(&pts, dl);
        let origin = grid_origin(&pts, dl);
        let key = |p: &Point3<f32>| {
            [0, 1, 2].map(|k| ((p[k] as f64 - origin[k]) / dl).floor() as i64)
        };
        let mut cells: Vec<([i64; 3], Vec<usize>)> = Vec::new();
        for (i, p) in pts.iter().enumerate() {
            let k = key(p);
            match cells.iter_mut().find(|(c, _)| *c == k) {
                Some((_, members)) => members.push(i),
                None => cells.push((k, vec![i])),
            }
        }
        prop_assert_eq!(g.points.len(), cells.len());
        prop_assert_eq!(g.counts.iter().map(|&c| c as usize).sum::<usize>(), pts.len());
        for (cell, (_, members)) in cells.iter().enumerate() {
            let mean = members.iter().fold(Vector3::<f64>::zeros(), |a, &i| a + pts[i].coords.cast::<f64>())
                / members.len() as f64;
            prop_assert!((g.points[cell].coords.cast::<f64>() - mean).norm() < 1e-5);
            prop_assert_eq!(g.counts[cell] as usize, members.len());
            for &i in members {
                prop_assert_eq!(g.cell_of[i] as usize, cell);
            }
        }
    }

    /// k nearest neighbours have the brute-force distances, sorted; radius search finds
    /// exactly the points within the radius (up to float rounding at the boundary).
    #[test]
    fn knn_and_radius_match_brute_force(pts in cloud(200), q in point(2.5), k in 1usize..12, r in 0.0f32..2.0) {
        let idx = KdIndex::new(&pts);
        let mut brute: Vec<f32> = pts.iter().map(|p| (p - q).norm()).collect();
        brute.sort_by(f32::total_cmp);
        let got = idx.knn(&q, k);
        prop_assert_eq!(got.len(), k.min(pts.len()));
        for (g, want) in got.iter().zip(&brute) {
            prop_assert!((g.distance - want).abs() < 1e-5, "{:?} vs {}", g, want);
            prop_assert!(((pts[g.index] - q).norm() - g.distance).abs() < 1e-5);
        }
        prop_assert!(got.windows(2).all(|w| w[0].distance <= w[1].distance));
        let within = idx.within(&q, r);
        let mut unique = within.clone();
        unique.sort_unstable();
        unique.dedup();
        prop_assert_eq!(unique.len(), within.len(), "an index reported twice");
        for (i, p) in pts.iter().enumerate() {
            let d = (p - q).norm();
            if d < r - 1e-4 {
                prop_assert!(within.contains(&i), "point {} at {} missing (r = {})", i, d, r);
            } else if d > r + 1e-4 {
                prop_assert!(!within.contains(&i), "point {} at {} outside r = {}", i, d, r);
            }
        }
    }

    /// DBSCAN gives the labels of a brute-force implementation of the same conventions
    /// (core: at least `min_samples` within `eps`, itself included; clusters in discovery
    /// order by index; a border point joins the first cluster reaching it). Integer
    /// coordinates and a half-integer `eps` keep every distance clear of the boundary.
    #[test]
    fn dbscan_matches_brute_force(
        raw in prop::collection::vec((0i32..12, 0i32..12, 0i32..3), 1..120),
        eps_units in 1i32..3,
        min_samples in 1usize..6,
    ) {
        let pts: Vec<Point3<f32>> = raw.iter().map(|&(x, y, z)| Point3::new(x as f32, y as f32, z as f32)).collect();
        let eps = eps_units as f32 + 0.5;
        let n = pts.len();
        let nb: Vec<Vec<usize>> =
            (0..n).map(|i| (0..n).filter(|&j| (pts[i] - pts[j]).norm() <= eps).collect()).collect();
        let core: Vec<bool> = nb.iter().map(|v| v.len() >= min_samples).collect();
        let mut want: Vec<Option<u32>> = vec![None; n];
        let mut clusters = 0u32;
        for seed in 0..n {
            if want[seed].is_some() || !core[seed] {
                continue;
            }
            want[seed] = Some(clusters);
            let mut stack = vec![seed];
            while let Some(i) = stack.pop() {
                for &j in &nb[i] {
                    if want[j].is_none() {
                        want[j] = Some(clusters);
                        if core[j] {
                            stack.push(j);
                        }
                    }
                }
            }
            clusters += 1;
        }
        let (labels, count) = dbscan(&pts, eps, min_samples);
        prop_assert_eq!(count, clusters as usize);
        // Whole clusters are grown one at a time in seed order, so even a border point
        // reachable from two clusters has one right answer: the first cluster discovered.
        prop_assert_eq!(labels, want);
    }

    /// Procrustes recovers an exact rigid transform, and with noise and weights no nearby
    /// pose (a brute-force search around it) has a lower weighted cost.
    #[test]
    fn procrustes_recovers_and_is_optimal(
        src in prop::collection::vec(point(0.2), 3..60),
        axis in (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0),
        angle in -3.1f64..3.1,
        t in (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0),
        noise in prop::collection::vec((-0.003f32..0.003, -0.003f32..0.003, -0.003f32..0.003), 60),
        weights in prop::collection::vec(0.1f32..2.0, 60),
    ) {
        let axis = Vector3::new(axis.0, axis.1, axis.2);
        prop_assume!(axis.norm() > 0.1);
        // Well-spread sources: the rotation must be determined.
        let c = src.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / src.len() as f32;
        let spread = src.iter().map(|p| (p.coords - c).norm()).fold(0.0f32, f32::max);
        let cov = src.iter().fold(nalgebra::Matrix3::<f64>::zeros(), |a, p| {
            let d = (p.coords - c).cast::<f64>();
            a + d * d.transpose()
        });
        let eig = cov.symmetric_eigenvalues();
        prop_assume!(spread > 0.05 && eig.iter().all(|&e| e > 1e-4));
        let gt = Pose::from_parts(
            Translation3::new(t.0, t.1, t.2),
            UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle),
        );
        let dst = transform_points(&gt, &src);
        let est = weighted_procrustes(&src, &dst, None).expect("a pose");
        for (s, d) in src.iter().zip(&dst) {
            let p = est * s.cast::<f64>();
            prop_assert!((p - d.cast::<f64>()).norm() < 1e-4, "{:?} -> {:?}, want {:?}", s, p, d);
        }
        let noisy: Vec<Point3<f32>> =
            dst.iter().zip(&noise).map(|(p, n)| p + Vector3::new(n.0, n.1, n.2)).collect();
        let w = &weights[..src.len()];
        let est = weighted_procrustes(&src, &noisy, Some(w)).expect("a pose");
        let cost = |p: &Pose| -> f64 {
            src.iter().zip(&noisy).zip(w).map(|((s, d), &wi)| {
                wi as f64 * (p * s.cast::<f64>() - d.cast::<f64>()).norm_squared()
            }).sum()
        };
        let best = cost(&est);
        for ax in 0..3 {
            for sign in [-1.0, 1.0] {
                let mut a = Vector3::zeros();
                a[ax] = 1.0;
                let dr = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(a), sign * 2e-3);
                let mut dt = Vector3::zeros();
                dt[ax] = sign * 1e-4;
                for p in [
                    Pose::from_parts(est.translation, dr * est.rotation),
                    Pose::from_parts(Translation3::from(est.translation.vector + dt), est.rotation),
                ] {
                    prop_assert!(cost(&p) >= best - 1e-9, "a nearby pose is better: {} < {}", cost(&p), best);
                }
            }
        }
    }
}
