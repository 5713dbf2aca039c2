//! Hypothesis verification against the scan: how much of the model's camera-facing surface the
//! scan supports, and how much of it sits where the sensor saw *through* it.
//!
//! Each visible model sample (facing the camera and not hidden by the model itself) falls in
//! one of four classes by comparing its depth with the scan's depth along the same ray:
//! supported (within tolerance), violating (the scan saw a surface behind it, so this space is
//! empty), occluded (something is in front of it) or unknown (no return on that ray).
//! Occluded samples are neutral: parts in a bin hide each other.
//!
//! The outline is checked too (the depth-edge test of the point-pair methods that led the BOP
//! challenge): just outside the pose's silhouette the scan must fall away (a depth edge), hide
//! it (an occluder) or show nothing. Where it carries on at the part's depth, the surface goes
//! on beyond the model: the pose sits on a larger part (a pinion placed on a spur gear).

use nalgebra::{Point3, Vector3};
use rustc_hash::FxHashMap;

use crate::geometry::Pose;
use crate::geometry::normals::{covariance, smallest_eigen};
use crate::geometry::transform::{rotate_vectors, transform_points};
use crate::scene::range_image::RangeImage;

/// Counts of a verified pose.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Support {
    /// Samples facing the camera and not self-occluded.
    pub visible: usize,
    pub supported: usize,
    pub violating: usize,
    pub occluded: usize,
    /// No return on the ray, or only a background (support plane) return at the sample's depth.
    pub unknown: usize,
    /// Probes just outside the silhouette that saw a depth edge, background or nothing.
    pub outline_edges: usize,
    /// Probes just outside the silhouette where the scan carries on at the part's depth.
    pub outline_continued: usize,
    /// Mean |depth difference| of the supported samples, in tolerances: a right pose fits to
    /// the sensor noise, a pose on a similar part (an M8 shank on an M10 one) only roughly.
    pub mean_residual: f64,
    /// How far the supported samples are from lying in one plane: sqrt(smallest / largest
    /// principal variance). A pose supported by a flat patch alone is ambiguous with every
    /// other part that has such a patch (a tee seen only by its flange, on a bracket's leg).
    pub relief: f64,
    /// Mean misfit of the observable samples, in tolerances: |depth difference| / tolerance
    /// where supported, 1 where violating or without a return. Finer than `consistency`,
    /// which counts every sample within the tolerance as a hit: it tells apart two turns of a
    /// nearly round part that the tolerance scores alike ([`super::ambiguity`]).
    pub fit_error: f64,
}

impl Support {
    /// Share of the observable samples that the scan supports. A ray without a return counts
    /// against the pose like a seen-through one: in a scan of a bin or a table nothing-there
    /// is what no return means, and poses hanging over the edge of the scan are wrong.
    pub fn consistency(&self) -> f64 {
        let seen = self.supported + self.violating + self.unknown;
        if seen == 0 { 0.0 } else { self.supported as f64 / seen as f64 }
    }

    /// Share of the visible samples the scan supports.
    pub fn coverage(&self) -> f64 {
        if self.visible == 0 { 0.0 } else { self.supported as f64 / self.visible as f64 }
    }

    /// Share of the decided outline probes where the scan carries on past the silhouette.
    pub fn outline_continuation(&self) -> f64 {
        let n = self.outline_edges + self.outline_continued;
        if n == 0 { 0.0 } else { self.outline_continued as f64 / n as f64 }
    }
}

/// Tolerances of the test (metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VerifyParams {
    /// Depth difference within which a sample counts as supported.
    pub tolerance: f32,
    /// Coverage at which the confidence stops growing.
    pub full_coverage: f64,
    /// Spacing of the model samples (their voxel size).
    pub sample_spacing: f32,
}

impl VerifyParams {
    pub fn for_voxel(voxel: f32) -> Self {
        Self { tolerance: 2.0 * voxel, full_coverage: 0.25, sample_spacing: voxel }
    }
}

