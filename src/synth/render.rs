//! Depth rendering: a z-buffer rasteriser of triangle meshes in the camera frame, per-pixel
//! labels, BOP visibility counts and back-projection to the scene cloud.
//!
//! A pixel (u, v) stands for the ray through its centre, ((u - cx) / fx, (v - cy) / fy, 1), and
//! its depth is the exact intersection of that ray with the triangle's plane, not an interpolated
//! value: noise-free points then lie on the posed model surface to float precision, which is what
//! the ground-truth checks (and registration error budgets) assume. Coverage uses edge functions in
//! image space with a tiny tolerance, so pixels on a shared edge are never missed (being hit twice
//! is harmless under the z-test).

use nalgebra::{Point3, Vector3};
use rand::Rng;
use rayon::prelude::*;

use super::bin::Intrinsics;
use crate::cloud::Mesh;
use crate::geometry::Pose;

/// Label of the bin and of distractors.
pub const LABEL_BACKGROUND: i32 = -1;
/// Label of a pixel whose ray hits nothing.
pub const LABEL_NONE: i32 = -2;

/// Triangles closer than this to the camera plane (metres) are skipped: the camera is far above
/// everything it looks at, so this never drops visible geometry.
const NEAR: f64 = 1e-3;

/// Rows per parallel band of the z-buffer.
const BAND: usize = 8;

/// A mesh to draw, its mesh-to-camera pose and the label its pixels get.
#[derive(Debug, Clone, Copy)]
pub struct RenderItem<'a> {
    pub mesh: &'a Mesh,
    pub pose: Pose,
    pub label: i32,
}

/// A rendered depth image, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    pub width: usize,
    pub height: usize,
    /// Camera-frame z in metres; `f64::INFINITY` where nothing is hit.
    pub depth: Vec<f64>,
    /// Label of the nearest surface: an instance id, [`LABEL_BACKGROUND`] or [`LABEL_NONE`].
    pub label: Vec<i32>,
}

/// A triangle ready for rasterising: camera-frame vertices, image positions, plane and bounds.
struct Tri {
    s: [[f64; 2]; 3],
    /// Plane normal n and n . a: depth along the ray d is (n . a) / (n . d).
    n: Vector3<f64>,
    na: f64,
    /// Inclusive pixel bounds.
    u0: usize,
    u1: usize,
    v0: usize,
    v1: usize,
    /// Sign of the image-space winding (+1 or -1).
    sign: f64,
    /// Per-edge tolerance (edge length x 1e-7 px) for the inclusive inside test.
    tol: [f64; 3],
    label: i32,
}

fn orient(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

/// Projects one mesh's triangles; those behind the near plane or degenerate in the image are
/// dropped, as are those that cover no pixel centre's bounding box inside the image.
fn project(item: &RenderItem, k: &Intrinsics, out: &mut Vec<Tri>) {
    let m = item.pose.to_homogeneous();
    let r = m.fixed_view::<3, 3>(0, 0).into_owned();
    let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    let cam: Vec<Vector3<f64>> = item.mesh.vertices.iter().map(|p| r * p.coords.cast::<f64>() + t).collect();
    let (w, h) = (k.width as f64, k.height as f64);
    for f in &item.mesh.faces {
        let [a, b, c] = f.map(|i| cam[i as usize]);
        if a.z < NEAR || b.z < NEAR || c.z < NEAR {
            continue;
        }
        let s = [a, b, c].map(|p| [k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy]);
        let area = orient(s[0], s[1], s[2]);
        if area.abs() < 1e-12 {
            continue;
        }
        let umin = s.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min);
        let umax = s.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max);
        let vmin = s.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min);
        let vmax = s.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max);
        if umax < -0.5 || vmax < -0.5 || umin > w - 0.5 || vmin > h - 0.5 {
            continue;
        }
        let (u0, u1) = ((umin - 1e-6).ceil().max(0.0), (umax + 1e-6).floor().min(w - 1.0));
        let (v0, v1) = ((vmin - 1e-6).ceil().max(0.0), (vmax + 1e-6).floor().min(h - 1.0));
        if u0 > u1 || v0 > v1 {
            continue;
        }
        let len = |p: [f64; 2], q: [f64; 2]| ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2)).sqrt();
        let n = (b - a).cross(&(c - a));
        out.push(Tri {
            s,
            n,
            na: n.dot(&a),
            u0: u0 as usize,
            u1: u1 as usize,
            v0: v0 as usize,
            v1: v1 as usize,
            sign: area.signum(),
            tol: [len(s[1], s[2]) * 1e-7, len(s[2], s[0]) * 1e-7, len(s[0], s[1]) * 1e-7],
            label: item.label,
        });
    }
}

