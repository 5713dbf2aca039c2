//! Point-to-plane ICP (Chen & Medioni): refines a pose of a source cloud against a target
//! surface with normals. Point-to-plane converges in a few iterations on the smooth, densely
//! sampled surfaces of scans, where point-to-point ICP crawls along them.

use nalgebra::{Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6};
use rayon::prelude::*;

use super::grid_index::GridIndex;
use super::kdtree::KdIndex;
use super::transform::Pose;

/// ICP settings; distances in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpParams {
    pub max_iterations: usize,
    /// Correspondences farther apart than this are ignored (the capture range).
    pub max_distance: f32,
    /// Below this many correspondences the iteration stops (the pose is kept).
    pub min_correspondences: usize,
    /// Stop when an update moves less than this (radians and metres).
    pub tolerance: f64,
    /// Huber threshold on the point-to-plane residual; `None` for plain least squares.
    pub huber: Option<f32>,
}

impl IcpParams {
    /// Defaults scaled to a voxel size: capture 3 voxels, Huber at one voxel.
    pub fn for_voxel(voxel: f32) -> Self {
        Self {
            max_iterations: 30,
            max_distance: 3.0 * voxel,
            min_correspondences: 6,
            tolerance: 1e-6,
            huber: Some(voxel),
        }
    }
}

/// Outcome of a refinement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpResult {
    pub pose: Pose,
    /// RMS point-to-plane residual of the final correspondences.
    pub rmse: f64,
    /// Source points with a correspondence within `max_distance` at the final pose.
    pub inliers: usize,
    pub iterations: usize,
    pub converged: bool,
}

/// Target surface: points, their normals and an index over the points.
pub struct IcpTarget<'a> {
    pub points: &'a [Point3<f32>],
    pub normals: &'a [Vector3<f32>],
    pub index: &'a KdIndex,
}

/// What ICP asks of a target: the nearest point no farther than `max_distance`, with its normal.
pub trait NearestSurface: Sync {
    fn nearest_within(&self, p: &Point3<f32>, max_distance: f32) -> Option<(Point3<f32>, Vector3<f32>)>;
}

impl NearestSurface for IcpTarget<'_> {
    #[inline]
    fn nearest_within(&self, p: &Point3<f32>, max_distance: f32) -> Option<(Point3<f32>, Vector3<f32>)> {
        let nb = self.index.nearest(p)?;
        (nb.distance <= max_distance).then(|| (self.points[nb.index], self.normals[nb.index]))
    }
}

/// The part of a target within a ball, indexed on its own. One refinement asks tens of
/// thousands of nearest-point queries near one part; a grid of the few thousand scene points
/// there, in cells of about the scan's spacing, answers them faster than the whole scene's
/// tree. A query whose `max_distance` neighbourhood leaves the ball goes to the whole target,
/// so every answer is the whole target's (up to ties between equidistant points).
pub struct CroppedTarget<'a> {
    full: &'a IcpTarget<'a>,
    points: Vec<Point3<f32>>,
    normals: Vec<Vector3<f32>>,
    index: GridIndex,
    center: Point3<f32>,
    radius: f32,
}

impl<'a> CroppedTarget<'a> {
    /// The target within `radius` of `center`, in grid cells of `cell` metres (the scan's
    /// point spacing: about one point per cell on a surface).
    pub fn new(full: &'a IcpTarget<'a>, center: Point3<f32>, radius: f32, cell: f32) -> Self {
        let ids = full.index.within(&center, radius);
        let points: Vec<Point3<f32>> = ids.iter().map(|&i| full.points[i]).collect();
        let normals = ids.iter().map(|&i| full.normals[i]).collect();
        let index = GridIndex::new(&points, cell);
        Self { full, points, normals, index, center, radius }
    }
}

impl NearestSurface for CroppedTarget<'_> {
    #[inline]
    fn nearest_within(&self, p: &Point3<f32>, max_distance: f32) -> Option<(Point3<f32>, Vector3<f32>)> {
        if (p - self.center).norm() + max_distance > self.radius {
            return self.full.nearest_within(p, max_distance);
        }
        let nb = self.index.nearest_within(p, max_distance)?;
        Some((self.points[nb.index], self.normals[nb.index]))
    }
}