/// Classifies the model samples at `pose`. Returns the counts and the range-image cells of the
/// supported samples (used to tell duplicates apart from neighbours).
pub fn verify(
    samples: &[Point3<f32>],
    normals: &[Vector3<f32>],
    pose: &Pose,
    scan: &RangeImage,
    params: &VerifyParams,
) -> (Support, Vec<(i32, i32)>) {
    let pts = transform_points(pose, samples);
    let (front, nearest, coarse) = front_samples(&pts, normals, pose, scan, params);
    let key = |p: &Point3<f32>| cell_key(p, coarse);
    let mut s = Support::default();
    let mut cells = Vec::new();
    let mut residual = 0.0f64;
    let mut supported_pts: Vec<Point3<f32>> = Vec::new();
    for &i in &front {
        let p = &pts[i];
        if p.z > nearest[&key(p)] + params.tolerance {
            continue; // hidden by the model itself
        }
        s.visible += 1;
        match along_ray(scan, p, params.tolerance) {
            Ray::Unknown => s.unknown += 1,
            Ray::Supported(d) => {
                s.supported += 1;
                residual += (d / params.tolerance) as f64;
                supported_pts.push(*p);
                if let Some(c) = scan.cell(p) {
                    cells.push(c);
                }
            }
            Ray::Violating => s.violating += 1,
            Ray::Occluded => s.occluded += 1,
        }
    }
    probe_outline(&nearest, coarse, scan, params.tolerance, &mut s);
    s.fit_error = fit_error(residual, s.violating + s.unknown, s.supported);
    if s.supported > 0 {
        s.mean_residual = residual / s.supported as f64;
        s.relief = relief(&supported_pts);
    }
    (s, cells)
}

/// The camera-facing samples of the posed model `pts`, the nearest depth in each cell of the
/// self-occlusion grid, and that grid's cell size (radians). The grid is coarser than the
/// sample spacing, so the model's own samples cover it without holes: a sample hidden behind a
/// nearer one of the same cell is dropped.
fn front_samples(
    pts: &[Point3<f32>],
    normals: &[Vector3<f32>],
    pose: &Pose,
    scan: &RangeImage,
    params: &VerifyParams,
) -> (Vec<usize>, FxHashMap<(i64, i64), f32>, f64) {
    let ns = rotate_vectors(pose, normals);
    // Front-facing samples: the normal points toward the camera at the origin.
    let front: Vec<usize> =
        (0..pts.len()).filter(|&i| ns[i].dot(&pts[i].coords) < 0.0 && pts[i].z > 0.0).collect();
    let mean_z = front.iter().map(|&i| pts[i].z as f64).sum::<f64>() / front.len().max(1) as f64;
    let coarse = (1.5 * params.sample_spacing as f64 / mean_z.max(1e-6)).max(scan.pitch);
    let mut nearest: FxHashMap<(i64, i64), f32> = FxHashMap::default();
    for &i in &front {
        nearest.entry(cell_key(&pts[i], coarse)).and_modify(|z| *z = z.min(pts[i].z)).or_insert(pts[i].z);
    }
    (front, nearest, coarse)
}

fn cell_key(p: &Point3<f32>, coarse: f64) -> (i64, i64) {
    ((p.x as f64 / p.z as f64 / coarse).floor() as i64, (p.y as f64 / p.z as f64 / coarse).floor() as i64)
}

/// [`Support::fit_error`] over the samples marked in `counted` only (the others still hide
/// what lies behind them), and how many of those the scan could judge. Two turns of a nearly
/// round part put most of their surface in the same place; compared on the samples where they
/// differ, the scan's noise on the shared surface no longer swamps the difference
/// ([`super::ambiguity`]).
pub fn fit_error_on(
    samples: &[Point3<f32>],
    normals: &[Vector3<f32>],
    pose: &Pose,
    scan: &RangeImage,
    params: &VerifyParams,
    counted: &[bool],
) -> (f64, usize) {
    let pts = transform_points(pose, samples);
    let (front, nearest, coarse) = front_samples(&pts, normals, pose, scan, params);
    let (mut residual, mut refuted, mut supported) = (0.0f64, 0usize, 0usize);
    for &i in front.iter().filter(|&&i| counted[i]) {
        let p = &pts[i];
        if p.z > nearest[&cell_key(p, coarse)] + params.tolerance {
            continue;
        }
        match along_ray(scan, p, params.tolerance) {
            Ray::Supported(d) => {
                supported += 1;
                residual += (d / params.tolerance) as f64;
            }
            Ray::Violating | Ray::Unknown => refuted += 1,
            Ray::Occluded => {}
        }
    }
    (fit_error(residual, refuted, supported), supported + refuted)
}

