//! Turning a CAD mesh into a model cloud: area-weighted surface samples with face normals, and
//! the size measures every later stage derives its parameters from.

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::cloud::{Mesh, PointCloud};

/// Samples `n` points uniformly over the mesh surface (each face chosen with probability
/// proportional to its area, then a uniform point in it), with the face normal of each sample.
/// The same mesh, `n` and `seed` give the same samples on every platform (ChaCha8 stream).
/// Returns an empty cloud for a mesh without area.
pub fn sample_surface(mesh: &Mesh, n: usize, seed: u64) -> PointCloud {
    let areas: Vec<f64> = (0..mesh.faces.len()).map(|f| mesh.face_area(f) as f64).collect();
    let total: f64 = areas.iter().sum();
    if n == 0 || total <= 0.0 || !total.is_finite() {
        return PointCloud::with_normals(Vec::new(), Vec::new());
    }
    let mut cdf = Vec::with_capacity(areas.len());
    let mut acc = 0.0;
    for a in &areas {
        acc += a / total;
        cdf.push(acc);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut points = Vec::with_capacity(n);
    let mut normals = Vec::with_capacity(n);
    for _ in 0..n {
        let u: f64 = rng.random();
        // First face whose cumulative share exceeds u; zero-area faces are never chosen.
        let f = cdf.partition_point(|&c| c <= u).min(cdf.len() - 1);
        let [a, b, c] = mesh.triangle(f);
        let (mut r1, mut r2): (f32, f32) = (rng.random(), rng.random());
        if r1 + r2 > 1.0 {
            r1 = 1.0 - r1;
            r2 = 1.0 - r2;
        }
        points.push(a + (b - a) * r1 + (c - a) * r2);
        normals.push(mesh.face_normal(f));
    }
    PointCloud::with_normals(points, normals)
}

/// Area-weighted centroid of the surface (the model "center" used for instance centers).
pub fn surface_centroid(mesh: &Mesh) -> Point3<f64> {
    let mut acc = Vector3::<f64>::zeros();
    let mut total = 0.0;
    for f in 0..mesh.faces.len() {
        let [a, b, c] = mesh.triangle(f);
        let area = mesh.face_area(f) as f64;
        acc += (a.coords + b.coords + c.coords).cast::<f64>() * (area / 3.0);
        total += area;
    }
    if total > 0.0 { Point3::from(acc / total) } else { centroid(&mesh.vertices) }
}

/// Mean of a point set (origin for an empty set).
pub fn centroid(points: &[Point3<f32>]) -> Point3<f64> {
    if points.is_empty() {
        return Point3::origin();
    }
    let s: Vector3<f64> = points.iter().map(|p| p.coords.cast::<f64>()).sum();
    Point3::from(s / points.len() as f64)
}

/// Largest distance from `center` to any point.
pub fn radius_about(points: &[Point3<f32>], center: &Point3<f64>) -> f64 {
    points.iter().map(|p| (p.cast::<f64>() - center).norm()).fold(0.0, f64::max)
}

/// Exact diameter (largest pairwise distance) of a point set.
///
/// Brute force is O(n^2); instead points are sorted by distance r from the centroid, and a pair
/// (i, j) is skipped once r_i + r_j cannot beat the best distance so far (triangle inequality).
/// Seeded with a farthest-point sweep, this touches a small fraction of pairs on CAD meshes.
pub fn diameter(points: &[Point3<f32>]) -> f64 {
    if points.len() < 2 {
        return 0.0;
    }
    let pts: Vec<Point3<f64>> = points.iter().map(|p| p.cast::<f64>()).collect();
    let c = centroid(points);
    let far = |from: &Point3<f64>| {
        pts.iter().map(|p| (p - from).norm_squared()).enumerate().fold((0, 0.0), |b, (i, d)| {
            if d > b.1 { (i, d) } else { b }
        })
    };
    // Two farthest-point sweeps give a lower bound within a factor sqrt(3) of the truth.
    let (a, _) = far(&c);
    let (b, _) = far(&pts[a]);
    let mut best = (pts[a] - pts[b]).norm_squared();
    let mut order: Vec<(f64, usize)> = pts.iter().enumerate().map(|(i, p)| ((p - c).norm(), i)).collect();
    order.sort_by(|x, y| y.0.total_cmp(&x.0));
    for (i, &(ri, pi)) in order.iter().enumerate() {
        if 2.0 * ri <= best.sqrt() {
            break;
        }
        for &(rj, pj) in &order[i + 1..] {
            if ri + rj <= best.sqrt() {
                break;
            }
            let d = (pts[pi] - pts[pj]).norm_squared();
            if d > best {
                best = d;
            }
        }
    }
    best.sqrt()
}

/// Size measures of a CAD model, in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelSize {
    /// Largest distance between two mesh vertices (the bench's `diameter_m`).
    pub diameter: f64,
    /// Area-weighted surface centroid.
    pub center: Point3<f64>,
    /// Largest vertex distance from `center`.
    pub radius: f64,
    /// Axis-aligned extents of the vertices.
    pub extents: Vector3<f64>,
}

