//! Training targets of the matching network for one crop: which crop points belong to the
//! target instance (the instance mask, at levels 1 and 2) and the ground-truth pose from the
//! model frame to the crop frame (both in model diameters). The overlap mask and the
//! correspondences follow from these and are derived by the training code.

use nalgebra::Point3;

use super::match_inputs::MatchSide;
use crate::geometry::Pose;
use crate::geometry::kdtree::KdIndex;

/// Targets of one crop.
#[derive(Debug, Clone, PartialEq)]
pub struct MatchTargets {
    /// 1.0 where a level-1 point is on the instance.
    pub inst_1: Vec<f32>,
    /// 1.0 where a level-2 node is on the instance.
    pub inst_2: Vec<f32>,
    /// Model (diameters, CAD frame) -> crop (diameters, centred), row-major 4 x 4.
    pub gt_pose: [f32; 16],
}

/// Labels the crop's pyramid points by their nearest crop point (`crop` in the crop frame,
/// `on_instance` per crop point) and expresses `pose` (model -> camera, metres) in the frames
/// the network works in.
pub fn match_targets(
    crop: &[Point3<f32>],
    on_instance: &[bool],
    side: &MatchSide,
    pose: &Pose,
    center: &Point3<f64>,
    diameter: f64,
) -> MatchTargets {
    let index = KdIndex::new(crop);
    let label = |pts: &[Point3<f32>]| -> Vec<f32> {
        pts.iter()
            .map(|p| index.nearest(p).map_or(0.0, |n| if on_instance[n.index] { 1.0 } else { 0.0 }))
            .collect()
    };
    // x_crop = (R (d x_m) + t - c) / d = R x_m + (t - c) / d.
    let r = pose.rotation.to_rotation_matrix();
    let t = (pose.translation.vector - center.coords) / diameter;
    let mut gt_pose = [0.0f32; 16];
    for i in 0..3 {
        for j in 0..3 {
            gt_pose[i * 4 + j] = r[(i, j)] as f32;
        }
        gt_pose[i * 4 + 3] = t[i] as f32;
    }
    gt_pose[15] = 1.0;
    MatchTargets { inst_1: label(side.level(1)), inst_2: label(side.inputs.nodes()), gt_pose }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learned::FocusNetConfig;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    #[test]
    fn labels_follow_the_nearest_crop_point_and_the_pose_maps_model_to_crop() {
        let cfg = FocusNetConfig::default();
        // Two plane patches 0.5 diameters apart; the left one is the instance.
        let crop: Vec<Point3<f32>> = (0..800)
            .map(|i| {
                let (k, side) = (i % 400, i / 400);
                Point3::new((k % 20) as f32 * 0.02 + side as f32 * 0.9, (k / 20) as f32 * 0.02, 0.0)
            })
            .collect();
        let on: Vec<bool> = (0..800).map(|i| i < 400).collect();
        let side = MatchSide::build(&crop, &cfg).unwrap();
        let pose = Pose::from_parts(
            Translation3::new(0.3, 0.2, 1.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.4),
        );
        let (center, d) = (Point3::new(0.25, 0.2, 1.0), 0.05);
        let t = match_targets(&crop, &on, &side, &pose, &center, d);
        for (p, &l) in side.inputs.nodes().iter().zip(&t.inst_2) {
            assert_eq!(l == 1.0, p.x < 0.6, "{p:?}");
        }
        // A model point m (diameters) goes to (pose (d m) - c) / d.
        let m = Point3::new(0.1f64, -0.2, 0.3);
        let want = (pose * (m * d) - center) / d;
        let g = &t.gt_pose;
        for i in 0..3 {
            let got = g[i * 4] as f64 * m.x
                + g[i * 4 + 1] as f64 * m.y
                + g[i * 4 + 2] as f64 * m.z
                + g[i * 4 + 3] as f64;
            assert!((got - want[i]).abs() < 1e-5);
        }
    }
}
