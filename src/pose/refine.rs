//! Pose refinement: point-to-plane ICP of the camera-facing part of the model against the scene.
//!
//! Only samples facing the camera at the current pose take part: the back of the model has no
//! counterpart in a single-view scan and would otherwise be pulled onto neighbouring parts.

use nalgebra::{Point3, Vector3};

use crate::geometry::Pose;
use crate::geometry::icp::{CroppedTarget, IcpParams, IcpResult, IcpTarget, icp_point_to_plane};
use crate::geometry::transform::{rotate_vectors, transform_points};

/// Camera-facing samples of the model at `pose` (camera at the origin), evenly thinned to at
/// most `max` points: a few hundred well-spread points pin a rigid pose as well as thousands.
pub fn facing_samples(
    samples: &[Point3<f32>],
    normals: &[Vector3<f32>],
    pose: &Pose,
    max: usize,
) -> Vec<Point3<f32>> {
    let pts = transform_points(pose, samples);
    let ns = rotate_vectors(pose, normals);
    let facing: Vec<usize> = (0..samples.len()).filter(|&i| ns[i].dot(&pts[i].coords) < 0.0).collect();
    let stride = facing.len().div_ceil(max.max(1)).max(1);
    facing.into_iter().step_by(stride).map(|i| samples[i]).collect()
}

/// Coarse-to-fine ICP: a wide capture range first, then a tight one; the visible set is chosen
/// again between the two because the first stage can turn the model noticeably. `center` and
/// `radius` bound the samples (the model's own), so the scene around the part is known.
pub fn refine(
    samples: &[Point3<f32>],
    normals: &[Vector3<f32>],
    center: Point3<f64>,
    radius: f64,
    target: &IcpTarget<'_>,
    init: Pose,
    voxel: f32,
) -> IcpResult {
    let coarse = IcpParams { max_iterations: 15, max_distance: 4.0 * voxel, ..IcpParams::for_voxel(voxel) };
    let fine = IcpParams { max_iterations: 15, max_distance: 1.5 * voxel, ..IcpParams::for_voxel(voxel) };
    // The scene around the part: every point a sample can reach from where the part starts,
    // with room for the part to move by a quarter of its size before queries go to the scene.
    let at = (init * center).cast::<f32>();
    // Cells of two voxels: a few points each on a surface, and few enough cells that the grid
    // stays in cache (one-voxel cells spent their time waiting for empty cells' bounds).
    let local = CroppedTarget::new(target, at, 1.25 * radius as f32 + coarse.max_distance, 2.0 * voxel);
    let src = facing_samples(samples, normals, &init, 400);
    let first = icp_point_to_plane(&src, &local, init, &coarse);
    let src = facing_samples(samples, normals, &first.pose, 800);
    icp_point_to_plane(&src, &local, first.pose, &fine)
}
