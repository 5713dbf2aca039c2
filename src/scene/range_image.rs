//! A range image rebuilt from a scan: the nearest depth seen along each viewing ray.
//!
//! Verification must know where the sensor saw *through* a hypothesised object, which needs
//! the scan as an image, not a bag of points. Scans arrive as clouds in the camera frame
//! (camera at the origin, looking along +z); binning the points by their normalised image
//! coordinates (x/z, y/z) at the scan's own angular pitch recovers that image without knowing
//! the intrinsics.

use nalgebra::Point3;
use rayon::prelude::*;
use rustc_hash::FxHashMap;

use crate::geometry::KdIndex;

/// What a cell saw: the nearest depth and whether that return is background (a removed
/// support plane), which must not count as support for a part.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Return {
    pub depth: f32,
    pub background: bool,
}

/// Depth per angular cell; cells without a return are absent.
#[derive(Debug, Clone)]
pub struct RangeImage {
    /// Angular cell size (radians, in normalised image coordinates).
    pub pitch: f64,
    /// Where the cell grid starts, in cells: a point at normalised coordinates (a, b) is in
    /// cell (floor(a / pitch + origin.0), floor(b / pitch + origin.1)). Zero for a scan of
    /// unknown origin; a depth image's pixels are centred in their cells (the cell is the pixel).
    pub origin: (f64, f64),
    cells: FxHashMap<(i32, i32), Return>,
}

impl RangeImage {
    /// Builds the image from scan points (those with z <= 0 are behind the camera and skipped);
    /// `background(i)` tells whether point `i` belongs to the background. Returns closer than
    /// `min_spacing` (metres) to each other are one sample: see [`estimate_pitch`].
    pub fn from_points(points: &[Point3<f32>], min_spacing: f32, background: impl Fn(usize) -> bool) -> Self {
        Self::on_grid(points, estimate_pitch(points, min_spacing).pitch, (0.0, 0.0), background)
    }

    /// The image at `pitch` (radians, normalised image coordinates) on a grid starting at
    /// `origin` (cells). A depth image's pixels lie exactly on multiples of the pitch: on a
    /// grid without the half-cell offset every one of them would sit on a cell boundary,
    /// split by rounding between two cells.
    pub fn on_grid(
        points: &[Point3<f32>],
        pitch: f64,
        origin: (f64, f64),
        background: impl Fn(usize) -> bool,
    ) -> Self {
        let mut cells: FxHashMap<(i32, i32), Return> = FxHashMap::default();
        cells.reserve(points.len());
        for (i, p) in points.iter().enumerate() {
            if let Some(c) = cell_of(p, pitch, origin) {
                let r = Return { depth: p.z, background: background(i) };
                cells
                    .entry(c)
                    .and_modify(|old| {
                        if p.z < old.depth {
                            *old = r
                        }
                    })
                    .or_insert(r);
            }
        }
        Self { pitch, origin, cells }
    }

    /// Cell of a point, `None` behind the camera.
    pub fn cell(&self, p: &Point3<f32>) -> Option<(i32, i32)> {
        cell_of(p, self.pitch, self.origin)
    }

    /// The return in the cell of `p`, falling back to the nearest of its 4-neighbours (a scan's
    /// pitch is estimated, so a return can land one cell over).
    pub fn return_at(&self, p: &Point3<f32>) -> Option<Return> {
        let c = self.cell(p)?;
        if let Some(&r) = self.cells.get(&c) {
            return Some(r);
        }
        [(1, 0), (-1, 0), (0, 1), (0, -1)]
            .iter()
            .filter_map(|d| self.cells.get(&(c.0 + d.0, c.1 + d.1)).copied())
            .min_by(|a, b| a.depth.total_cmp(&b.depth))
    }

    /// Depth seen along the ray of `p` (see [`Self::return_at`]).
    pub fn depth_at(&self, p: &Point3<f32>) -> Option<f32> {
        self.return_at(p).map(|r| r.depth)
    }

    pub fn len(&self) -> usize {
        self.cells.len()
    }

    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }
}

fn cell_of(p: &Point3<f32>, pitch: f64, origin: (f64, f64)) -> Option<(i32, i32)> {
    if p.z <= 0.0 {
        return None;
    }
    let (u, v) = (p.x as f64 / p.z as f64 / pitch + origin.0, p.y as f64 / p.z as f64 / pitch + origin.1);
    (u.abs() < 1e9 && v.abs() < 1e9).then(|| (u.floor() as i32, v.floor() as i32))
}

/// Neighbours looked at per sampled point: a point repeated up to this many times still finds
/// a neighbour that is not one of its own copies.
const PITCH_NEIGHBOURS: usize = 16;

/// What [`estimate_pitch`] measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PitchEstimate {
    /// Radians (normalised image coordinates).
    pub pitch: f64,
    /// Share of the sampled returns with another return within the spacing: 0 for a real
    /// scan, so that the caller merges repeated returns only where there are some.
    pub repeated: f64,
}

