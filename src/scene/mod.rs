//! The prepared scene, once per request: the scan resampled at the model's voxel size with
//! normals, support planes removed, a coarser copy at the pair-feature step, and the range
//! image used by verification. Every stage above (focusing, matching, the learned stages,
//! verification) reads a [`SceneData`]; none of them changes it.

pub mod background;
pub mod error;
pub mod frame;
pub mod range_image;

use std::sync::Arc;

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use self::background::{Plane, PlaneRemoval, remove_support_planes};
pub use self::error::SceneError;
use self::range_image::{RangeImage, estimate_pitch};
use crate::cloud::PointCloud;
use crate::deadline::Deadline;
use crate::geometry::KdIndex;
use crate::geometry::grid_index::GridIndex;
use crate::geometry::normals::estimate_normals_within;
use crate::geometry::voxel::{VoxelGrid, voxel_downsample, voxel_grid_indexed};
use crate::model::PreparedModel;

/// Oriented points with a spatial index.
pub struct OrientedCloud {
    pub points: Vec<Point3<f32>>,
    pub normals: Vec<Vector3<f32>>,
    pub index: KdIndex,
}

impl OrientedCloud {
    pub fn new(points: Vec<Point3<f32>>, normals: Vec<Vector3<f32>>) -> Self {
        let index = KdIndex::new(&points);
        Self { points, normals, index }
    }