/// Refines `init` (source -> target) by point-to-plane ICP.
pub fn icp_point_to_plane(
    source: &[Point3<f32>],
    target: &impl NearestSurface,
    init: Pose,
    params: &IcpParams,
) -> IcpResult {
    let mut pose = init;
    let mut result = IcpResult { pose, rmse: f64::INFINITY, inliers: 0, iterations: 0, converged: false };
    for it in 0..params.max_iterations {
        let moved: Vec<Point3<f64>> = source.iter().map(|s| pose * s.cast::<f64>()).collect();
        // (point, normal, residual) per correspondence.
        let corr: Vec<(Vector3<f64>, Vector3<f64>, f64)> = moved
            .par_iter()
            .filter_map(|p| {
                let (q, n) = target.nearest_within(&p.cast::<f32>(), params.max_distance)?;
                let (q, n) = (q.cast::<f64>(), n.cast::<f64>());
                Some((p.coords, n, n.dot(&(p - q))))
            })
            .collect();
        result.inliers = corr.len();
        result.rmse = (corr.iter().map(|c| c.2 * c.2).sum::<f64>() / corr.len().max(1) as f64).sqrt();
        result.iterations = it;
        if corr.len() < params.min_correspondences {
            break;
        }
        // Linearise about the centroid of the matched points for a well-conditioned system.
        let c: Vector3<f64> = corr.iter().map(|x| x.0).sum::<Vector3<f64>>() / corr.len() as f64;
        let (mut a, mut b) = (Matrix6::<f64>::zeros(), Vector6::<f64>::zeros());
        for (p, n, r) in &corr {
            let w = match params.huber {
                Some(h) if r.abs() > h as f64 => h as f64 / r.abs(),
                _ => 1.0,
            };
            let cr = (p - c).cross(n);
            let j = Vector6::new(cr.x, cr.y, cr.z, n.x, n.y, n.z);
            a += j * j.transpose() * w;
            b -= j * (w * r);
        }
        let Some(delta) = a.cholesky().map(|ch| ch.solve(&b)) else {
            break; // Degenerate geometry (e.g. a plane): keep the last pose.
        };
        let omega = Vector3::new(delta[0], delta[1], delta[2]);
        let v = Vector3::new(delta[3], delta[4], delta[5]);
        let rot = UnitQuaternion::from_scaled_axis(omega);
        // p' = c + R (p - c) + v
        let step = Translation3::from(c + v) * rot * Translation3::from(-c);
        pose = step * pose;
        result.pose = pose;
        result.iterations = it + 1;
        if omega.norm() < params.tolerance && v.norm() < params.tolerance {
            result.converged = true;
            break;
        }
    }
    result.pose = pose;
    result
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::geometry::transform::{rotation_error_deg, translation_error};

    /// A curved patch (three bumps) sampled densely, with analytic normals.
    fn surface(n: usize, rng: &mut ChaCha8Rng) -> (Vec<Point3<f32>>, Vec<Vector3<f32>>) {
        let f = |x: f32, y: f32| 0.02 * (15.0 * x).sin() * (11.0 * y).cos() + 0.3 * x * x;
        let mut pts = Vec::new();
        let mut ns = Vec::new();
        for _ in 0..n {
            let (x, y) = (rng.random_range(-0.1f32..0.1), rng.random_range(-0.1f32..0.1));
            let dfx = 0.02 * 15.0 * (15.0 * x).cos() * (11.0 * y).cos() + 0.6 * x;
            let dfy = -0.02 * 11.0 * (15.0 * x).sin() * (11.0 * y).sin();
            pts.push(Point3::new(x, y, 0.5 + f(x, y)));
            ns.push(Vector3::new(-dfx, -dfy, 1.0).normalize());
        }
        (pts, ns)
    }

    #[test]
    fn recovers_a_small_misalignment() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (tp, tn) = surface(30000, &mut rng);
        let index = KdIndex::new(&tp);
        let target = IcpTarget { points: &tp, normals: &tn, index: &index };
        // Source: a subset of the surface; GT pose identity; start perturbed by 3 deg / 4 mm.
        let (sp, _) = surface(2000, &mut rng);
        for trial in 0..5 {
            let axis = nalgebra::Unit::new_normalize(Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)));
            let init = Pose::from_parts(
                Translation3::from(Vector3::from_fn(|_, _| rng.random_range(-0.004..0.004))),
                UnitQuaternion::from_axis_angle(&axis, 3f64.to_radians()),
            );
            let r = icp_point_to_plane(&sp, &target, init, &IcpParams::for_voxel(0.004));
            assert!(rotation_error_deg(&r.pose, &Pose::identity()) < 0.2, "trial {trial}: {r:?}");
            assert!(translation_error(&r.pose, &Pose::identity()) < 5e-4, "trial {trial}: {r:?}");
            assert!(r.rmse < 2e-4);
            assert!(r.inliers > 1900);
        }
    }

    #[test]
    fn a_cropped_target_answers_as_the_whole() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (tp, tn) = surface(30000, &mut rng);
        let index = KdIndex::new(&tp);
        let target = IcpTarget { points: &tp, normals: &tn, index: &index };
        let (sp, _) = surface(500, &mut rng);
        let sp: Vec<Point3<f32>> = sp.into_iter().filter(|p| p.x.hypot(p.y) < 0.05).collect();
        let init = Pose::from_parts(Translation3::new(0.003, -0.002, 0.001), UnitQuaternion::identity());
        let params = IcpParams::for_voxel(0.004);
        let whole = icp_point_to_plane(&sp, &target, init, &params);
        // A ball that holds the source with room to spare, and one so small that most queries
        // fall outside it and go to the whole target: both give the whole target's answer.
        for radius in [0.09, 0.02] {
            let crop = CroppedTarget::new(&target, Point3::new(0.0, 0.0, 0.5), radius, 0.004);
            assert!(crop.points.len() < tp.len());
            assert_eq!(icp_point_to_plane(&sp, &crop, init, &params), whole, "radius {radius}");
        }
    }

    #[test]
    fn stops_without_correspondences() {
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        let (tp, tn) = surface(1000, &mut rng);
        let index = KdIndex::new(&tp);
        let target = IcpTarget { points: &tp, normals: &tn, index: &index };
        let far = Pose::from_parts(Translation3::new(5.0, 0.0, 0.0), UnitQuaternion::identity());
        let r = icp_point_to_plane(&tp, &target, far, &IcpParams::for_voxel(0.004));
        assert_eq!(r.inliers, 0);
        assert_eq!(r.pose, far);
        assert!(!r.converged);
    }
}
