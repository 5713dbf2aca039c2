//! One pose per placed part: a symmetric part (a nut, a gear) looks the same under several
//! poses, and which one registration ends on depends on the scan's last bits. A picker that
//! grasps by the pose wants the same one every time, so among the equivalent poses the one
//! returned is the one whose model z axis is closest to a reference direction (the base's +z,
//! or toward the camera), ties broken by the model x axis closest to the frame's +x.

use nalgebra::Vector3;

use crate::geometry::transform::Pose;

/// Equivalent poses whose z axes are closer than this (cosine of 5 degrees) count as one
/// alignment: the turns about the part's own axis give the same z axis up to the search's
/// precision (its angles are refined to 0.1 degree), and must be told apart by x instead, or
/// that residue would pick among them.
const SAME_AXIS: f64 = 0.996_194_698;

/// The canonical one of `pose * s` over `symmetries` (model-frame transforms; the identity
/// need not be listed): the model z axis closest to `up`, then among the poses sharing that
/// axis, the model x axis closest to `across`. Both are unit directions of the output frame.
pub fn canonical_pose(pose: &Pose, symmetries: &[Pose], up: &Vector3<f64>, across: &Vector3<f64>) -> Pose {
    let axis = |p: &Pose, k: usize| p.rotation.to_rotation_matrix().matrix().column(k).into_owned();
    let candidates: Vec<Pose> = std::iter::once(*pose).chain(symmetries.iter().map(|s| pose * s)).collect();
    let best = |set: &mut dyn Iterator<Item = &Pose>, k: usize, dir: &Vector3<f64>| {
        *set.max_by(|a, b| axis(a, k).dot(dir).total_cmp(&axis(b, k).dot(dir))).expect("the pose itself")
    };
    let z_best = axis(&best(&mut candidates.iter(), 2, up), 2);
    best(&mut candidates.iter().filter(|p| axis(p, 2).dot(&z_best) >= SAME_AXIS), 0, across)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Translation3, UnitQuaternion};

    /// A hexagonal nut's group about its z axis through `c`, and the flip about x.
    fn nut_symmetries(c: Point3<f64>) -> Vec<Pose> {
        let about_c = |r: UnitQuaternion<f64>| {
            Translation3::from(c.coords)
                * Pose::from_parts(Translation3::identity(), r)
                * Translation3::from(-c.coords)
        };
        let mut out = Vec::new();
        for k in 0..6 {
            let turn =
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), k as f64 * std::f64::consts::FRAC_PI_3);
            out.push(about_c(turn));
            out.push(about_c(
                turn * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
            ));
        }
        out
    }

    #[test]
    fn every_equivalent_pose_gives_the_same_canonical_one() {
        let c = Point3::new(0.001, -0.002, 0.003);
        let syms = nut_symmetries(c);
        let pose = Pose::from_parts(
            Translation3::new(0.1, 0.2, 0.5),
            UnitQuaternion::from_euler_angles(0.4, -0.7, 1.9),
        );
        let (up, across) = (Vector3::new(0.0, 0.0, -1.0), Vector3::x());
        let want = canonical_pose(&pose, &syms, &up, &across);
        for s in &syms {
            let got = canonical_pose(&(pose * s), &syms, &up, &across);
            assert!((got.to_homogeneous() - want.to_homogeneous()).abs().max() < 1e-9);
        }
        // It places the part where the given pose does (the center is fixed by every symmetry).
        assert!((want * c - pose * c).norm() < 1e-12);
        // Its z axis points up as far as the group allows.
        let z = want.rotation * Vector3::z();
        assert!(z.dot(&up) >= (pose.rotation * Vector3::z()).dot(&up).abs() - 1e-12);
        // Without symmetries the pose is returned as it is.
        assert_eq!(canonical_pose(&pose, &[], &up, &across), pose);
    }
}