    /// The subset at `indices`, re-indexed.
    pub fn subset(&self, indices: &[usize]) -> OrientedCloud {
        OrientedCloud::new(
            indices.iter().map(|&i| self.points[i]).collect(),
            indices.iter().map(|&i| self.normals[i]).collect(),
        )
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// Everything the stages read about the scene.
pub struct SceneData {
    pub num_input_points: usize,
    /// Voxel-level points without the support planes.
    pub fine: OrientedCloud,
    /// The same at the pair-feature step.
    pub coarse: OrientedCloud,
    pub planes: Vec<Plane>,
    /// Shared: the scan itself never changes between rounds.
    pub range: Arc<RangeImage>,
}

impl SceneData {
    /// The scene without the points lying within `radius` of `explained` (posed samples of
    /// instances already found), for another round of focusing on what is left. The samples
    /// are sorted into cells of `radius`, where each point's question (anything that near?)
    /// reads a few cells. The two clouds are independent, and each point's question too: all
    /// at once (a tree build is one thread's work).
    pub fn without(&self, explained: &[Point3<f32>], radius: f32) -> SceneData {
        let grid = GridIndex::new(explained, radius);
        let keep = |c: &OrientedCloud| -> OrientedCloud {
            let kept: Vec<usize> = (0..c.len())
                .into_par_iter()
                .filter(|&i| grid.nearest_within(&c.points[i], radius).is_none())
                .collect();
            c.subset(&kept)
        };
        let (fine, coarse) = rayon::join(|| keep(&self.fine), || keep(&self.coarse));
        SceneData {
            num_input_points: self.num_input_points,
            fine,
            coarse,
            planes: self.planes.clone(),
            range: Arc::clone(&self.range),
        }
    }
}

/// Smallest scene worth registering against (after resampling).
const MIN_POINTS: usize = 16;

/// A scene wider than this (bounding-box diagonal, metres) is beyond what depth cameras see...
pub const MAX_PLAUSIBLE_EXTENT_M: f64 = 25.0;
/// ...and when it is also this many model diameters wide, it is taken for a unit mistake.
pub const MAX_EXTENT_IN_DIAMETERS: f64 = 100.0;

/// Refuses scenes whose size is implausible in metres for this model (a millimetre file gives
/// a scene 1000 times too large, which would otherwise run for long and find nothing).
fn check_scale(scan: &PointCloud, diameter: f64) -> Result<(), SceneError> {
    let extent = extent(&scan.points);
    let ratio = extent / diameter.max(f64::MIN_POSITIVE);
    if extent > MAX_PLAUSIBLE_EXTENT_M && ratio > MAX_EXTENT_IN_DIAMETERS {
        return Err(SceneError::ImplausibleScale { extent, diameter, ratio });
    }
    Ok(())
}

/// Bounding-box diagonal of `points` (0 for none).
pub fn extent(points: &[Point3<f32>]) -> f64 {
    let (lo, hi) = crate::geometry::sampling::bounds(points);
    (hi - lo).cast::<f64>().norm()
}

/// Two returns closer than this (metres) are one return sent twice: a quarter voxel, at most
/// 50 um. Below the pixel spacing of any depth camera at its working distance (0.2 mm at 10 cm
/// for a 640x480 camera, more for everything farther) and below its depth noise, so no two
/// real returns are merged, and above the jitter of a re-sent or re-projected point.
pub fn same_return_distance(voxel: f32) -> f32 {
    (0.25 * voxel).min(50e-6)
}

/// What is known of how a scan was taken.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Acquisition {
    /// Points from anywhere (a file, an array, merged captures): the range image's pitch is
    /// measured between distinct returns, and repeated returns are merged.
    #[default]
    Unknown,
    /// The pixels of one depth image: one return a pixel, at this angular pitch (radians in
    /// normalised image coordinates) on a grid starting at `origin` (cells), both known from
    /// the intrinsics instead of measured: the range image's cells are the pixels.
    DepthImage { pitch: f64, origin: (f64, f64) },
}

impl Acquisition {
    /// A depth image through `k`: neighbouring pixels are 1/fx apart across and 1/fy down; the
    /// finer of the two, as the measured pitch (the nearest neighbour's distance) would be,
    /// with pixel centres in the middle of their cells.
    pub fn of_camera(k: &crate::cloud::Intrinsics) -> Self {
        let pitch = 1.0 / k.fx.max(k.fy);
        let origin = (0.5 + k.cx / (k.fx * pitch), 0.5 + k.cy / (k.fy * pitch));
        Acquisition::DepthImage { pitch, origin }
    }
}

/// Prepares a scan (camera frame, camera at the origin looking along +z) for one model,
/// giving up between its steps once `deadline` has passed.
pub fn prepare_scene(
    scan: &PointCloud,
    model: &PreparedModel,
    remove_planes: bool,
    deadline: Deadline,
) -> Result<SceneData, SceneError> {
    check_scan(scan, model.diameter)?;
    let (returns, surface) =
        returns_and_surface(scan, Acquisition::Unknown, model.voxel as f32, model, remove_planes, deadline);
    Ok(at_model_scale(scan.len(), &returns, surface?, model))
}

/// Prepares a scan for several models at once (a request for several parts): the checks,
/// the de-duplication of repeated returns and the pitch of the range image are done once, so
/// every model's instances are supported by cells of one image (which is what lets instances
/// of different models be told apart by the surface they claim). The resampling at voxel
/// level is per model scale: models with the same voxel and diameter share one scene.
pub fn prepare_scenes(
    scan: &PointCloud,
    acquisition: Acquisition,
    models: &[&PreparedModel],
    remove_planes: bool,
    deadline: Deadline,
) -> Result<Vec<Arc<SceneData>>, SceneError> {
    let largest = models.iter().map(|m| m.diameter).fold(0.0, f64::max);
    let finest = models.iter().map(|m| m.voxel as f32).fold(f32::INFINITY, f32::min);
    check_scan(scan, largest)?;
    let Some(first) = models.first() else { return Ok(Vec::new()) };
    let (returns, first_surface) =
        returns_and_surface(scan, acquisition, finest, first, remove_planes, deadline);
    let mut first_surface = Some(first_surface);
    let mut done: Vec<(ScaleKey, Arc<SceneData>)> = Vec::new();
    let mut scenes = Vec::with_capacity(models.len());
    for model in models {
        let key = ScaleKey::of(model);
        let scene = match done.iter().find(|(k, _)| *k == key) {
            Some((_, s)) => Arc::clone(s),
            None => {
                // The first scale made is the first model's: its surface was made beside
                // the returns.
                let surface = match first_surface.take() {
                    Some(made) => made?,
                    None => Surface::of(returns.points(), model, remove_planes, deadline)?,
                };
                let s = Arc::new(at_model_scale(scan.len(), &returns, surface, model));
                done.push((key, Arc::clone(&s)));
                s
            }
        };
        scenes.push(scene);
    }
    Ok(scenes)
}

/// What the preparation of a scene depends on in a model.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ScaleKey {
    voxel: f64,
    diameter: f64,
    step: f32,
}