/// Calls `hit(u, z)` for every pixel of row `v` the triangle covers, with the exact depth.
#[inline]
fn raster_row(t: &Tri, v: usize, k: &Intrinsics, mut hit: impl FnMut(usize, f64)) {
    let py = v as f64;
    let dy = (py - k.cy) / k.fy;
    // Span of the row inside all three edge half-planes (each is linear in u), widened by a
    // micro-pixel: it only narrows the loop, the per-pixel test below decides. Long slivers
    // (fine tessellations of cylinders) would otherwise scan their whole bounding box.
    let (mut lo, mut hi) = (t.u0 as f64, t.u1 as f64);
    for (e, (p, q)) in [(t.s[1], t.s[2]), (t.s[2], t.s[0]), (t.s[0], t.s[1])].into_iter().enumerate() {
        // w(u) = c - slope * u >= -tol
        let slope = t.sign * (q[1] - p[1]);
        let c = t.sign * ((q[0] - p[0]) * (py - p[1]) + (q[1] - p[1]) * p[0]);
        if slope > 0.0 {
            hi = hi.min((c + t.tol[e]) / slope);
        } else if slope < 0.0 {
            lo = lo.max((c + t.tol[e]) / slope);
        } else if c < -t.tol[e] {
            return;
        }
    }
    if lo > hi + 2e-6 {
        return;
    }
    let ua = ((lo - 1e-6).ceil().max(t.u0 as f64)) as usize;
    let ub = ((hi + 1e-6).floor().min(t.u1 as f64)) as usize;
    for u in ua..=ub {
        let p = [u as f64, py];
        let w0 = t.sign * orient(t.s[1], t.s[2], p);
        let w1 = t.sign * orient(t.s[2], t.s[0], p);
        let w2 = t.sign * orient(t.s[0], t.s[1], p);
        if w0 < -t.tol[0] || w1 < -t.tol[1] || w2 < -t.tol[2] {
            continue;
        }
        let d = Vector3::new((p[0] - k.cx) / k.fx, dy, 1.0);
        let den = t.n.dot(&d);
        if den.abs() < 1e-300 {
            continue;
        }
        let z = t.na / den;
        if z > 0.0 {
            hit(u, z);
        }
    }
}

/// Renders the items into one depth + label image (nearest surface wins; among equal depths the
/// earlier item). Bands of rows are rendered in parallel; the result does not depend on the
/// thread count.
pub fn render(items: &[RenderItem], k: &Intrinsics) -> DepthImage {
    let (w, h) = (k.width as usize, k.height as usize);
    let mut tris = Vec::new();
    for it in items {
        project(it, k, &mut tris);
    }
    let mut depth = vec![f64::INFINITY; w * h];
    let mut label = vec![LABEL_NONE; w * h];
    depth.par_chunks_mut(w * BAND).zip(label.par_chunks_mut(w * BAND)).enumerate().for_each(
        |(band, (d, l))| {
            let (r0, r1) = (band * BAND, (band * BAND + BAND).min(h));
            for t in tris.iter().filter(|t| t.v1 >= r0 && t.v0 < r1) {
                for v in t.v0.max(r0)..=t.v1.min(r1 - 1) {
                    let row = (v - r0) * w;
                    raster_row(t, v, k, |u, z| {
                        if z < d[row + u] {
                            d[row + u] = z;
                            l[row + u] = t.label;
                        }
                    });
                }
            }
        },
    );
    DepthImage { width: w, height: h, depth, label }
}

