//! What a pose leaves explained and unexplained in the scene around it, and the calibrated
//! confidence computed from all the verification evidence.
//!
//! After Aldoma et al.'s global hypotheses verification (ECCV 2012): a right pose explains the
//! scene points on the model's surface, their normals agree with the model's, and the scene does
//! not carry on smoothly past the model's border. The last one, *clutter*, is what a pose on the
//! wrong part shows: a pinion placed on a spur gear explains the gear's hub and leaves its rim,
//! the same surface continued, unexplained around it. *Far clutter* looks for the same out to
//! a fraction of the part's radius: a tee fitted into a corner of a box explains the box's faces
//! near its own and leaves the rest of them, a few voxels beyond its outline.
//!
//! The features are ratios, free of the part's size and the scan's density, so one fitted
//! calibration ([`Calibration`]) serves parts it never saw.

use std::sync::{LazyLock, OnceLock};

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use super::verify::{Support, VerifyParams, confidence as heuristic};
use crate::geometry::grid_index::GridIndex;
use crate::geometry::{KdIndex, Pose};
use crate::scene::OrientedCloud;

/// Scene points around a pose, by what the pose makes of them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SurfaceEvidence {
    /// Within tolerance of the posed model surface.
    pub explained: usize,
    /// Of those, how many have a normal within [`NORMAL_AGREEMENT_DEG`] of the model's.
    pub normals_agree: usize,
    /// Just beyond the posed surface (up to [`CLUTTER_VOXELS`] voxels) and continuing it: in
    /// its tangent plane, with a parallel normal.
    pub clutter: usize,
    /// Points of the coarser scene cloud within tolerance of the posed surface...
    pub far_explained: usize,
    /// ...and those beyond it, out to [`FAR_CLUTTER_RADII`] model radii, that continue it
    /// closely (in a sample's plane within [`FAR_PLANE_VOXELS`], the normal within
    /// [`FAR_AGREEMENT_DEG`]): a part seen on a larger one (a tee in the corner of a box)
    /// leaves the box's faces unexplained far past its own outline.
    pub far_clutter: usize,
}

impl SurfaceEvidence {
    pub fn normal_agreement(&self) -> f64 {
        if self.explained == 0 { 0.0 } else { self.normals_agree as f64 / self.explained as f64 }
    }

    /// Share of the explained-or-continuing points that the pose leaves unexplained.
    pub fn clutter_ratio(&self) -> f64 {
        let n = self.explained + self.clutter;
        if n == 0 { 0.0 } else { self.clutter as f64 / n as f64 }
    }

    /// Share of the explained-or-continuing coarse points, out to the far reach, that the pose
    /// leaves unexplained.
    pub fn far_clutter_ratio(&self) -> f64 {
        let n = self.far_explained + self.far_clutter;
        if n == 0 { 0.0 } else { self.far_clutter as f64 / n as f64 }
    }

    /// Whether the surface around the pose carries on so far past it that the pose lies on a
    /// larger part: such a pose gets confidence 0, whatever the calibration would say.
    pub fn on_larger_part(&self) -> bool {
        self.far_clutter_ratio() > MAX_FAR_CLUTTER
    }
}

/// Normals closer than this agree (degrees).
pub const NORMAL_AGREEMENT_DEG: f32 = 30.0;
/// How far past the model's surface continuing scene points count as clutter (voxels).
pub const CLUTTER_VOXELS: f32 = 4.0;
/// Model samples looked at for the surface a scene point might continue.
const CONTINUATION_NEIGHBOURS: usize = 8;
/// How far past the model's surface continuing scene points count as far clutter (model radii).
pub const FAR_CLUTTER_RADII: f32 = 0.4;
/// Model samples looked at for the surface a point of the far band might continue.
const FAR_NEIGHBOURS: usize = 32;
/// How closely a point of the far band must lie in a model sample's tangent plane to continue
/// the model's surface (voxels). With [`FAR_AGREEMENT_DEG`], stricter than the near band's two
/// voxels and [`NORMAL_AGREEMENT_DEG`]: among 32 samples of a part with many face directions
/// (gear teeth) one nearly always passes the lenient test by chance, so right poses among their
/// neighbours got ratios up to 0.25; a larger part's face carries the model's own face on
/// exactly, and still passes (BENCHMARKS.md section 32).
pub const FAR_PLANE_VOXELS: f32 = 1.0;
/// How parallel the normal of a point of the far band must be to that sample's (degrees).
pub const FAR_AGREEMENT_DEG: f32 = 15.0;
/// Above this far-clutter ratio a pose lies on a larger part (BENCHMARKS.md section 32): above
/// every right pose of the calibration's `fit` sets (at most 0.123 over 543), with a margin; the
/// wrong tees on the faces of boxes in the eval mixed and empty bins reach 0.29.
pub const MAX_FAR_CLUTTER: f64 = 0.15;

