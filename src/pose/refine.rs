//! Pose refinement: point-to-plane ICP of the camera-facing part of the model against the scene.
//!
//! Only samples facing the camera at the current pose take part: the back of the model has no
//! counterpart in a single-view scan and would otherwise be pulled onto neighbouring parts.

use nalgebra::{Point3, Vector3};

use crate::geometry::Pose;
use crate::geometry::icp::{CroppedTarget, IcpParams, IcpResult, IcpTarget, icp_point_to_plane};
use crate::geometry::transform::{rotate_vectors, transform_points};
use crate::pose::verify::{VerifyParams, quick_consistency};
use crate::scene::range_image::RangeImage;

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
///
/// `None` for a pose whose samples the scan does not support after the coarse stage: below
/// [`HOPELESS_CONSISTENCY`] ([`quick_consistency`]) no fine stage has lifted a pose to a
/// confidence of 0.3 (none of 34 000 hypotheses on dev, the hard sets and the fit sets; the
/// lowest such pose had 0.16 after its coarse stage). A sixth of the hypotheses of a dev scene
/// stop there, on the wrong part or nowhere (BENCHMARKS 27).
#[allow(clippy::too_many_arguments)]
pub fn refine(
    samples: &[Point3<f32>],
    normals: &[Vector3<f32>],
    center: Point3<f64>,
    radius: f64,
    target: &IcpTarget<'_>,
    init: Pose,
    voxel: f32,
    scan: &RangeImage,
    params: &VerifyParams,
) -> Option<IcpResult> {
    let local = around(target, init * center, radius, voxel);
    let first = stage(Stage::Coarse, samples, normals, &local, init, voxel);
    let quick = quick_consistency(samples, normals, &first.pose, scan, params, QUICK_SAMPLES);
    (quick >= HOPELESS_CONSISTENCY).then(|| stage(Stage::Fine, samples, normals, &local, first.pose, voxel))
}

/// Below this share of its observable samples supported after the coarse stage, a pose is not
/// refined further (see [`refine`]).
pub const HOPELESS_CONSISTENCY: f64 = 0.1;

/// Samples of the quick test: enough to tell a tenth from a third.
const QUICK_SAMPLES: usize = 200;

/// The scene around a part at `at`: every point a sample can reach from there, with room for
/// the part to move by a quarter of its size before queries go to the whole scene.
pub fn around<'a>(target: &'a IcpTarget<'a>, at: Point3<f64>, radius: f64, voxel: f32) -> CroppedTarget<'a> {
    // Cells of two voxels: a few points each on a surface, and few enough cells that the grid
    // stays in cache (one-voxel cells spent their time waiting for empty cells' bounds).
    CroppedTarget::new(target, at.cast::<f32>(), 1.25 * radius as f32 + COARSE_REACH * voxel, 2.0 * voxel)
}

/// The two stages of [`refine`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Wide: a capture range of four voxels on up to 400 facing samples, 6 iterations.
    Coarse,
    /// Tight: a voxel and a half on up to 800, the facing samples chosen again, 15 iterations.
    Fine,
}

/// Capture range of the coarse stage (voxels).
const COARSE_REACH: f32 = 4.0;

/// One stage of ICP from `init` against the scene around the part.
///
/// The coarse stage only has to bring the pose within the fine stage's reach: 6 iterations
/// instead of 15 gave the same answers within a few poses on dev, the hard sets and the fit
/// sets, at a fifth less refinement time; fewer fine iterations lost poses on the fit sets
/// (BENCHMARKS section 25).
pub fn stage(
    which: Stage,
    samples: &[Point3<f32>],
    normals: &[Vector3<f32>],
    local: &CroppedTarget<'_>,
    init: Pose,
    voxel: f32,
) -> IcpResult {
    let (reach, max, iterations) = match which {
        Stage::Coarse => (COARSE_REACH, 400, 6),
        Stage::Fine => (1.5, 800, 15),
    };
    let params =
        IcpParams { max_iterations: iterations, max_distance: reach * voxel, ..IcpParams::for_voxel(voxel) };
    let src = facing_samples(samples, normals, &init, max);
    icp_point_to_plane(&src, local, init, &params)
}

#[cfg(test)]
mod tests {
    use nalgebra::{Rotation3, Translation3};

    use super::*;
    use crate::geometry::KdIndex;
    use crate::geometry::near_symmetry::tests::{cylinder, scan_of};
    use crate::geometry::transform::{rotation_error_deg, translation_error};

    #[test]
    fn only_a_pose_the_scan_supports_is_refined_to_the_end() {
        let voxel = 0.001f32;
        let (samples, normals) = cylinder(true);
        let truth = Pose::from_parts(
            Translation3::new(0.0, 0.01, 0.3),
            Rotation3::from_axis_angle(&Vector3::x_axis(), 2.4).into(),
        );
        let (scan, scan_normals) = scan_of(true, &truth);
        let index = KdIndex::new(&scan);
        let target = IcpTarget { points: &scan, normals: &scan_normals, index: &index };
        let range = RangeImage::from_points(&scan, 1e-5, |_| false);
        let params = VerifyParams::for_voxel(voxel);
        let run = |init: Pose| {
            let r = refine(&samples, &normals, Point3::origin(), 0.04, &target, init, voxel, &range, &params);
            // Both stages run without the test.
            let local = around(&target, init * Point3::origin(), 0.04, voxel);
            let first = stage(Stage::Coarse, &samples, &normals, &local, init, voxel);
            (r, stage(Stage::Fine, &samples, &normals, &local, first.pose, voxel))
        };
        // Two millimetres and two degrees off: refined to the end, onto the part.
        let turn = Pose::from_parts(
            Translation3::identity(),
            Rotation3::from_axis_angle(&Vector3::y_axis(), 0.035).into(),
        );
        let near = Translation3::new(0.002, -0.001, 0.001) * truth * turn;
        let (checked, plain) = run(near);
        let checked = checked.expect("a supported pose is refined");
        assert_eq!(checked, plain);
        assert!(
            rotation_error_deg(&checked.pose, &truth) < 1.0
                && translation_error(&checked.pose, &truth) < 5e-4
        );
        // A part's width beside the scan: nothing there supports it, so no fine stage.
        let (checked, _) = run(Translation3::new(0.08, 0.0, 0.0) * truth);
        assert!(checked.is_none());
    }
}
