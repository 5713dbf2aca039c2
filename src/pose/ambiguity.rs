//! Found poses of nearly round parts checked against the part's near-symmetries
//! ([`crate::geometry::near_symmetry`]): point pairs vote for the turns of a rotor about its
//! shaft nearly as much as for its pose, ICP does not move between them, and the scan test's
//! two-voxel tolerance scores them alike. Each found pose is tried turned by each
//! near-symmetry, and the turn that fits the scan best (the [`Support::fit_error`] of the
//! scan test) is kept when it fits clearly better ([`resolve_turn`]).

use nalgebra::{Point3, Vector3};

use super::refine::{Stage, around, facing_samples, stage};
use super::verify::{Support, VerifyParams, verify};
use crate::geometry::icp::{IcpParams, IcpTarget, icp_point_to_plane};
use crate::geometry::transform::Pose;
use crate::scene::range_image::RangeImage;

/// A turned pose replaces the found one when its fit error is lower by this much (in units
/// of the scan test's tolerance): within it, the two fit the scan alike.
pub const SWITCH_MARGIN: f64 = 0.01;

/// A found pose checked against its turns: each turned pose gets a short wide ICP, the two
/// that fit best the whole refinement, and the better of those replaces the found pose when
/// it fits the scan clearly better ([`better_turn`]). Returns the replacement with its scan
/// test.
pub fn resolve_turn(
    model: &TurnedModel<'_>,
    target: &IcpTarget<'_>,
    pose: &Pose,
    found: &Support,
    scan: &RangeImage,
    params: &VerifyParams,
) -> Option<Turned> {
    if model.turns.is_empty() {
        return None;
    }
    let (samples, normals, voxel) = (model.samples, model.normals, model.voxel);
    let local = around(target, pose * model.center, model.radius, voxel);
    // Screening: a short wide ICP from each turn, scored on a third of the samples (the fit
    // error is a mean), then the whole refinement of the two that fit best. Along a
    // near-symmetry ICP creeps, so this finds a turn that lands near the truth, not one that
    // must be dragged there. The whole refinement of every turn found no more on the hard
    // sets, at 1.7 times the refinement stage's time (BENCHMARKS section 24).
    let (few, few_normals) = (thin(samples), thin(normals));
    let screen = IcpParams { max_iterations: 8, max_distance: 4.0 * voxel, ..IcpParams::for_voxel(voxel) };
    let mut screened: Vec<(Pose, f64)> = model
        .turns
        .iter()
        .map(|t| {
            let start = pose * t;
            let src = facing_samples(samples, normals, &start, 300);
            let r = icp_point_to_plane(&src, &local, start, &screen);
            (r.pose, verify(&few, &few_normals, &r.pose, scan, params).0.fit_error)
        })
        .collect();
    screened.sort_by(|a, b| a.1.total_cmp(&b.1));
    let refined: Vec<Turned> = screened
        .iter()
        .take(SCREEN_KEPT)
        .map(|(start, _)| {
            let first = stage(Stage::Coarse, samples, normals, &local, *start, voxel);
            let fine = stage(Stage::Fine, samples, normals, &local, first.pose, voxel).pose;
            let (support, cells) = verify(samples, normals, &fine, scan, params);
            (fine, support, cells)
        })
        .collect();
    let supports: Vec<Support> = refined.iter().map(|r| r.1).collect();
    better_turn(found, &supports).map(|k| refined.into_iter().nth(k).expect("index into the list"))
}

fn thin<T: Copy>(v: &[T]) -> Vec<T> {
    v.iter().step_by(SCREEN_THINNING).copied().collect()
}

/// Every how many samples the screening's scan test looks at.
const SCREEN_THINNING: usize = 3;
/// Turns refined fully after the screening.
const SCREEN_KEPT: usize = 2;

/// A turned pose with its scan test and the range-image cells it covers.
pub type Turned = (Pose, Support, Vec<(i32, i32)>);