impl ScaleKey {
    fn of(model: &PreparedModel) -> Self {
        Self { voxel: model.voxel, diameter: model.diameter, step: model.params.ppf_step_voxels }
    }
}

/// Refuses a scan that cannot be prepared for a model of `diameter`: empty, with a
/// non-finite coordinate, with nothing in front of the camera, or of an implausible scale.
fn check_scan(scan: &PointCloud, diameter: f64) -> Result<(), SceneError> {
    if scan.is_empty() {
        return Err(SceneError::EmptyScene);
    }
    if let Some(i) = scan.points.iter().position(|p| !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()))
    {
        return Err(SceneError::NonFinitePoint { index: i });
    }
    if !scan.points.iter().any(|p| p.z > 0.0) {
        return Err(SceneError::NothingInFront);
    }
    check_scale(scan, diameter)
}

/// The returns of a checked scan and, made beside them, `model`'s surface. The pitch's tree
/// and the voxel grid are each one thread's work, so the two run at once (a dev scene's
/// preparation 0.9x); the surface is made from every return, and made again from the
/// distinct ones in the rare scan that repeats some.
fn returns_and_surface<'a>(
    scan: &'a PointCloud,
    acquisition: Acquisition,
    voxel: f32,
    model: &PreparedModel,
    remove_planes: bool,
    deadline: Deadline,
) -> (Returns<'a>, Result<Surface, SceneError>) {
    let (returns, surface) = rayon::join(
        || Returns::of(scan, acquisition, voxel),
        || Surface::of(&scan.points, model, remove_planes, deadline),
    );
    let surface = match returns.distinct {
        None => surface,
        Some(_) => Surface::of(returns.points(), model, remove_planes, deadline),
    };
    (returns, surface)
}

/// The distinct returns of a checked scan and its pitch as an image.
struct Returns<'a> {
    pitch: f64,
    /// Where the range image's grid starts (cells).
    origin: (f64, f64),
    /// The scan without repeated returns, when it had any.
    distinct: Option<Vec<Point3<f32>>>,
    scan: &'a [Point3<f32>],
}

impl<'a> Returns<'a> {
    /// Finds the repeated returns of a checked `scan` at a spacing set by the finest `voxel`
    /// the scan is prepared at; a depth image has none, and its pitch is known.
    fn of(scan: &'a PointCloud, acquisition: Acquisition, voxel: f32) -> Self {
        if let Acquisition::DepthImage { pitch, origin } = acquisition {
            return Self { pitch, origin, distinct: None, scan: &scan.points };
        }
        // Returns this close to an earlier one are that return again (a client that repeats or
        // jitters points, or merges two captures): one point each, so that the answer does not
        // depend on how many times a point was sent. A real scan has none.
        let same_return = same_return_distance(voxel);
        // The pitch first: measured between distinct returns, and telling whether there are
        // repeated ones to merge at all (a real scan has none, and pays nothing more).
        let pitch = estimate_pitch(&scan.points, same_return);
        let distinct = if pitch.repeated > 0.0 {
            crate::geometry::voxel::distinct_points(&scan.points, same_return)
        } else {
            None
        };
        Self { pitch: pitch.pitch, origin: (0.0, 0.0), distinct, scan: &scan.points }
    }

    fn points(&self) -> &[Point3<f32>] {
        self.distinct.as_deref().unwrap_or(self.scan)
    }
}

/// A scan at one model's voxel size: the grid, its normals and the support planes found.
struct Surface {
    grid: VoxelGrid,
    normals: Vec<Vector3<f32>>,
    /// Per grid point: not on a removed plane.
    keep: Vec<bool>,
    planes: Vec<Plane>,
}