/// The mean misfit of the samples the scan judged: a supported one counts its depth
/// difference in tolerances (`residual` is their sum), a refuted or unseen one counts 1.
/// [`verify`] and [`fit_error_on`] both score by it.
fn fit_error(residual: f64, refuted: usize, supported: usize) -> f64 {
    let seen = supported + refuted;
    if seen == 0 { 0.0 } else { (residual + refuted as f64) / seen as f64 }
}

/// What the scan shows along the ray of a model sample at `p`.
enum Ray {
    /// A part's surface within the tolerance of the sample's depth (the depth difference).
    Supported(f32),
    /// The scan saw a surface behind the sample: this space is empty.
    Violating,
    /// Something in front of the sample hides it.
    Occluded,
    /// No return, or only a background (support plane) return at the sample's depth: the floor
    /// or a wall is where the part's surface would be, so not a part.
    Unknown,
}

#[inline]
fn along_ray(scan: &RangeImage, p: &Point3<f32>, tolerance: f32) -> Ray {
    let Some(r) = scan.return_at(p) else { return Ray::Unknown };
    let d = r.depth - p.z;
    if d.abs() <= tolerance {
        if r.background { Ray::Unknown } else { Ray::Supported(d.abs()) }
    } else if d > 0.0 {
        Ray::Violating
    } else {
        Ray::Occluded
    }
}

/// [`Support::consistency`] estimated on at most `max` evenly strided samples, without the
/// self-occlusion and outline tests: a hidden sample of a right pose sees the part's own front
/// in the scan and counts as occluded (neutral) anyway. A few microseconds where [`verify`]
/// takes a fifth of a millisecond: cheap enough to ask of every hypothesis after its coarse
/// alignment, to tell the hopeless ones before the expensive fine stage.
pub fn quick_consistency(
    samples: &[Point3<f32>],
    normals: &[Vector3<f32>],
    pose: &Pose,
    scan: &RangeImage,
    params: &VerifyParams,
    max: usize,
) -> f64 {
    let stride = samples.len().div_ceil(max.max(1)).max(1);
    let (mut supported, mut seen) = (0usize, 0usize);
    for (p, n) in samples.iter().zip(normals).step_by(stride) {
        let p = (pose * p.cast::<f64>()).cast::<f32>();
        let n = (pose.rotation * n.cast::<f64>()).cast::<f32>();
        if n.dot(&p.coords) >= 0.0 || p.z <= 0.0 {
            continue;
        }
        match along_ray(scan, &p, params.tolerance) {
            Ray::Supported(_) => (supported, seen) = (supported + 1, seen + 1),
            Ray::Violating | Ray::Unknown => seen += 1,
            Ray::Occluded => {}
        }
    }
    if seen == 0 { 0.0 } else { supported as f64 / seen as f64 }
}

/// sqrt(smallest / largest eigenvalue) of the points' covariance (0 for coplanar points).
fn relief(points: &[Point3<f32>]) -> f64 {
    let (ev, _) = smallest_eigen(&covariance(points));
    let (lo, hi) = (ev[0].max(0.0), ev[2]);
    if hi > 0.0 { (lo / hi).sqrt() } else { 0.0 }
}

/// Looks one silhouette cell beyond every outline cell of `footprint` (coarse cell -> nearest
/// model depth) and counts what the scan shows there, against the model's depth at the outline.
fn probe_outline(
    footprint: &FxHashMap<(i64, i64), f32>,
    coarse: f64,
    scan: &RangeImage,
    tolerance: f32,
    s: &mut Support,
) {
    for (&(u, v), &z) in footprint {
        for (du, dv) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
            // Two cells clear of the footprint: a one-cell gap between samples is no outline.
            let out = (u + du, v + dv);
            if footprint.contains_key(&out) || footprint.contains_key(&(u + 2 * du, v + 2 * dv)) {
                continue;
            }
            let ray = |k: i64| ((k as f64 + 0.5) * coarse * z as f64) as f32;
            match scan.return_at(&Point3::new(ray(out.0), ray(out.1), z)) {
                None => s.outline_edges += 1,
                Some(r) if r.background || r.depth > z + tolerance => s.outline_edges += 1,
                Some(r) if r.depth < z - tolerance => {} // an occluder: says nothing
                Some(_) => s.outline_continued += 1,
            }
        }
    }
}

/// Confidence in [0, 1]: consistency, scaled down while the supported part is small.
pub fn confidence(s: &Support, params: &VerifyParams) -> f64 {
    let c = s.consistency();
    let cov = (s.coverage() / params.full_coverage).min(1.0);
    c * c * cov
}

