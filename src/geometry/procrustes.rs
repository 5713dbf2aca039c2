//! Weighted Procrustes (Kabsch-Umeyama without scale): the rigid transform minimising
//! `sum_i w_i |R s_i + t - d_i|^2`, with the reflection correction that keeps `det R = +1`
//! (without it, near-planar or noisy correspondences can yield a mirror image).

use nalgebra::{Matrix3, Point3, Translation3, UnitQuaternion, Vector3};

use super::transform::Pose;

/// Solves for the pose mapping `src` onto `dst`. `weights` (same length, >= 0) default to 1.
/// Returns `None` when there are fewer than 3 correspondences with positive weight, or when the
/// inputs are not finite.
pub fn weighted_procrustes(
    src: &[Point3<f32>],
    dst: &[Point3<f32>],
    weights: Option<&[f32]>,
) -> Option<Pose> {
    assert_eq!(src.len(), dst.len(), "procrustes needs paired points");
    if let Some(w) = weights {
        assert_eq!(w.len(), src.len(), "one weight per correspondence");
    }
    let w = |i: usize| weights.map_or(1.0, |w| w[i].max(0.0) as f64);
    let (mut total, mut cs, mut cd, mut used) = (0.0, Vector3::<f64>::zeros(), Vector3::<f64>::zeros(), 0);
    for i in 0..src.len() {
        let wi = w(i);
        if wi > 0.0 {
            total += wi;
            cs += src[i].coords.cast::<f64>() * wi;
            cd += dst[i].coords.cast::<f64>() * wi;
            used += 1;
        }
    }
    // Below 3 weighted points the rotation is undetermined.
    if used < 3 || total <= 0.0 || !total.is_finite() {
        return None;
    }
    cs /= total;
    cd /= total;
    let mut h = Matrix3::<f64>::zeros();
    for i in 0..src.len() {
        let wi = w(i);
        if wi > 0.0 {
            h += (src[i].coords.cast::<f64>() - cs) * (dst[i].coords.cast::<f64>() - cd).transpose() * wi;
        }
    }
    if !h.iter().all(|x| x.is_finite()) {
        return None;
    }
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let rot = UnitQuaternion::from_matrix(&r);
    let t = cd - rot * cs;
    Some(Pose::from_parts(Translation3::from(t), rot))
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::geometry::transform::{
        random_rotation, rotation_error_deg, transform_points, translation_error,
    };

    fn cost(p: &Pose, s: &[Point3<f32>], d: &[Point3<f32>], w: &[f32]) -> f64 {
        let moved = transform_points(p, s);
        moved.iter().zip(d).zip(w).map(|((a, b), &wi)| wi as f64 * (a - b).cast::<f64>().norm_squared()).sum()
    }

    fn random_pose(rng: &mut ChaCha8Rng) -> Pose {
        let t = Vector3::from_fn(|_, _| rng.random_range(-0.5..0.5));
        Pose::from_parts(Translation3::from(t), random_rotation(rng))
    }

    #[test]
    fn recovers_exact_transforms() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..50 {
            let gt = random_pose(&mut rng);
            let src: Vec<Point3<f32>> =
                (0..30).map(|_| Point3::from(Vector3::from_fn(|_, _| rng.random_range(-0.1..0.1)))).collect();
            let dst = transform_points(&gt, &src);
            let est = weighted_procrustes(&src, &dst, None).unwrap();
            assert!(rotation_error_deg(&est, &gt) < 1e-3);
            assert!(translation_error(&est, &gt) < 1e-5);
        }
    }

    #[test]
    fn zero_weights_ignore_outliers() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let gt = random_pose(&mut rng);
        let src: Vec<Point3<f32>> =
            (0..40).map(|_| Point3::from(Vector3::from_fn(|_, _| rng.random_range(-0.1..0.1)))).collect();
        let mut dst = transform_points(&gt, &src);
        let mut w = vec![1.0f32; 40];
        for i in 0..10 {
            dst[i] += Vector3::new(1.0, -2.0, 0.5);
            w[i] = 0.0;
        }
        let est = weighted_procrustes(&src, &dst, Some(&w)).unwrap();
        assert!(rotation_error_deg(&est, &gt) < 1e-3);
        assert!(translation_error(&est, &gt) < 1e-5);
    }

    #[test]
    fn optimal_against_perturbations_with_noise() {
        // Brute-force check of optimality: no nearby pose has a lower weighted cost.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let gt = random_pose(&mut rng);
        let src: Vec<Point3<f32>> =
            (0..60).map(|_| Point3::from(Vector3::from_fn(|_, _| rng.random_range(-0.1..0.1)))).collect();
        let dst: Vec<Point3<f32>> = transform_points(&gt, &src)
            .into_iter()
            .map(|p| p + Vector3::from_fn(|_, _| rng.random_range(-0.005..0.005)))
            .collect();
        let w: Vec<f32> = (0..60).map(|_| rng.random_range(0.1..2.0)).collect();
        let est = weighted_procrustes(&src, &dst, Some(&w)).unwrap();
        let best = cost(&est, &src, &dst, &w);
        for _ in 0..500 {
            let axis = nalgebra::Unit::new_normalize(Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)));
            let dr = UnitQuaternion::from_axis_angle(&axis, rng.random_range(-0.01..0.01));
            let dt = Vector3::from_fn(|_, _| rng.random_range(-0.001..0.001));
            let p = Pose::from_parts(Translation3::from(est.translation.vector + dt), dr * est.rotation);
            assert!(cost(&p, &src, &dst, &w) >= best - 1e-12);
        }
    }

    #[test]
    fn reflection_is_corrected() {
        // dst is a mirror image of src: the best proper rotation still has det +1.
        let src: Vec<Point3<f32>> = vec![
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
            Point3::new(0.0, 0.0, 1.0),
            Point3::new(1.0, 1.0, 0.3),
        ];
        let dst: Vec<Point3<f32>> = src.iter().map(|p| Point3::new(-p.x, p.y, p.z)).collect();
        let est = weighted_procrustes(&src, &dst, None).unwrap();
        let r = est.rotation.to_rotation_matrix();
        assert!((r.matrix().determinant() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn degenerate_inputs() {
        let p = [Point3::new(0.0f32, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0)];
        assert!(weighted_procrustes(&p, &p, None).is_none());
        let q = [Point3::new(0.0f32, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), Point3::new(f32::NAN, 0.0, 0.0)];
        assert!(weighted_procrustes(&q, &q, None).is_none());
    }
}