/// The model's samples indexed in its own frame, built once per proposal: scene points are
/// taken into the model frame for each hypothesis instead of re-indexing the posed model.
/// The nearest sample of each scene point comes from a grid (the bounded query ICP uses);
/// the few points past the surface ask a tree, built on first use, for their nearest several.
pub struct ModelSurface<'a> {
    samples: &'a [Point3<f32>],
    normals: &'a [Vector3<f32>],
    index: OnceLock<KdIndex>,
    grid: GridIndex,
    center: Point3<f64>,
    /// The model's extent around `center`.
    radius: f64,
}

impl<'a> ModelSurface<'a> {
    pub fn new(
        samples: &'a [Point3<f32>],
        normals: &'a [Vector3<f32>],
        center: Point3<f64>,
        radius: f64,
        spacing: f32,
    ) -> Self {
        let grid = GridIndex::new(samples, 2.0 * spacing);
        Self { samples, normals, index: OnceLock::new(), grid, center, radius }
    }
}

/// Classifies the scene points near the model at `pose`: those of `fine` just around it, and
/// those of `coarse` out to the far reach (a few times fewer points for the wider band).
pub fn surface_evidence(
    model: &ModelSurface<'_>,
    pose: &Pose,
    fine: &OrientedCloud,
    coarse: &OrientedCloud,
    params: &VerifyParams,
) -> SurfaceEvidence {
    let mut e = SurfaceEvidence::default();
    if model.samples.is_empty() || model.normals.len() != model.samples.len() {
        return e;
    }
    let inv = pose.inverse();
    let (r, t) =
        (inv.rotation.to_rotation_matrix().matrix().cast::<f32>(), inv.translation.vector.cast::<f32>());
    let reach = CLUTTER_VOXELS * params.sample_spacing;
    let far = (FAR_CLUTTER_RADII * model.radius as f32).max(reach);
    let c = pose * model.center;
    let query = Point3::new(c.x as f32, c.y as f32, c.z as f32);
    let cos_agree = NORMAL_AGREEMENT_DEG.to_radians().cos();
    let (pts, ns) = (model.samples, model.normals);
    // Scene point `i` of `cloud` and its normal, in the model frame.
    let in_model_frame = |cloud: &OrientedCloud, i: usize| {
        (Point3::from(r * cloud.points[i].coords + t), r * cloud.normals[i])
    };
    // Whether `p` lies within `plane` of the tangent plane of one of the `k` samples nearest to
    // it within `within`, with a normal that `np` is parallel to (the cosine at least `cos`).
    let continues = |p: &Point3<f32>, np: &Vector3<f32>, k: usize, within: f32, (cos, plane): (f32, f32)| {
        let index = model.index.get_or_init(|| KdIndex::new(model.samples));
        index
            .knn_within(p, k, within)
            .iter()
            .any(|n| np.dot(&ns[n.index]).abs() >= cos && ns[n.index].dot(&(p - pts[n.index])).abs() <= plane)
    };
    let near_test = (cos_agree, params.tolerance);
    let far_test = (FAR_AGREEMENT_DEG.to_radians().cos(), FAR_PLANE_VOXELS * params.sample_spacing);
    for i in fine.index.within(&query, model.radius as f32 + reach) {
        let (p, np) = in_model_frame(fine, i);
        // Nothing within `reach` is neither explained nor clutter.
        let Some(nb) = model.grid.nearest_within(&p, reach) else { continue };
        if nb.distance <= params.tolerance {
            e.explained += 1;
            e.normals_agree += usize::from(np.dot(&ns[nb.index]).abs() >= cos_agree);
        } else {
            // Near an edge the nearest sample is often on the side face: any of the nearest few
            // whose tangent plane the point lies in, with a parallel normal, is continued.
            e.clutter += usize::from(continues(&p, &np, CONTINUATION_NEIGHBOURS, reach, near_test));
        }
    }
    for i in coarse.index.within(&query, model.radius as f32 + far) {
        let (p, np) = in_model_frame(coarse, i);
        let Some(nb) = model.grid.nearest_within(&p, far) else { continue };
        if nb.distance <= params.tolerance {
            e.far_explained += 1;
        } else {
            // Farther from an edge, the side face's samples are all the nearest few: more.
            e.far_clutter += usize::from(continues(&p, &np, FAR_NEIGHBOURS, far, far_test));
        }
    }
    e
}