#[cfg(test)]
mod tests {
    use nalgebra::{Rotation3, Translation3};

    use super::*;
    use crate::geometry::near_symmetry::tests::{cylinder, scan_of};

    /// A cylinder tilted in front of the camera, and the scan of its camera-facing side.
    fn scanned_cylinder() -> (Vec<Point3<f32>>, Vec<Vector3<f32>>, Pose, RangeImage) {
        let (samples, normals) = cylinder(false);
        let truth = Pose::from_parts(
            Translation3::new(0.01, -0.02, 0.35),
            Rotation3::from_axis_angle(&Vector3::x_axis(), 2.2).into(),
        );
        let (seen, _) = scan_of(false, &truth);
        (samples, normals, truth, RangeImage::from_points(&seen, 1e-5, |_| false))
    }

    /// Counting every sample, the fit error over a subset is the scan test's own; a subset
    /// is judged on its own samples only, still hidden by the others.
    #[test]
    fn the_fit_error_on_a_subset_is_the_scan_tests_restricted() {
        let (samples, normals, truth, range) = scanned_cylinder();
        let params = VerifyParams::for_voxel(0.001);
        let near = Translation3::new(0.0, 0.0, -0.004) * truth; // seen through: misfits of 1
        for pose in [truth, near] {
            let (s, _) = verify(&samples, &normals, &pose, &range, &params);
            let (all, seen) =
                fit_error_on(&samples, &normals, &pose, &range, &params, &vec![true; samples.len()]);
            assert_eq!(seen, s.supported + s.violating + s.unknown);
            assert!((all - s.fit_error).abs() < 1e-12, "{all} against {}", s.fit_error);
        }
        assert!(fit_error_on(&samples, &normals, &near, &range, &params, &vec![true; samples.len()]).0 > 0.9);
        let none = fit_error_on(&samples, &normals, &truth, &range, &params, &vec![false; samples.len()]);
        assert_eq!(none, (0.0, 0));
        // Every other sample: some of them judged, on the same fit.
        let half: Vec<bool> = (0..samples.len()).map(|i| i % 2 == 0).collect();
        let (e, n) = fit_error_on(&samples, &normals, &truth, &range, &params, &half);
        let (s, _) = verify(&samples, &normals, &truth, &range, &params);
        let total = s.supported + s.violating + s.unknown;
        assert!(n > 0 && n < total, "{n} of {total}");
        assert!((e - s.fit_error).abs() < 0.1, "{e} against {}", s.fit_error);
    }

    #[test]
    fn the_quick_consistency_agrees_with_the_full_test() {
        let (samples, normals, truth, range) = scanned_cylinder();
        let params = VerifyParams::for_voxel(0.001);
        let moved = |x: f64, z: f64| Translation3::new(x, 0.0, z) * truth;
        // Right; a few tolerances too near the camera (seen through: violating); half a
        // diameter aside (partly over nothing); beside the part (only rays without a return).
        for (pose, lo, hi) in [
            (truth, 0.9, 1.0),
            (moved(0.0, -0.008), 0.0, 0.1),
            (moved(0.03, 0.0), 0.2, 0.8),
            (moved(0.2, 0.0), 0.0, 0.0),
        ] {
            let quick = quick_consistency(&samples, &normals, &pose, &range, &params, 200);
            let full = verify(&samples, &normals, &pose, &range, &params).0.consistency();
            assert!((lo..=hi).contains(&quick), "quick {quick} not in {lo}..={hi}");
            assert!((quick - full).abs() < 0.1, "quick {quick}, full {full}");
        }
    }

    #[test]
    fn relief_is_zero_for_a_flat_patch_and_large_for_a_solid_corner() {
        let flat: Vec<Point3<f32>> =
            (0..100).map(|i| Point3::new((i % 10) as f32, (i / 10) as f32, 0.5 * (i % 10) as f32)).collect();
        assert!(relief(&flat) < 1e-3, "{}", relief(&flat));
        // Three faces of a cube meeting at a corner: no plane holds them.
        let mut corner = Vec::new();
        for a in 0..10 {
            for b in 0..10 {
                let (a, b) = (a as f32, b as f32);
                corner.extend([Point3::new(a, b, 0.0), Point3::new(a, 0.0, b), Point3::new(0.0, a, b)]);
            }
        }
        assert!(relief(&corner) > 0.4, "{}", relief(&corner));
    }
}