/// What [`resolve_turn`] needs of a prepared model.
pub struct TurnedModel<'a> {
    pub samples: &'a [Point3<f32>],
    pub normals: &'a [Vector3<f32>],
    pub center: Point3<f64>,
    pub radius: f64,
    pub voxel: f32,
    /// Its near-symmetries ([`crate::geometry::near_symmetry::near_symmetries`]).
    pub turns: &'a [Pose],
}

/// Index of the turn that fits the scan clearly better than the found pose, by the fit
/// errors of the scan test; `None` keeps the found pose.
pub fn better_turn(found: &Support, turned: &[Support]) -> Option<usize> {
    let (k, best) = turned.iter().enumerate().min_by(|a, b| a.1.fit_error.total_cmp(&b.1.fit_error))?;
    (best.fit_error < found.fit_error - SWITCH_MARGIN).then_some(k)
}

#[cfg(test)]
mod tests {
    use nalgebra::{Rotation3, Translation3};

    use super::*;
    use crate::geometry::KdIndex;
    use crate::geometry::near_symmetry::tests::{cylinder, scan_of};
    use crate::geometry::near_symmetry::{about, near_symmetries};

    #[test]
    fn a_turn_replaces_the_pose_only_when_it_fits_clearly_better() {
        let s = |fit_error| Support { fit_error, ..Support::default() };
        assert_eq!(better_turn(&s(0.40), &[s(0.45), s(0.30), s(0.35)]), Some(1));
        assert_eq!(better_turn(&s(0.40), &[s(0.395), s(0.42)]), None);
        assert_eq!(better_turn(&s(0.40), &[]), None);
    }

    #[test]
    fn a_turned_pose_of_a_nearly_round_part_is_turned_back() {
        use crate::geometry::transform::rotation_error_deg;
        use crate::pose::refine::refine;
        let voxel = 0.001f32;
        let (samples, normals) = cylinder(true);
        let turns = near_symmetries(&samples, &normals, Point3::origin(), voxel as f64);
        // The part 0.3 m in front of the camera, its top face tilted 40 degrees away from it and
        // turned so that the rim with the bump is in view.
        let truth = Pose::from_parts(
            Translation3::new(0.0, 0.0, 0.3),
            (Rotation3::from_axis_angle(&Vector3::x_axis(), 140f64.to_radians())
                * Rotation3::from_axis_angle(&Vector3::z_axis(), -100f64.to_radians()))
            .into(),
        );
        let (scan_points, scan_normals) = scan_of(true, &truth);
        let index = KdIndex::new(&scan_points);
        let target = IcpTarget { points: &scan_points, normals: &scan_normals, index: &index };
        let range = RangeImage::from_points(&scan_points, 1e-5, |_| false);
        let params = VerifyParams::for_voxel(voxel);
        let model = TurnedModel {
            samples: &samples,
            normals: &normals,
            center: Point3::origin(),
            radius: 0.04,
            voxel,
            turns: &turns,
        };
        let found_at = |start: Pose| {
            let pose =
                refine(&samples, &normals, Point3::origin(), 0.04, &target, start, voxel, &range, &params)
                    .expect("the scan supports it")
                    .pose;
            (pose, verify(&samples, &normals, &pose, &range, &params).0)
        };
        // Found turned by 90 degrees about the axis: ICP keeps it there, a turn undoes it.
        let (wrong, support) = found_at(truth * about(&Vector3::z(), 90f64.to_radians(), Point3::origin()));
        assert!(rotation_error_deg(&wrong, &truth) > 60.0, "ICP alone turned it back");
        let (back, ..) =
            resolve_turn(&model, &target, &wrong, &support, &range, &params).expect("a turn fits better");
        assert!(rotation_error_deg(&back, &truth) < 3.0, "{} degrees off", rotation_error_deg(&back, &truth));
        // Found right: it stays.
        let (right, support) = found_at(truth);
        assert!(resolve_turn(&model, &target, &right, &support, &range, &params).is_none());
    }
}