/// Pixels the mesh covers when rendered alone (BOP's `px_count_all`): the union of its
/// triangles' coverage, no depth test needed.
pub fn coverage(mesh: &Mesh, pose: &Pose, k: &Intrinsics) -> usize {
    let mut tris = Vec::new();
    project(&RenderItem { mesh, pose: *pose, label: 0 }, k, &mut tris);
    if tris.is_empty() {
        return 0;
    }
    let (u0, v0) =
        (tris.iter().map(|t| t.u0).min().unwrap_or(0), tris.iter().map(|t| t.v0).min().unwrap_or(0));
    let (u1, v1) =
        (tris.iter().map(|t| t.u1).max().unwrap_or(0), tris.iter().map(|t| t.v1).max().unwrap_or(0));
    let bw = u1 - u0 + 1;
    let mut mask = vec![false; bw * (v1 - v0 + 1)];
    for t in &tris {
        for v in t.v0..=t.v1 {
            let row = (v - v0) * bw;
            raster_row(t, v, k, |u, _| mask[row + u - u0] = true);
        }
    }
    mask.iter().filter(|&&m| m).count()
}

/// Standard normal deviates by the Box-Muller transform on the raw stream (value-stable, unlike
/// distribution crates whose algorithms may change between releases).
pub struct Gaussian {
    spare: Option<f64>,
}

impl Gaussian {
    pub fn new() -> Self {
        Self { spare: None }
    }

    pub fn sample<R: Rng + ?Sized>(&mut self, rng: &mut R) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let u1 = 1.0 - rng.random::<f64>(); // (0, 1]: the log stays finite
        let u2 = rng.random::<f64>();
        let r = (-2.0 * u1.ln()).sqrt();
        let a = std::f64::consts::TAU * u2;
        self.spare = Some(r * a.sin());
        r * a.cos()
    }
}

impl Default for Gaussian {
    fn default() -> Self {
        Self::new()
    }
}

/// The scan a depth image gives: one camera-frame point per hit pixel, in row-major order.
#[derive(Debug, Clone, PartialEq)]
pub struct Scan {
    pub points: Vec<Point3<f32>>,
    /// Label of each point's pixel.
    pub labels: Vec<i32>,
    /// Row-major pixel index of each point.
    pub pixels: Vec<u32>,
}

/// Adds Gaussian noise (`sigma` metres, drawn per hit pixel in row-major order) to z and
/// back-projects: x = (u - cx) z / fx, y = (v - cy) z / fy. Pixels without a hit give no point.
pub fn back_project<R: Rng + ?Sized>(img: &DepthImage, k: &Intrinsics, sigma: f64, rng: &mut R) -> Scan {
    let mut g = Gaussian::new();
    let n = img.depth.iter().filter(|d| d.is_finite()).count();
    let mut scan =
        Scan { points: Vec::with_capacity(n), labels: Vec::with_capacity(n), pixels: Vec::with_capacity(n) };
    for (i, &z0) in img.depth.iter().enumerate() {
        if !z0.is_finite() {
            continue;
        }
        let z = if sigma > 0.0 { z0 + sigma * g.sample(rng) } else { z0 };
        let (u, v) = ((i % img.width) as f64, (i / img.width) as f64);
        scan.points.push(Point3::new(
            ((u - k.cx) * z / k.fx) as f32,
            ((v - k.cy) * z / k.fy) as f32,
            z as f32,
        ));
        scan.labels.push(img.label[i]);
        scan.pixels.push(i as u32);
    }
    scan
}

/// Depth edges of more than this (metres) between neighbouring pixels can give flying pixels.
const EDGE_STEP: f64 = 0.003;

