//! The bin and the camera above it, sized like the bench sets (`tools/sim/make_bench.py`
//! `bin_for`, `sim_bin.py` `camera_height_for_bin`), so that synthetic scenes have the bench's
//! point density and framing whatever the object size.
//!
//! Frames: the bin frame ("world") has its origin at the centre of the floor's top face, z up.
//! The camera looks straight down from above the centre, in the OpenCV convention (x right, y
//! down, z forward): `T_cam_world = [diag(1, -1, -1) | (0, 0, h)]`.

use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::shapes::box_mesh;
use crate::cloud::Mesh;
use crate::geometry::Pose;

/// An open box: floor and four walls, all `wall` thick; `inner` = (x, y, wall height) in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BinSpec {
    pub inner: [f64; 3],
    pub wall: f64,
}

/// Default wall (and floor) thickness, as in the bench.
pub const WALL_M: f64 = 0.008;

impl BinSpec {
    /// Inner half-extents in x and y.
    pub fn half_inner(&self) -> [f64; 2] {
        [self.inner[0] / 2.0, self.inner[1] / 2.0]
    }

    /// The bin as five closed boxes (floor with its top at z = 0 spanning the outer footprint, two
    /// long walls spanning the full outer length in y, two short walls between them). They touch
    /// but do not need to be merged: the renderer only sees the surfaces.
    pub fn meshes(&self) -> Vec<Mesh> {
        let [x, y, h] = self.inner;
        let w = self.wall;
        let part = |size: [f64; 3], c: [f64; 3]| {
            let mut m = box_mesh(size);
            for v in &mut m.vertices {
                v.x += c[0] as f32;
                v.y += c[1] as f32;
                v.z += c[2] as f32;
            }
            m
        };
        vec![
            part([x + 2.0 * w, y + 2.0 * w, w], [0.0, 0.0, -w / 2.0]),
            part([w, y + 2.0 * w, h], [-(x + w) / 2.0, 0.0, h / 2.0]),
            part([w, y + 2.0 * w, h], [(x + w) / 2.0, 0.0, h / 2.0]),
            part([x, w, h], [0.0, -(y + w) / 2.0, h / 2.0]),
            part([x, w, h], [0.0, (y + w) / 2.0, h / 2.0]),
        ]
    }

    /// One mesh of all parts (for callers that want a single render item).
    pub fn mesh(&self) -> Mesh {
        let mut out = Mesh::default();
        for m in self.meshes() {
            let base = out.vertices.len() as u32;
            out.vertices.extend(m.vertices);
            out.faces.extend(m.faces.iter().map(|f| f.map(|i| i + base)));
        }
        out
    }
}

/// Inner bin size (x, y, wall height) in metres for `n_max` copies of a part with these extents,
/// rounded to 1 mm: a 4:3 footprint whose area holds n_max x (largest x second extent) / 2
/// (about two layers), at least 2.2 x the largest extent long; walls max(largest extent,
/// 2 x smallest extent, 5 cm) high, at most 15 cm.
pub fn bin_for(extents: [f64; 3], n_max: usize) -> [f64; 3] {
    let layers = 2.0;
    let mut s = extents;
    s.sort_by(|a, b| b.total_cmp(a));
    let area = n_max as f64 * s[0] * s[1] / layers;
    let x = (area * 4.0 / 3.0).sqrt().max(2.2 * s[0]);
    let y = 0.75 * x;
    let h = s[0].max(2.0 * s[2]).clamp(0.05, 0.15);
    let mm = |v: f64| (v * 1000.0).round() / 1000.0;
    [mm(x), mm(y), mm(h)]
}

/// Pinhole intrinsics of the simulated depth camera (OpenCV convention): the ray of pixel (u, v)
/// (integer column, row) is ((u - cx) / fx, (v - cy) / fy, 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// fx = fy = (H/2) / tan(fov/2) for a vertical field of view, principal point at the image
    /// centre (W/2, H/2): the optical axis is the ray of pixel (W/2, H/2).
    pub fn from_fov(width: u32, height: u32, fov_vertical_deg: f64) -> Self {
        let f = (height as f64 / 2.0) / (fov_vertical_deg.to_radians() / 2.0).tan();
        Self { width, height, fx: f, fy: f, cx: width as f64 / 2.0, cy: height as f64 / 2.0 }
    }

    /// Row-major K.
    pub fn k(&self) -> [f64; 9] {
        [self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0]
    }
}