impl ModelSize {
    pub fn of_mesh(mesh: &Mesh) -> Self {
        let center = surface_centroid(mesh);
        let (lo, hi) = bounds(&mesh.vertices);
        Self {
            diameter: diameter(&mesh.vertices),
            center,
            radius: radius_about(&mesh.vertices, &center),
            extents: (hi - lo).cast::<f64>(),
        }
    }

    /// The model voxel size: diameter / 40, the bench's convention (rounded to 0.1 mm there).
    pub fn default_voxel(&self) -> f64 {
        self.diameter / 40.0
    }
}

/// Axis-aligned bounding box (min, max); both at the origin for an empty set.
pub fn bounds(points: &[Point3<f32>]) -> (Point3<f32>, Point3<f32>) {
    if points.is_empty() {
        return (Point3::origin(), Point3::origin());
    }
    points.iter().fold((points[0], points[0]), |(lo, hi), p| (lo.inf(p), hi.sup(p)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube(s: f32) -> Mesh {
        let v = |x: f32, y: f32, z: f32| Point3::new(x * s, y * s, z * s);
        let vertices = vec![
            v(0., 0., 0.),
            v(1., 0., 0.),
            v(1., 1., 0.),
            v(0., 1., 0.),
            v(0., 0., 1.),
            v(1., 0., 1.),
            v(1., 1., 1.),
            v(0., 1., 1.),
        ];
        let faces = vec![
            [0, 2, 1],
            [0, 3, 2],
            [4, 5, 6],
            [4, 6, 7],
            [0, 1, 5],
            [0, 5, 4],
            [1, 2, 6],
            [1, 6, 5],
            [2, 3, 7],
            [2, 7, 6],
            [3, 0, 4],
            [3, 4, 7],
        ];
        Mesh { vertices, normals: None, faces }
    }

    #[test]
    fn samples_lie_on_surface_with_outward_normals() {
        let m = cube(2.0);
        let c = sample_surface(&m, 6000, 3);
        let normals = c.normals.as_ref().unwrap();
        let mut per_face = [0usize; 6];
        for (p, n) in c.points.iter().zip(normals) {
            let on = [p.x, p.y, p.z].iter().any(|&x| x.abs() < 1e-5 || (x - 2.0).abs() < 1e-5);
            assert!(on, "{p} not on the cube surface");
            // Outward: moving along the normal leaves the cube.
            let q = p + n * 0.01;
            assert!([q.x, q.y, q.z].iter().any(|&x| !(0.0..=2.0).contains(&x)));
            let axis = (0..3).find(|&k| n[k].abs() > 0.9).unwrap();
            per_face[axis * 2 + usize::from(n[axis] > 0.0)] += 1;
        }
        // Equal-area faces get equal shares (binomial sd ~ 29 at n = 6000).
        assert!(per_face.iter().all(|&k| (850..1150).contains(&k)), "{per_face:?}");
    }

    #[test]
    fn sampling_is_deterministic_for_a_seed() {
        let m = cube(1.0);
        assert_eq!(sample_surface(&m, 100, 9), sample_surface(&m, 100, 9));
        assert_ne!(sample_surface(&m, 100, 9), sample_surface(&m, 100, 10));
    }

    #[test]
    fn sizes_of_a_cube() {
        let s = ModelSize::of_mesh(&cube(2.0));
        assert!((s.diameter - 12f64.sqrt()).abs() < 1e-6);
        assert!((s.center - Point3::new(1.0, 1.0, 1.0)).norm() < 1e-6);
        assert!((s.radius - 3f64.sqrt()).abs() < 1e-6);
    }

    #[test]
    fn diameter_matches_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for n in [2usize, 3, 10, 500, 2000] {
            let pts: Vec<Point3<f32>> = (0..n)
                .map(|_| Point3::new(rng.random::<f32>() * 3.0, rng.random::<f32>(), rng.random::<f32>() * 0.2))
                .collect();
            let mut brute = 0.0f64;
            for i in 0..n {
                for j in i + 1..n {
                    brute = brute.max((pts[i].cast::<f64>() - pts[j].cast::<f64>()).norm());
                }
            }
            assert!((diameter(&pts) - brute).abs() < 1e-12, "n={n}");
        }
        assert_eq!(diameter(&[Point3::origin()]), 0.0);
    }
}