/// Applies the sensor's artefacts to a rendered image (before noise): grazing-angle holes and
/// flying pixels at depth edges (see [`super::scene::SensorParams`]). A flying pixel is labelled
/// background: it lies on no part.
pub fn sensor_artefacts<R: Rng + ?Sized>(
    img: &mut DepthImage,
    k: &Intrinsics,
    sensor: &super::scene::SensorParams,
    rng: &mut R,
) {
    let (w, h) = (img.width, img.height);
    let point = |d: &[f64], u: usize, v: usize| -> Option<nalgebra::Vector3<f64>> {
        let z = d[v * w + u];
        z.is_finite()
            .then(|| nalgebra::Vector3::new((u as f64 - k.cx) * z / k.fx, (v as f64 - k.cy) * z / k.fy, z))
    };
    let depth = img.depth.clone();
    let uniform = |rng: &mut R| rng.random::<f64>();
    for v in 1..h.saturating_sub(1) {
        for u in 1..w.saturating_sub(1) {
            let i = v * w + u;
            let Some(p) = point(&depth, u, v) else { continue };
            if sensor.grazing_deg > 0.0
                && let (Some(l), Some(r), Some(t), Some(b)) = (
                    point(&depth, u - 1, v),
                    point(&depth, u + 1, v),
                    point(&depth, u, v - 1),
                    point(&depth, u, v + 1),
                )
                && (r - l).norm() < 4.0 * EDGE_STEP
                && (b - t).norm() < 4.0 * EDGE_STEP
            {
                let n = (r - l).cross(&(b - t));
                let cos = (n.dot(&p) / (n.norm() * p.norm()).max(1e-12)).abs();
                let angle = cos.clamp(0.0, 1.0).acos().to_degrees();
                // Dropping out from the threshold on, every return 10 degrees further.
                let p_drop = ((angle - sensor.grazing_deg) / 10.0).clamp(0.0, 1.0);
                if p_drop > 0.0 && uniform(rng) < p_drop {
                    img.depth[i] = f64::INFINITY;
                    img.label[i] = LABEL_NONE;
                    continue;
                }
            }
            if sensor.flying_pixels > 0.0 {
                // The nearest neighbour much closer than this pixel: it is on the far side of an edge.
                let near = [(u - 1, v), (u + 1, v), (u, v - 1), (u, v + 1)]
                    .iter()
                    .filter_map(|&(a, b)| point(&depth, a, b).map(|q| q.z))
                    .fold(f64::INFINITY, f64::min);
                if near.is_finite() && p.z - near > EDGE_STEP && uniform(rng) < sensor.flying_pixels {
                    let t = 0.2 + 0.6 * uniform(rng);
                    img.depth[i] = near + t * (p.z - near);
                    img.label[i] = LABEL_BACKGROUND;
                }
            }
        }
    }
}

