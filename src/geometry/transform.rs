//! Rigid transforms: conversion to and from the wire layout (16 row-major floats), error
//! measures used by the evaluator, and uniform random rotations.
//!
//! Poses are `Isometry3<f64>` mapping model coordinates to scene coordinates
//! (`p_scene = R p_model + t`), the convention of the bench ground truth.

use nalgebra::{Isometry3, Matrix3, Matrix4, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;

pub type Pose = Isometry3<f64>;

/// Error for a 16-float pose that is not a rigid transform.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    #[error("pose must have 16 numbers, got {0}")]
    WrongLength(usize),
    #[error("pose contains a non-finite number")]
    NonFinite,
    #[error("pose's last row must be [0, 0, 0, 1]")]
    NotAffine,
    #[error("pose's rotation part is not orthonormal with determinant +1 (error {0:.2e})")]
    NotRotation(f64),
}

/// Parses a row-major 4x4 rigid transform. The rotation is re-orthonormalised when it is within
/// `1e-3` of a rotation (values printed with 8 decimals are not exactly orthonormal).
pub fn pose_from_row_major(v: &[f64]) -> Result<Pose, PoseError> {
    if v.len() != 16 {
        return Err(PoseError::WrongLength(v.len()));
    }
    if v.iter().any(|x| !x.is_finite()) {
        return Err(PoseError::NonFinite);
    }
    if v[12].abs() > 1e-6 || v[13].abs() > 1e-6 || v[14].abs() > 1e-6 || (v[15] - 1.0).abs() > 1e-6 {
        return Err(PoseError::NotAffine);
    }
    let m = Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
    let err = (m.transpose() * m - Matrix3::identity()).abs().max();
    if err > 1e-3 || m.determinant() < 0.0 {
        return Err(PoseError::NotRotation(err));
    }
    // An orthonormal matrix is taken as it is (an iterative projection from the identity stops
    // ~1e-7 short on half-turns, which would move a camera pose's composition that much);
    // one merely close to a rotation is projected onto the nearest (polar factor of its SVD).
    let r = if err <= 1e-12 {
        Rotation3::from_matrix_unchecked(m)
    } else {
        let svd = m.svd(true, true);
        let (u, v_t) = (svd.u.expect("u asked for"), svd.v_t.expect("v_t asked for"));
        let mut d = Matrix3::identity();
        d[(2, 2)] = (u * v_t).determinant().signum();
        Rotation3::from_matrix_unchecked(u * d * v_t)
    };
    let rot = UnitQuaternion::from_rotation_matrix(&r);
    Ok(Isometry3::from_parts(Translation3::new(v[3], v[7], v[11]), rot))
}

/// Row-major 4x4 homogeneous matrix of a pose.
pub fn pose_to_row_major(p: &Pose) -> [f64; 16] {
    let m: Matrix4<f64> = p.to_homogeneous();
    let mut out = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            out[r * 4 + c] = m[(r, c)];
        }
    }
    out
}

/// Rotation error in degrees: the angle of `R_a^T R_b`.
pub fn rotation_error_deg(a: &Pose, b: &Pose) -> f64 {
    // The trace form is what the reference scorer computes; keep it for bit-level agreement.
    let ra = a.rotation.to_rotation_matrix();
    let rb = b.rotation.to_rotation_matrix();
    let tr = (ra.matrix().transpose() * rb.matrix()).trace();
    ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Translation error in metres.
pub fn translation_error(a: &Pose, b: &Pose) -> f64 {
    (a.translation.vector - b.translation.vector).norm()
}

/// Applies a pose to `f32` points.
pub fn transform_points(p: &Pose, pts: &[Point3<f32>]) -> Vec<Point3<f32>> {
    let m = p.to_homogeneous().cast::<f32>();
    let r = m.fixed_view::<3, 3>(0, 0).into_owned();
    let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    pts.iter().map(|q| Point3::from(r * q.coords + t)).collect()
}

/// Rotates `f32` vectors (normals) by the pose's rotation.
pub fn rotate_vectors(p: &Pose, v: &[Vector3<f32>]) -> Vec<Vector3<f32>> {
    let r = p.rotation.to_rotation_matrix().matrix().cast::<f32>();
    v.iter().map(|n| r * n).collect()
}

/// A rotation drawn uniformly from SO(3) (Shoemake's method).
pub fn random_rotation<R: Rng + ?Sized>(rng: &mut R) -> UnitQuaternion<f64> {
    let (u1, u2, u3): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let (t2, t3) = (std::f64::consts::TAU * u2, std::f64::consts::TAU * u3);
    let q = nalgebra::Quaternion::new(b * t3.cos(), a * t2.sin(), a * t2.cos(), b * t3.sin());
    UnitQuaternion::from_quaternion(q)
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;

    #[test]
    fn row_major_round_trip() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..20 {
            let p = Isometry3::from_parts(Translation3::new(0.1, -0.2, 0.5), random_rotation(&mut rng));
            let v = pose_to_row_major(&p);
            let q = pose_from_row_major(&v).unwrap();
            assert!(rotation_error_deg(&p, &q) < 1e-4, "{}", rotation_error_deg(&p, &q));
            assert!(translation_error(&p, &q) < 1e-12);
            // Row-major: translation is the last column.
            assert_eq!([v[3], v[7], v[11]], [0.1, -0.2, 0.5]);
        }
    }

    #[test]
    fn rejects_non_rigid() {
        let mut v = pose_to_row_major(&Pose::identity());
        assert_eq!(pose_from_row_major(&v[..15]), Err(PoseError::WrongLength(15)));
        v[0] = 2.0;
        assert!(matches!(pose_from_row_major(&v), Err(PoseError::NotRotation(_))));
        let mut m = pose_to_row_major(&Pose::identity());
        m[0] = -1.0; // reflection
        assert!(matches!(pose_from_row_major(&m), Err(PoseError::NotRotation(_))));
        let mut n = pose_to_row_major(&Pose::identity());
        n[5] = f64::NAN;
        assert_eq!(pose_from_row_major(&n), Err(PoseError::NonFinite));
    }

    #[test]
    fn rotation_error_of_known_angle() {
        let a = Pose::identity();
        let b = Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 30f64.to_radians()),
        );
        assert!((rotation_error_deg(&a, &b) - 30.0).abs() < 1e-9);
    }

    #[test]
    fn random_rotations_are_uniform_enough() {
        // The mean of R over SO(3) is zero; check each entry's sample mean.
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let n = 20000;
        let mut acc = Matrix3::<f64>::zeros();
        for _ in 0..n {
            acc += random_rotation(&mut rng).to_rotation_matrix().matrix();
        }
        acc /= n as f64;
        assert!(acc.abs().max() < 0.02, "{acc}");
    }
}
