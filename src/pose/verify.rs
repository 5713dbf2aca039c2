//! Hypothesis verification against the scan: how much of the model's camera-facing surface the
//! scan supports, and how much of it sits where the sensor saw *through* it.
//!
//! Each visible model sample (facing the camera and not hidden by the model itself) falls in
//! one of four classes by comparing its depth with the scan's depth along the same ray:
//! supported (within tolerance), violating (the scan saw a surface behind it, so this space is
//! empty), occluded (something is in front of it) or unknown (no return on that ray).
//! Occluded samples are neutral: parts in a bin hide each other.

use nalgebra::{Point3, Vector3};
use rustc_hash::FxHashMap;

use crate::geometry::Pose;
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
    let ns = rotate_vectors(pose, normals);
    // Front-facing samples: the normal points toward the camera at the origin.
    let front: Vec<usize> =
        (0..pts.len()).filter(|&i| ns[i].dot(&pts[i].coords) < 0.0 && pts[i].z > 0.0).collect();
    // Self-occlusion on a grid coarser than the sample spacing, so the model's own samples
    // cover it without holes: a sample hidden behind a nearer one of the same cell is dropped.
    let mean_z = front.iter().map(|&i| pts[i].z as f64).sum::<f64>() / front.len().max(1) as f64;
    let coarse = (1.5 * params.sample_spacing as f64 / mean_z.max(1e-6)).max(scan.pitch);
    let key = |p: &Point3<f32>| {
        ((p.x as f64 / p.z as f64 / coarse).floor() as i64, (p.y as f64 / p.z as f64 / coarse).floor() as i64)
    };
    let mut nearest: FxHashMap<(i64, i64), f32> = FxHashMap::default();
    for &i in &front {
        nearest.entry(key(&pts[i])).and_modify(|z| *z = z.min(pts[i].z)).or_insert(pts[i].z);
    }
    let mut s = Support::default();
    let mut cells = Vec::new();
    for &i in &front {
        let p = &pts[i];
        if p.z > nearest[&key(p)] + params.tolerance {
            continue; // hidden by the model itself
        }
        s.visible += 1;
        match scan.return_at(p) {
            None => s.unknown += 1,
            Some(r) => {
                let d = r.depth - p.z;
                if d.abs() <= params.tolerance && r.background {
                    // The floor or a wall is where the part's surface would be: not a part.
                    s.unknown += 1;
                } else if d.abs() <= params.tolerance {
                    s.supported += 1;
                    if let Some(c) = scan.cell(p) {
                        cells.push(c);
                    }
                } else if d > 0.0 {
                    s.violating += 1;
                } else {
                    s.occluded += 1;
                }
            }
        }
    }
    (s, cells)
}

/// Confidence in [0, 1]: consistency, scaled down while the supported part is small.
pub fn confidence(s: &Support, params: &VerifyParams) -> f64 {
    let c = s.consistency();
    let cov = (s.coverage() / params.full_coverage).min(1.0);
    c * c * cov
}