/// Rounds every depth to a multiple of `step` metres, keeping each point on its pixel's ray.
pub fn quantize(scan: &mut Scan, step: f64) {
    for p in &mut scan.points {
        let z = p.z as f64;
        let q = (z / step).round() * step;
        if z > 0.0 && q > 0.0 {
            *p = nalgebra::Point3::from(p.coords * (q / z) as f32);
        }
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Translation3, UnitQuaternion};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::synth::shapes::{Part, box_mesh};

    fn cam() -> Intrinsics {
        Intrinsics::from_fov(160, 120, 40.0)
    }

    fn tri_mesh(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> Mesh {
        Mesh { vertices: vec![a.into(), b.into(), c.into()], normals: None, faces: vec![[0, 1, 2]] }
    }

    #[test]
    fn depth_of_a_tilted_triangle_is_exact() {
        let k = cam();
        // Plane z = 0.5 + 0.2 x - 0.1 y; triangle vertices on it.
        let plane = |x: f64, y: f64| 0.5 + 0.2 * x - 0.1 * y;
        let v = |x: f64, y: f64| [x as f32, y as f32, plane(x, y) as f32];
        let m = tri_mesh(v(-0.1, -0.08), v(0.12, -0.05), v(0.0, 0.09));
        let img = render(&[RenderItem { mesh: &m, pose: Pose::identity(), label: 7 }], &k);
        let [a, b, c] = m.vertices.clone().try_into().unwrap();
        let (a, b, c): (Point3<f64>, Point3<f64>, Point3<f64>) = (a.cast(), b.cast(), c.cast());
        let nrm = (b - a).cross(&(c - a));
        let mut hits = 0;
        for v in 0..k.height as usize {
            for u in 0..k.width as usize {
                let d = Vector3::new((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0);
                // Exact ray / triangle test (Moller-Trumbore style barycentrics).
                let z = nrm.dot(&a.coords) / nrm.dot(&d);
                let p = Point3::from(d * z);
                let inside = [(a, b), (b, c), (c, a)]
                    .iter()
                    .all(|(p0, p1)| (p1 - p0).cross(&(p - p0)).dot(&nrm) >= 0.0);
                let i = v * k.width as usize + u;
                if inside {
                    hits += 1;
                    assert_eq!(img.label[i], 7, "pixel ({u}, {v}) missed");
                    assert!((img.depth[i] - z).abs() < 1e-12, "({u}, {v}): {} vs {z}", img.depth[i]);
                } else {
                    assert_eq!(img.label[i], LABEL_NONE, "pixel ({u}, {v}) wrongly hit");
                }
            }
        }
        assert!(hits > 1000, "{hits}");
    }

    #[test]
    fn nearer_surface_wins_and_shared_edges_leave_no_gaps() {
        let k = cam();
        // A square of two triangles in the plane z = 0.6 behind a smaller box.
        let s = 0.35f32;
        let back = Mesh {
            vertices: vec![
                [-s, -s, 0.6].into(),
                [s, -s, 0.6].into(),
                [s, s, 0.6].into(),
                [-s, s, 0.6].into(),
            ],
            normals: None,
            faces: vec![[0, 1, 2], [0, 2, 3]],
        };
        let front = box_mesh([0.05, 0.05, 0.05]);
        let at = Pose::from_parts(Translation3::new(0.0, 0.0, 0.4), UnitQuaternion::identity());
        let img = render(
            &[
                RenderItem { mesh: &back, pose: Pose::identity(), label: LABEL_BACKGROUND },
                RenderItem { mesh: &front, pose: at, label: 3 },
            ],
            &k,
        );
        // The back square fills the whole image (it spans more than the view at 0.6 m).
        assert!(img.label.iter().all(|&l| l != LABEL_NONE));
        let centre = (k.cy as usize) * k.width as usize + k.cx as usize;
        assert_eq!(img.label[centre], 3);
        assert!((img.depth[centre] - 0.375).abs() < 1e-8, "front face at 0.4 - 0.025 (f32 vertices)");
        // The diagonal of the square (shared edge) is all back-square depth.
        for i in 0..img.depth.len() {
            if img.label[i] == LABEL_BACKGROUND {
                assert!((img.depth[i] - 0.6f32 as f64).abs() < 1e-12);
            }
        }
        // The box's pixel count alone equals its visible count (nothing occludes it).
        let alone = coverage(&front, &at, &k);
        assert_eq!(alone, img.label.iter().filter(|&&l| l == 3).count());
    }

    #[test]
    fn back_projection_recovers_pixels_and_surfaces() {
        let k = Intrinsics::from_fov(320, 240, 40.0);
        let m = Part::builtin("nut").unwrap().mesh();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let pose = Pose::from_parts(
            Translation3::new(0.003, -0.002, 0.2),
            crate::geometry::transform::random_rotation(&mut rng),
        );
        let img = render(&[RenderItem { mesh: &m, pose, label: 0 }], &k);
        let scan = back_project(&img, &k, 0.0, &mut rng);
        assert!(scan.points.len() > 1000);
        assert_eq!(scan.points.len(), coverage(&m, &pose, &k));
        let inv = pose.inverse();
        let model_pts: Vec<Point3<f32>> = crate::geometry::transform::transform_points(&inv, &scan.points);
        // Noise-free points lie on a face plane of the model (exact depth, f32 rounding only).
        let max_off = model_pts
            .iter()
            .map(|p| {
                (0..m.faces.len())
                    .map(|f| {
                        let [a, b, c] = m.triangle(f);
                        let n = m.face_normal(f);
                        let d = (p - a).dot(&n).abs();
                        // Only faces whose plane region is near (avoid far coplanar faces).
                        let cen = Point3::from((a.coords + b.coords + c.coords) / 3.0);
                        if (p - cen).norm() < 0.02 { d } else { f32::MAX }
                    })
                    .fold(f32::MAX, f32::min)
            })
            .fold(0.0f32, f32::max);
        assert!(max_off < 2e-6, "{max_off}");
        for (p, &pix) in scan.points.iter().zip(&scan.pixels) {
            let u = (k.fx * p.x as f64 / p.z as f64 + k.cx).round() as u32;
            let v = (k.fy * p.y as f64 / p.z as f64 + k.cy).round() as u32;
            assert_eq!(v * k.width + u, pix);
        }
        // With noise, z moves by about sigma and pixels stay recoverable.
        let noisy = back_project(&img, &k, 0.0003, &mut ChaCha8Rng::seed_from_u64(2));
        let dz: Vec<f64> = noisy.points.iter().zip(&scan.points).map(|(a, b)| (a.z - b.z) as f64).collect();
        let sd = (dz.iter().map(|d| d * d).sum::<f64>() / dz.len() as f64).sqrt();
        assert!((sd - 0.0003).abs() < 0.00003, "{sd}");
    }

    #[test]
    fn gaussian_moments() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut g = Gaussian::new();
        let xs: Vec<f64> = (0..100_000).map(|_| g.sample(&mut rng)).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(mean.abs() < 0.01 && (var - 1.0).abs() < 0.02, "{mean} {var}");
    }
}