/// Names of the features, in the order of [`Evidence::features`] and of the calibration file.
pub const FEATURES: [&str; 8] = [
    "consistency",
    "coverage",
    "outline_continuation",
    "clutter",
    "normal_agreement",
    "heuristic",
    "mean_residual",
    "relief",
];

/// The features [`surface_evidence`] gives (ratios in [0, 1]); the others come from the scan test.
const SURFACE_FEATURES: [usize; 2] = [3, 4];

/// Everything verification found out about one pose.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Evidence {
    pub support: Support,
    pub surface: SurfaceEvidence,
    /// The confidence of the scan test alone (consistency and coverage).
    pub heuristic: f64,
}

impl Evidence {
    /// The evidence of the scan test alone, before the scene around the pose is looked at.
    pub fn scan_only(support: Support, params: &VerifyParams) -> Self {
        Self { support, surface: SurfaceEvidence::default(), heuristic: heuristic(&support, params) }
    }

    pub fn features(&self) -> [f64; FEATURES.len()] {
        [
            self.support.consistency(),
            self.support.coverage(),
            self.support.outline_continuation(),
            self.surface.clutter_ratio(),
            self.surface.normal_agreement(),
            self.heuristic,
            self.support.mean_residual,
            self.support.relief,
        ]
    }
}

/// Why a calibration file is refused.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    #[error("calibration file: {0}")]
    Json(#[from] serde_json::Error),
    #[error("calibration version {found} is not supported (this build reads {supported})")]
    Version { found: u32, supported: u32 },
    #[error("calibration features {found:?} do not match this build's {expected:?}")]
    Features { found: Vec<String>, expected: Vec<String> },
    #[error("calibration weights must be {expected} finite numbers and a finite bias")]
    Weights { expected: usize },
}

/// A logistic model of P(pose is right | evidence), fitted by `train/fit_confidence.py` on
/// generated scenes of parts that are in no bench set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    pub version: u32,
    pub features: Vec<String>,
    pub weights: Vec<f64>,
    pub bias: f64,
    /// What it was fitted on (sets, poses), for the record.
    #[serde(default)]
    pub fitted_on: String,
}

/// The calibration shipped in the binary.
static EMBEDDED: LazyLock<Calibration> = LazyLock::new(|| {
    Calibration::from_json(include_str!("../../models/confidence/calibration.json"))
        .expect("the shipped calibration matches this build (checked by a test)")
});

impl Calibration {
    pub const VERSION: u32 = 1;

