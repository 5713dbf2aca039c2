//! Found poses of nearly round parts checked against the part's near-symmetries
//! ([`crate::geometry::near_symmetry`]): point pairs vote for the turns of a rotor about its
//! shaft nearly as much as for its pose, ICP does not move between them, and the scan test's
//! two-voxel tolerance scores them alike. Each found pose is tried turned by each
//! near-symmetry, and the turn that fits the scan best (the [`Support::fit_error`] of the
//! scan test) is kept when it fits clearly better ([`resolve_turn`]). A turn that is a
//! different answer is judged only where its surface and the found pose's differ
//! ([`distinct_fits`]): over the whole surface, which two turns mostly share, sensor noise
//! swamped the difference (BENCHMARKS.md section 36).

use nalgebra::{Point3, Vector3};

use super::refine::{Stage, around, facing_samples, stage};
use super::verify::{Support, VerifyParams, verify};
use crate::geometry::grid_index::GridIndex;
use crate::geometry::icp::{IcpParams, IcpTarget, icp_point_to_plane};
use crate::geometry::transform::{Pose, rotation_error_deg};
use crate::scene::range_image::RangeImage;

/// A turned pose replaces the found one when its fit error is lower by this much (in units
/// of the scan test's tolerance): within it, the two fit the scan alike.
pub const SWITCH_MARGIN: f64 = 0.01;
/// A distinct turn replaces the found pose when the [`merit`] of its own samples exceeds the
/// found pose's by this much (samples' worth): on the eval sets a well-seen right pose led its
/// distinct turns by 30 to 150, and the closest call, a barely seen right pose, trailed a
/// wrong turn by 1.2. Where the telling surface faces away, the right turn leads a wrong pose
/// by little too (a coupling found 117 degrees off, seen whole: 4.0), so the bar sits at 3,
/// 2.5 times that closest call, not at 10 (BENCHMARKS.md section 38).
pub const SWITCH_CONTRAST: f64 = 3.0;
/// Turned poses closer than this to the kept one (degrees, modulo the part's symmetries) are
/// the same answer: ICP settles about half the near-symmetries' 30-degree step.
const DISTINCT_DEG: f64 = 15.0;

/// A found pose checked against its turns: each turned pose gets a short wide ICP; the
/// distinct turn the scan backs most where it differs from the found pose, and the best
/// overall fit, get the whole refinement. Of those, a different answer replaces the found pose
/// when the scan backs it clearly better where the two differ ([`SWITCH_CONTRAST`]); failing
/// that, one of the same answer replaces it when it fits better overall ([`better_turn`]).
/// Returns the replacement with its scan test.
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
    // error is a mean), then the whole refinement of two. Along a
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
    // The whole surface's fit hardly tells turns apart (a gear with a tooth cut away, seen
    // whole, fits alike at every pitch), the samples where a turn differs from the found pose
    // do: the distinct turn the scan backs most there goes to the full refinement beside the
    // best overall fit.
    // The question per sample is only "any of the other pose's samples within a voxel?": the
    // bounded grid search ICP uses answers it.
    let index = GridIndex::new(samples, SHARED_VOXELS * voxel);
    let contrast_of = |s: &[Point3<f32>], n: &[Vector3<f32>], turned: &Pose| {
        let (ea, eb, na, nb) = distinct_fits(s, n, &index, turned, pose, scan, params, voxel);
        merit(ea, na) - merit(eb, nb)
    };
    let backed = screened
        .iter()
        .enumerate()
        .filter(|(_, t)| distinct_answers(pose, &t.0, model.symmetries))
        .map(|(k, t)| (k, contrast_of(&few, &few_normals, &t.0)))
        .filter(|g| g.1 > 0.0)
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map(|g| g.0);
    let mut picked: Vec<usize> = backed.into_iter().collect();
    picked.extend((0..screened.len()).filter(|&k| Some(k) != backed).take(SCREEN_KEPT - picked.len()));
    let refined: Vec<Turned> = picked
        .iter()
        .map(|&k| &screened[k])
        .map(|(start, _)| {
            let first = stage(Stage::Coarse, samples, normals, &local, *start, voxel);
            let fine = stage(Stage::Fine, samples, normals, &local, first.pose, voxel).pose;
            let (support, cells) = verify(samples, normals, &fine, scan, params);
            (fine, support, cells)
        })
        .collect();
    let apart = |k: &usize| distinct_answers(pose, &refined[*k].0, model.symmetries);
    let contrast = |k: usize| contrast_of(samples, normals, &refined[k].0);
    let switch = (0..refined.len())
        .filter(apart)
        .map(|k| (k, contrast(k)))
        .filter(|g| g.1 > SWITCH_CONTRAST)
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map(|g| g.0);
    let kept = switch.or_else(|| {
        let same: Vec<usize> = (0..refined.len()).filter(|k| !apart(k)).collect();
        let supports: Vec<Support> = same.iter().map(|&k| refined[k].1).collect();
        better_turn(found, &supports).map(|j| same[j])
    });
    kept.map(|k| refined.into_iter().nth(k).expect("index into the list"))
}