/// The pixel pitch of a scan taken as an image: the median angular distance (in normalised
/// image coordinates) between neighbouring returns, where returns closer than `min_spacing`
/// metres (at their depth) are one sample, represented by the first of them in the scan's
/// order. Returns that close are the same surface sample sent twice (a client that repeats or
/// jitters points, or merges two captures): counting them made the pitch collapse toward
/// zero, every cell of the image a hole and every pose unverifiable, and even a nearest copy
/// of a neighbour biased it. A real scanner's pixels are wider than `min_spacing` (a quarter
/// of the model voxel), so every return of an ordinary scan represents itself and the
/// estimate is its pixel pitch exactly.
pub fn estimate_pitch(points: &[Point3<f32>], min_spacing: f32) -> PitchEstimate {
    let fallback = PitchEstimate { pitch: 1e-3, repeated: 0.0 };
    let (proj, depth): (Vec<Point3<f32>>, Vec<f32>) =
        points.iter().filter(|p| p.z > 0.0).map(|p| (Point3::new(p.x / p.z, p.y / p.z, 0.0), p.z)).unzip();
    if proj.len() < 2 {
        return fallback;
    }
    let index = KdIndex::new(&proj);
    let floor = |i: usize| (min_spacing / depth[i]).max(0.0);
    // The first of the returns within the floor of point `i` is `i` itself.
    let represents = |i: usize| index.within(&proj[i], floor(i)).into_iter().all(|k| k >= i);
    let step = (proj.len() / 2000).max(1);
    // The distance from `i` to the nearest return beyond its floor that is a first return.
    let neighbour = |i: usize| {
        index
            .knn(&proj[i], PITCH_NEIGHBOURS + 1)
            .into_iter()
            .find(|n| n.distance > floor(i) && represents(n.index))
            .map(|n| n.distance)
    };
    // Per sampled return: whether it repeats an earlier one, and its distance to the next
    // return. Independent queries, in parallel (the median below does not depend on order).
    let per_sample = |i: usize| -> (bool, Option<f32>) {
        // The common case, every return of a real scan: the nearest other return is beyond
        // the floor (so `i` repeats nothing) and is a first return itself.
        let nearest = index.knn(&proj[i], 2).into_iter().find(|n| n.index != i);
        match nearest {
            Some(n) if n.distance > floor(i) => {
                (false, if represents(n.index) { Some(n.distance) } else { neighbour(i) })
            }
            // A copy: its first return is sampled (or not) in its own right.
            Some(_) => (true, if represents(i) { neighbour(i) } else { None }),
            None => (false, None),
        }
    };
    let samples: Vec<(bool, Option<f32>)> =
        (0..proj.len()).into_par_iter().step_by(step).map(per_sample).collect();
    let (sampled, repeated) = (samples.len(), samples.iter().filter(|s| s.0).count());
    let mut d: Vec<f32> = samples.into_iter().filter_map(|s| s.1).collect();
    if d.is_empty() {
        return fallback;
    }
    d.sort_by(f32::total_cmp);
    PitchEstimate { pitch: d[d.len() / 2] as f64, repeated: repeated as f64 / sampled as f64 }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pinhole scan of a plane at depth z.
    fn plane_scan(f: f32, z: f32, w: i32, h: i32) -> Vec<Point3<f32>> {
        let mut pts = Vec::new();
        for v in 0..h {
            for u in 0..w {
                let (x, y) = ((u - w / 2) as f32 / f, (v - h / 2) as f32 / f);
                pts.push(Point3::new(x * z, y * z, z));
            }
        }
        pts
    }

    #[test]
    fn recovers_pitch_and_depth() {
        let pts = plane_scan(600.0, 0.5, 80, 60);
        let img = RangeImage::from_points(&pts, 1e-4, |_| false);
        assert!((img.pitch - 1.0 / 600.0).abs() < 1e-6, "{}", img.pitch);
        assert!(img.len() >= 80 * 60 * 9 / 10);
        // A point in front of the plane on some ray sees the plane's depth.
        let q = Point3::new(0.01f32, 0.005, 0.3);
        assert!((img.depth_at(&q).unwrap() - 0.5).abs() < 1e-5);
        // Outside the scan: nothing.
        assert!(img.depth_at(&Point3::new(1.0, 0.0, 0.3)).is_none());
        assert!(img.depth_at(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn repeated_and_jittered_points_keep_the_pitch() {
        let pts = plane_scan(600.0, 0.5, 80, 60);
        let pitch = 1.0 / 600.0;
        // Every point twice, four times, and a copy 20 um off: the pitch stays the pixel's.
        let twice: Vec<_> = pts.iter().flat_map(|p| [*p, *p]).collect();
        let four: Vec<_> = pts.iter().flat_map(|p| [*p; 4]).collect();
        let jitter: Vec<_> =
            pts.iter().flat_map(|p| [*p, Point3::new(p.x + 2e-5, p.y - 1e-5, p.z + 2e-5)]).collect();
        for (what, cloud) in [("twice", &twice), ("four times", &four), ("jittered", &jitter)] {
            let got = estimate_pitch(cloud, 2e-4);
            assert!((got.pitch - pitch).abs() < 1e-3 * pitch, "{what}: {got:?} vs {pitch}");
            assert!(got.repeated > 0.9, "{what}: {got:?}");
        }
        assert_eq!(estimate_pitch(&pts, 2e-4).repeated, 0.0, "a real scan repeats nothing");
        // Without the floor the copies decide (what the probe saw).
        assert!(estimate_pitch(&jitter, 0.0).pitch < 0.1 * pitch);
        // A cloud densified to half the pitch is a finer image, fully covered.
        let dense = plane_scan(1200.0, 0.5, 160, 120);
        let img = RangeImage::from_points(&dense, 2e-4, |_| false);
        assert!((img.pitch - pitch / 2.0).abs() < 0.02 * pitch, "{}", img.pitch);
        assert!(img.len() >= 160 * 120 * 9 / 10);
    }
}