    /// The shipped calibration.
    pub fn embedded() -> &'static Calibration {
        &EMBEDDED
    }

    /// Parses and checks a calibration file against this build's features. The file may list
    /// them in any order (the fit script takes the names from the data it fits); the weights
    /// are put into this build's order.
    pub fn from_json(text: &str) -> Result<Self, CalibrationError> {
        let c: Calibration = serde_json::from_str(text)?;
        if c.version != Self::VERSION {
            return Err(CalibrationError::Version { found: c.version, supported: Self::VERSION });
        }
        if c.weights.len() != c.features.len()
            || !c.bias.is_finite()
            || c.weights.iter().any(|w| !w.is_finite())
        {
            return Err(CalibrationError::Weights { expected: FEATURES.len() });
        }
        let mut sorted: Vec<&str> = c.features.iter().map(String::as_str).collect();
        sorted.sort_unstable();
        let mut ours = FEATURES;
        ours.sort_unstable();
        if sorted != ours {
            return Err(CalibrationError::Features {
                found: c.features,
                expected: FEATURES.iter().map(|s| s.to_string()).collect(),
            });
        }
        let weight = |name: &str| c.features.iter().position(|f| f == name).map(|i| c.weights[i]);
        let weights = FEATURES.iter().map(|f| weight(f).expect("same feature set")).collect();
        Ok(Calibration { features: FEATURES.iter().map(|f| f.to_string()).collect(), weights, ..c })
    }

    /// P(pose is right) for this evidence.
    pub fn probability(&self, e: &Evidence) -> f64 {
        self.logistic(e.features())
    }

    /// The highest probability any scene-surface evidence could give a pose with this scan
    /// support: below the minimum confidence, the surface check can be skipped.
    pub fn bound_before_surface(&self, e: &Evidence) -> f64 {
        let mut f = e.features();
        for k in SURFACE_FEATURES {
            f[k] = if self.weights[k] > 0.0 { 1.0 } else { 0.0 };
        }
        self.logistic(f)
    }

    fn logistic(&self, f: [f64; FEATURES.len()]) -> f64 {
        let z = self.bias + self.weights.iter().zip(f).map(|(w, f)| w * f).sum::<f64>();
        1.0 / (1.0 + (-z).exp())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_calibration_loads_and_rewards_evidence() {
        let c = Calibration::embedded();
        let good = Evidence {
            support: Support {
                visible: 100,
                supported: 60,
                occluded: 40,
                outline_edges: 50,
                ..Support::default()
            },
            surface: SurfaceEvidence { explained: 200, normals_agree: 190, clutter: 2, ..Default::default() },
            heuristic: 1.0,
        };
        // The same scan support, but the surface carries on all around it: another part.
        let on_larger_part = Evidence {
            support: Support { outline_edges: 5, outline_continued: 45, ..good.support },
            surface: SurfaceEvidence { clutter: 150, ..good.surface },
            ..good
        };
        let (p, q) = (c.probability(&good), c.probability(&on_larger_part));
        assert!(p > 0.9 && q < 0.5, "good {p}, on a larger part {q}");
        assert!(c.probability(&Evidence::default()) < 0.1);
    }

    #[test]
    fn surface_features_are_the_ones_surface_evidence_gives() {
        assert_eq!(SURFACE_FEATURES.map(|k| FEATURES[k]), ["clutter", "normal_agreement"]);
    }

    #[test]
    fn feature_order_in_the_file_does_not_matter() {
        let text = include_str!("../../models/confidence/calibration.json");
        let mut v: serde_json::Value = serde_json::from_str(text).unwrap();
        v["features"].as_array_mut().unwrap().reverse();
        v["weights"].as_array_mut().unwrap().reverse();
        assert_eq!(&Calibration::from_json(&v.to_string()).unwrap(), Calibration::embedded());
    }

    #[test]
    fn mismatched_calibration_files_are_refused() {
        let text = include_str!("../../models/confidence/calibration.json");
        let mut v: serde_json::Value = serde_json::from_str(text).unwrap();
        v["features"][0] = "something_else".into();
        assert!(matches!(Calibration::from_json(&v.to_string()), Err(CalibrationError::Features { .. })));
        let mut v: serde_json::Value = serde_json::from_str(text).unwrap();
        v["weights"].as_array_mut().unwrap().pop();
        assert!(matches!(Calibration::from_json(&v.to_string()), Err(CalibrationError::Weights { .. })));
        let mut v: serde_json::Value = serde_json::from_str(text).unwrap();
        v["version"] = 99.into();
        assert!(matches!(Calibration::from_json(&v.to_string()), Err(CalibrationError::Version { .. })));
        assert!(matches!(Calibration::from_json("{"), Err(CalibrationError::Json(_))));
    }

    #[test]
    fn a_surface_continuing_past_the_model_is_clutter() {
        // The model: a 10 x 10 mm patch of the plane z = 0.3 facing the camera; the scene: the
        // same plane 30 x 30 mm (a larger part), then only the patch (the part alone).
        let v = 0.001f32;
        let grid = |half: i32| -> Vec<Point3<f32>> {
            (-half..=half)
                .flat_map(|i| (-half..=half).map(move |j| Point3::new(i as f32 * v, j as f32 * v, 0.0)))
                .collect()
        };
        let samples = grid(5);
        let normals = vec![Vector3::new(0.0, 0.0, -1.0); samples.len()];
        let pose = Pose::translation(0.0, 0.0, 0.3);
        let params = VerifyParams::for_voxel(v);
        let scene_of = |half| {
            let pts: Vec<Point3<f32>> = grid(half).iter().map(|p| Point3::new(p.x, p.y, 0.3)).collect();
            let ns = vec![Vector3::new(0.0, 0.0, -1.0); pts.len()];
            OrientedCloud::new(pts, ns)
        };
        let model = ModelSurface::new(&samples, &normals, Point3::origin(), 0.0075, params.sample_spacing);
        let big = surface_evidence(&model, &pose, &scene_of(15), &scene_of(15), &params);
        let alone = surface_evidence(&model, &pose, &scene_of(5), &scene_of(5), &params);
        let e = |surface| Evidence { surface, ..Evidence::default() };
        let c = Calibration::embedded();
        for s in [big, alone, SurfaceEvidence::default()] {
            assert!(c.probability(&e(s)) <= c.bound_before_surface(&e(s)) + 1e-15);
        }
        assert_eq!((alone.explained, alone.clutter, alone.normals_agree), (121, 0, 121));
        assert!(big.explained > 121, "points within tolerance past the edge are explained: {big:?}");
        assert!(big.clutter > 40 && big.clutter_ratio() > 0.15, "{big:?}");
    }

    #[test]
    fn a_surface_continuing_far_past_the_model_is_far_clutter() {
        // A 20 x 20 mm patch of a plane facing the camera; the scene: that plane 50 x 50 mm (a
        // larger part), then only the patch.
        let v = 0.001f32;
        let plane = |half: i32, step: i32, z: f32| -> OrientedCloud {
            let pts: Vec<Point3<f32>> = (-half..=half)
                .step_by(step as usize)
                .flat_map(|i| {
                    (-half..=half)
                        .step_by(step as usize)
                        .map(move |j| Point3::new(i as f32 * v, j as f32 * v, z))
                })
                .collect();
            let ns = vec![Vector3::new(0.0, 0.0, -1.0); pts.len()];
            OrientedCloud::new(pts, ns)
        };
        let patch = plane(10, 1, 0.0);
        let radius = (2.0f64).sqrt() * 0.010;
        let params = VerifyParams::for_voxel(v);
        let model =
            ModelSurface::new(&patch.points, &patch.normals, Point3::origin(), radius, params.sample_spacing);
        let pose = Pose::translation(0.0, 0.0, 0.3);
        let big = surface_evidence(&model, &pose, &plane(25, 1, 0.3), &plane(25, 1, 0.3), &params);
        let alone = surface_evidence(&model, &pose, &plane(10, 1, 0.3), &plane(10, 2, 0.3), &params);
        assert_eq!((alone.far_clutter, alone.far_clutter_ratio()), (0, 0.0), "{alone:?}");
        // From the 2 mm tolerance out to 0.4 radii (5.7 mm), all round: a third of the points.
        assert!(big.far_clutter_ratio() > MAX_FAR_CLUTTER, "{big:?}");
        // Points 5 mm past an edge: beyond the near band's 4 voxels, within the far band's 5.7 mm.
        let ring = surface_evidence(&model, &pose, &plane(10, 1, 0.3), &plane(15, 15, 0.3), &params);
        assert!(ring.far_clutter >= 4, "{ring:?}");
        assert!(big.on_larger_part() && !alone.on_larger_part());
        // A neighbour's face meeting the patch's edges at 25 degrees (a roof around it): within
        // the near band's 30 degrees and two voxels for a few millimetres, but it does not carry
        // the patch's face on, so it is no far clutter.
        let tilt = 25f32.to_radians();
        let roof: Vec<(Point3<f32>, Vector3<f32>)> = (-25..=25)
            .flat_map(|i| (-25..=25).map(move |j| (i as f32 * v, j as f32 * v)))
            .map(|(x, y)| {
                let past = (x.abs() - 0.010).max(y.abs() - 0.010).max(0.0);
                let n = if past == 0.0 {
                    Vector3::new(0.0, 0.0, -1.0)
                } else if x.abs() >= y.abs() {
                    Vector3::new(x.signum() * tilt.sin(), 0.0, -tilt.cos())
                } else {
                    Vector3::new(0.0, y.signum() * tilt.sin(), -tilt.cos())
                };
                (Point3::new(x, y, 0.3 + past * tilt.tan()), n)
            })
            .collect();
        let roof = OrientedCloud::new(roof.iter().map(|p| p.0).collect(), roof.iter().map(|p| p.1).collect());
        let leaning = surface_evidence(&model, &pose, &roof, &roof, &params);
        assert!(leaning.clutter > 0, "the near band counts it: {leaning:?}");
        assert_eq!(leaning.far_clutter, 0, "{leaning:?}");
    }

    /// The mixed bins' wrong tees: a tee in the corner of a box, its flange on the box's top
    /// face, its end on the box's end face, its stem inside, explains only box faces, and the
    /// box's faces go on past it. The same tee scanned alone is no part of a larger one.
    #[test]
    fn a_tee_in_the_corner_of_a_box_lies_on_a_larger_part() {
        use nalgebra::{Rotation3, Translation3, UnitQuaternion};
        use rand::SeedableRng;

        use crate::synth::render::{RenderItem, back_project, render};
        use crate::synth::shapes::builtin;
        let k = crate::synth::bin::Intrinsics::from_fov(640, 480, 40.0);
        let (tee, block) = (builtin("tee").unwrap(), builtin("box").unwrap());
        let model =
            crate::model::PreparedModel::prepare(&tee, &crate::model::PrepareParams::default()).unwrap();
        // The box's top face (+y) toward the camera, tilted to show its end (+z) and side (+x).
        let turn = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.5)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), -std::f64::consts::FRAC_PI_2 + 0.8);
        let box_pose =
            Pose::from_parts(Translation3::new(0.0, 0.0, 0.3), UnitQuaternion::from_rotation_matrix(&turn));
        // The tee spans x -20..20 and y 0..30 mm: 5 mm along x and 15 mm down y puts its flange
        // on the box's top face (y = 15) and its end flush with the box's side (x = 25).
        let tee_pose = box_pose * Pose::translation(0.005, -0.015, 0.0);
        let params = VerifyParams::for_voxel(model.voxel as f32);
        let normals = model.samples.normals.clone().unwrap();
        let surface = ModelSurface::new(
            &model.samples.points,
            &normals,
            model.center,
            model.radius,
            params.sample_spacing,
        );
        let evidence = |mesh, pose| {
            let img = render(&[RenderItem { mesh, pose, label: 0 }], &k);
            let scan = back_project(&img, &k, 0.0, &mut rand_chacha::ChaCha8Rng::seed_from_u64(1));
            let scan = crate::cloud::PointCloud::new(scan.points);
            let scene =
                crate::scene::prepare_scene(&scan, &model, true, crate::deadline::Deadline::NONE).unwrap();
            surface_evidence(&surface, &tee_pose, &scene.fine, &scene.coarse, &params)
        };
        let (on_box, alone) = (evidence(&block, box_pose), evidence(&tee, tee_pose));
        // 0.33 here: the box's faces carry the tee's on exactly, so the strict far test counts
        // them nearly as the lenient one of BENCHMARKS.md section 31 did (0.34).
        assert!(on_box.on_larger_part(), "{:.3} {on_box:?}", on_box.far_clutter_ratio());
        assert!(
            !alone.on_larger_part() && alone.far_clutter_ratio() < 0.1,
            "{:.3} {alone:?}",
            alone.far_clutter_ratio()
        );
        assert!(
            alone.far_explained * 2 > on_box.far_explained,
            "the tee's surface is seen in both: {alone:?} {on_box:?}"
        );
    }
}
