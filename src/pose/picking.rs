//! What a picker reads from a set of instances besides their poses: how much of each part the
//! scan shows, and how much of each part the other returned parts cover from the camera (the
//! part on top is free to grasp; one half under another is not).

use nalgebra::{Point3, Vector3};
use rustc_hash::FxHashMap;

use crate::geometry::transform::Pose;

/// Share of the model's surface samples that the scan supports: what of the part is seen (a
/// convex part seen from one side shows at most about half of itself).
pub fn visibility(supported: usize, samples: usize) -> f64 {
    if samples == 0 { 0.0 } else { (supported as f64 / samples as f64).min(1.0) }
}

/// A model's surface samples (with normals) placed by a pose.
#[derive(Debug, Clone, Copy)]
pub struct PosedSurface<'a> {
    /// Model -> camera frame, camera at the origin.
    pub pose: Pose,
    pub points: &'a [Point3<f32>],
    pub normals: &'a [Vector3<f32>],
}

/// For each posed surface (instances of one model or of several), the share of its
/// camera-facing samples behind another one's samples on the same line of sight (more than
/// a voxel nearer the camera): how much of it the others cover.
pub fn mutual_occlusion(parts: &[PosedSurface<'_>], voxel: f64) -> Vec<f64> {
    if parts.len() < 2 {
        return vec![0.0; parts.len()];
    }
    // Camera-facing samples of each pose, as (direction cell, depth).
    let facing: Vec<Vec<(Point3<f64>, f64)>> = parts
        .iter()
        .map(|part| {
            let pose = &part.pose;
            part.points
                .iter()
                .zip(part.normals)
                .filter_map(|(p, n)| {
                    let q = pose * p.cast::<f64>();
                    let m = pose.rotation * n.cast::<f64>();
                    (q.z > 0.0 && m.dot(&q.coords) < 0.0).then_some((q, q.coords.norm()))
                })
                .collect()
        })
        .collect();
    // Lines of sight on an angular grid one voxel wide at the parts' median depth.
    let mut depths: Vec<f64> = facing.iter().flatten().map(|(_, d)| *d).collect();
    if depths.is_empty() {
        return vec![0.0; parts.len()];
    }
    let mid = depths.len() / 2;
    let median = *depths.select_nth_unstable_by(mid, f64::total_cmp).1;
    let pitch = voxel / median.max(voxel);
    let cell = |q: &Point3<f64>| ((q.x / q.z / pitch).round() as i64, (q.y / q.z / pitch).round() as i64);
    // Per cell, the nearest depth of each pose that has a sample there.
    let mut nearest: FxHashMap<(i64, i64), Vec<(usize, f64)>> = FxHashMap::default();
    for (k, pts) in facing.iter().enumerate() {
        for (q, d) in pts {
            let e = nearest.entry(cell(q)).or_default();
            match e.iter_mut().find(|(j, _)| *j == k) {
                Some((_, best)) => *best = best.min(*d),
                None => e.push((k, *d)),
            }
        }
    }
    facing
        .iter()
        .enumerate()
        .map(|(k, pts)| {
            if pts.is_empty() {
                return 0.0;
            }
            let covered = pts
                .iter()
                .filter(|(q, d)| nearest[&cell(q)].iter().any(|(j, other)| *j != k && *other < d - voxel))
                .count();
            covered as f64 / pts.len() as f64
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Translation3;

    /// A square plate of samples facing the camera (normals -z), 2 cm wide.
    fn plate() -> (Vec<Point3<f32>>, Vec<Vector3<f32>>) {
        let mut p = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                p.push(Point3::new(i as f32 * 1e-3 - 0.01, j as f32 * 1e-3 - 0.01, 0.0));
            }
        }
        let n = vec![Vector3::new(0.0, 0.0, -1.0); p.len()];
        (p, n)
    }

    #[test]
    fn a_plate_half_under_another_is_half_covered_and_the_top_one_free() {
        let (p, n) = plate();
        let top = Pose::from_parts(Translation3::new(0.0, 0.0, 0.50), Default::default());
        // One centimetre behind and shifted by half its width.
        let under = Pose::from_parts(Translation3::new(0.01, 0.0, 0.51), Default::default());
        let apart = Pose::from_parts(Translation3::new(0.1, 0.0, 0.51), Default::default());
        let posed = |pose| PosedSurface { pose, points: &p, normals: &n };
        let occ = mutual_occlusion(&[posed(top), posed(under), posed(apart)], 1e-3);
        assert!(occ[0] < 0.01, "the top plate is covered by {}", occ[0]);
        assert!((occ[1] - 0.5).abs() < 0.1, "the lower plate is covered by {}", occ[1]);
        assert!(occ[2] < 0.01, "a plate beside them is covered by {}", occ[2]);
        assert_eq!(mutual_occlusion(&[posed(top)], 1e-3), vec![0.0]);
        assert_eq!(visibility(50, 200), 0.25);
        assert_eq!(visibility(1, 0), 0.0);
    }
}