/// Camera height above the floor so that the outer rim of the bin spans `fill` of the image
/// width or height, whichever binds first.
pub fn camera_height_for_bin(bin: &BinSpec, fov_vertical_deg: f64, res: (u32, u32), fill: f64) -> f64 {
    let tv = (fov_vertical_deg.to_radians() / 2.0).tan();
    let th = tv * res.0 as f64 / res.1 as f64;
    let [x, y, hb] = bin.inner;
    let w = bin.wall;
    let d = ((x + 2.0 * w) / (2.0 * th * fill)).max((y + 2.0 * w) / (2.0 * tv * fill));
    hb + d
}

/// Camera straight down at height `h` above the floor centre: maps bin-frame points to the
/// camera frame (x right, y down, z forward).
pub fn t_cam_world(h: f64) -> Pose {
    let flip = Rotation3::from_matrix_unchecked(Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)));
    Pose::from_parts(Translation3::new(0.0, 0.0, h), UnitQuaternion::from_rotation_matrix(&flip))
}

#[cfg(test)]
mod tests {
    use nalgebra::Point3;

    use super::*;
    use crate::geometry::symmetry::{is_watertight, mass_properties};

    #[test]
    fn bin_sizes_match_the_bench_table() {
        // The dev bench's README table (extents from models.json, n_max from the config).
        let cases = [
            ([0.018475, 0.016, 0.0464], 20, [0.107, 0.080, 0.050]),
            ([0.027711, 0.024, 0.0148], 20, [0.094, 0.071, 0.050]),
            ([0.053996, 0.053996, 0.01], 16, [0.176, 0.132, 0.054]),
            ([0.163, 0.123195, 0.187434], 7, [0.412, 0.309, 0.150]),
        ];
        for (ext, n, want) in cases {
            let got = bin_for(ext, n);
            for k in 0..3 {
                assert!((got[k] - want[k]).abs() < 1.5e-3, "{ext:?}: {got:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn camera_matches_the_bench() {
        // l_bracket_000: bin 0.073 x 0.055 x 0.05, camera at 0.2024 m, fx = 659.394581.
        let bin = BinSpec { inner: [0.073, 0.055, 0.05], wall: WALL_M };
        let h = camera_height_for_bin(&bin, 40.0, (640, 480), 0.64);
        assert!((h - 0.20239913).abs() < 1e-7, "{h}");
        let k = Intrinsics::from_fov(640, 480, 40.0);
        assert!((k.fx - 659.394581).abs() < 1e-6);
        assert_eq!((k.cx, k.cy), (320.0, 240.0));
        // The floor centre is on the optical axis at depth h; bin +y is image up (camera -y).
        let t = t_cam_world(h);
        assert!((t * Point3::origin() - Point3::new(0.0, 0.0, h)).norm() < 1e-12);
        let p = t * Point3::new(0.01, 0.02, 0.03);
        assert!((p - Point3::new(0.01, -0.02, h - 0.03)).norm() < 1e-12);
        let m = crate::geometry::transform::pose_to_row_major(&t);
        let want = [1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, h, 0.0, 0.0, 0.0, 1.0];
        assert!(m.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-12), "{m:?}");
    }

    #[test]
    fn bin_geometry() {
        let bin = BinSpec { inner: [0.1, 0.075, 0.05], wall: WALL_M };
        let parts = bin.meshes();
        assert_eq!(parts.len(), 5);
        let vol: f64 = parts.iter().map(|m| mass_properties(m).volume).sum();
        let outer = (0.1 + 0.016) * (0.075 + 0.016);
        let want = outer * 0.008 + (outer - 0.1 * 0.075) * 0.05;
        assert!((vol - want).abs() < 1e-9, "{vol} vs {want}");
        assert!(parts.iter().all(is_watertight));
        let all = bin.mesh();
        let (lo, hi) = crate::geometry::sampling::bounds(&all.vertices);
        assert!((lo.z + 0.008).abs() < 1e-6 && (hi.z - 0.05).abs() < 1e-6);
        assert!((hi.x - 0.058).abs() < 1e-6 && (lo.y + 0.0455).abs() < 1e-6);
    }
}