impl Surface {
    fn of(
        points: &[Point3<f32>],
        model: &PreparedModel,
        remove_planes: bool,
        deadline: Deadline,
    ) -> Result<Self, SceneError> {
        let voxel = model.voxel as f32;
        let grid = voxel_grid_indexed(points, voxel as f64);
        if grid.points.len() < MIN_POINTS {
            return Err(SceneError::TooFewPoints { got: grid.points.len(), min: MIN_POINTS });
        }
        deadline.check()?;
        let normals = estimate_normals_within(&grid.points, 12, 3.0 * voxel, Point3::origin()).normals;
        deadline.check()?;
        let (keep, planes) = if remove_planes {
            remove_support_planes(
                &grid.points,
                &normals,
                &PlaneRemoval::for_model(voxel, model.diameter as f32),
            )
        } else {
            (vec![true; grid.points.len()], Vec::new())
        };
        deadline.check()?;
        Ok(Self { grid, normals, keep, planes })
    }
}

/// The scene at one model's scale from its surface: the range image of the returns, and the
/// surface without its planes at voxel level and at the pair-feature step.
fn at_model_scale(
    num_input_points: usize,
    returns: &Returns<'_>,
    surface: Surface,
    model: &PreparedModel,
) -> SceneData {
    let Surface { grid, normals, keep, planes } = surface;
    // Independent, and each mostly one thread's work (an image, two trees): at once.
    let (range, (fine, coarse)) = rayon::join(
        // A scan point is background exactly when its voxel was removed with a plane.
        || {
            RangeImage::on_grid(returns.points(), returns.pitch, returns.origin, |i| {
                !keep[grid.cell_of[i] as usize]
            })
        },
        || {
            let kept: Vec<usize> = (0..grid.points.len()).filter(|&i| keep[i]).collect();
            let fine_points: Vec<Point3<f32>> = kept.iter().map(|&i| grid.points[i]).collect();
            let fine_normals: Vec<Vector3<f32>> = kept.iter().map(|&i| normals[i]).collect();
            let step = model.params.ppf_step_voxels as f64 * model.voxel;
            let coarse =
                voxel_downsample(&PointCloud::with_normals(fine_points.clone(), fine_normals.clone()), step);
            let coarse_normals = coarse.normals.unwrap_or_default();
            rayon::join(
                || OrientedCloud::new(fine_points, fine_normals),
                || OrientedCloud::new(coarse.points, coarse_normals),
            )
        },
    );
    SceneData { num_input_points, fine, coarse, planes, range: Arc::new(range) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_depth_image_is_prepared_at_its_known_pitch_as_at_the_measured_one() {
        let mesh = crate::synth::shapes::builtin("nut").unwrap();
        let model = PreparedModel::prepare(&mesh, &crate::model::PrepareParams::default()).unwrap();
        // quick_scene's camera: 640x480, 40 degrees vertical field of view.
        let fx = crate::synth::bin::Intrinsics::from_fov(640, 480, 40.0).k()[0];
        let scan = PointCloud::new(crate::synth::scene::quick_scene(&mesh, 4, 5).scan.points);
        let measured = prepare_scene(&scan, &model, true, Deadline::NONE).unwrap();
        let k = crate::cloud::Intrinsics { fx, fy: fx, cx: 320.0, cy: 240.0 };
        let known =
            prepare_scenes(&scan, Acquisition::of_camera(&k), &[&model], true, Deadline::NONE).unwrap();
        let rel = (known[0].range.pitch - measured.range.pitch).abs() / measured.range.pitch;
        assert!(rel < 0.01, "known pitch {} vs measured {}", known[0].range.pitch, measured.range.pitch);
        assert_eq!(known[0].fine.len(), measured.fine.len());
        // Every pixel a cell of its own.
        assert_eq!(known[0].range.len(), scan.len());
        assert!(
            known[0].range.len().abs_diff(measured.range.len()) * 100 < measured.range.len(),
            "{} cells vs {} of {} pts; pitch {} vs {}",
            known[0].range.len(),
            measured.range.len(),
            scan.len(),
            known[0].range.pitch,
            measured.range.pitch
        );
    }
}