/// What the samples where a pose differs from another say for it: +1 for each the scan fits
/// (misfit under half a tolerance), -1 for each it refutes, in proportion between. Where two
/// turns differ, the right one's own samples land on the scanned surface and the wrong one's
/// in empty space or behind the surface.
fn merit(mean_misfit: f64, seen: usize) -> f64 {
    seen as f64 * (1.0 - 2.0 * mean_misfit)
}

/// Whether two poses are different answers: more than [`DISTINCT_DEG`] apart modulo the part's
/// symmetries.
fn distinct_answers(a: &Pose, b: &Pose, symmetries: &[Pose]) -> bool {
    std::iter::once(rotation_error_deg(a, b))
        .chain(symmetries.iter().map(|s| rotation_error_deg(&(a * s), b)))
        .fold(f64::INFINITY, f64::min)
        > DISTINCT_DEG
}

/// Samples of a pose farther than this from the other pose's surface (voxels) are its own.
const SHARED_VOXELS: f32 = 1.0;

/// The fit errors of poses `a` and `b` over the samples where their surfaces differ (each
/// pose's samples farther than [`SHARED_VOXELS`] from the other's surface), with how many
/// samples each was judged on. `index` holds the model's samples in its own frame.
#[allow(clippy::too_many_arguments)]
pub fn distinct_fits(
    samples: &[Point3<f32>],
    normals: &[Vector3<f32>],
    index: &GridIndex,
    a: &Pose,
    b: &Pose,
    scan: &RangeImage,
    params: &VerifyParams,
    voxel: f32,
) -> (f64, f64, usize, usize) {
    let own = |from: &Pose, to: &Pose| -> Vec<bool> {
        let rel = to.inverse() * from;
        let limit = SHARED_VOXELS * voxel;
        samples
            .iter()
            .map(|s| {
                let q = (rel * s.cast::<f64>()).cast::<f32>();
                index.nearest_within(&q, limit).is_none()
            })
            .collect()
    };
    let (ea, na) = super::verify::fit_error_on(samples, normals, a, scan, params, &own(a, b));
    let (eb, nb) = super::verify::fit_error_on(samples, normals, b, scan, params, &own(b, a));
    (ea, eb, na, nb)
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
    /// Its exact symmetries other than the identity: a turn onto one is the same answer.
    pub symmetries: &'a [Pose],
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
            symmetries: &[],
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
        // Where the two differ, the scan backs the right one: its own samples fit, the wrong
        // one's do not. A pose shares all its surface with itself.
        let model_index = GridIndex::new(&samples, voxel);
        let (ea, eb, na, nb) =
            distinct_fits(&samples, &normals, &model_index, &right, &wrong, &range, &params, voxel);
        assert!(na > 0 && nb > 0, "{na} / {nb} distinct samples");
        assert!(
            merit(ea, na) - merit(eb, nb) > SWITCH_CONTRAST,
            "right {ea} over {na}, wrong {eb} over {nb}"
        );
        let same = distinct_fits(&samples, &normals, &model_index, &right, &right, &range, &params, voxel);
        assert_eq!((same.2, same.3), (0, 0));
    }

    /// With the scan's depths noisy by up to a voxel, the two turns' overall fit errors come
    /// close, and the samples where they differ still tell them apart.
    #[test]
    fn the_samples_where_two_turns_differ_tell_them_apart_in_noise() {
        use rand::{Rng, SeedableRng};
        let voxel = 0.001f32;
        let (samples, normals) = cylinder(true);
        let truth = Pose::from_parts(
            Translation3::new(0.0, 0.0, 0.3),
            (Rotation3::from_axis_angle(&Vector3::x_axis(), 140f64.to_radians())
                * Rotation3::from_axis_angle(&Vector3::z_axis(), -100f64.to_radians()))
            .into(),
        );
        let (mut scan_points, _) = scan_of(true, &truth);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for p in &mut scan_points {
            let scale = 1.0 + rng.random_range(-1.0f32..1.0) * voxel / p.coords.norm();
            *p = Point3::from(p.coords * scale);
        }
        let range = RangeImage::from_points(&scan_points, 1e-5, |_| false);
        let params = VerifyParams::for_voxel(voxel);
        let wrong = truth * about(&Vector3::z(), 90f64.to_radians(), Point3::origin());
        let fit = |pose: &Pose| verify(&samples, &normals, pose, &range, &params).0.fit_error;
        let model_index = GridIndex::new(&samples, voxel);
        let (ea, eb, na, nb) =
            distinct_fits(&samples, &normals, &model_index, &truth, &wrong, &range, &params, voxel);
        let contrast = merit(ea, na) - merit(eb, nb);
        assert!(
            contrast > SWITCH_CONTRAST,
            "contrast {contrast}: right {ea} over {na}, wrong {eb} over {nb}"
        );
        // The distinct samples' misfits differ by far more than the whole surfaces' do.
        assert!(
            eb - ea > 4.0 * (fit(&wrong) - fit(&truth)),
            "distinct {ea} / {eb}, whole {} / {}",
            fit(&truth),
            fit(&wrong)
        );
    }
}
