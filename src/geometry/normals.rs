//! Surface normals by local PCA, oriented toward the sensor.
//!
//! Scans are taken from one viewpoint (the camera at the origin of the scene frame), so the
//! sign ambiguity of PCA normals is resolved by pointing every normal at the viewpoint: the
//! surface the camera saw faces the camera.

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;

use super::grid_index::GridIndex;
use super::kdtree::KdIndex;

/// Per-point normals and surface variation `l0 / (l0 + l1 + l2)` (0 on a plane, 1/3 isotropic).
#[derive(Debug, Clone, PartialEq)]
pub struct Normals {
    pub normals: Vec<Vector3<f32>>,
    pub curvature: Vec<f32>,
}

/// Neighbourhood used for the PCA: the `k` nearest points, optionally no farther than `radius`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalParams {
    pub k: usize,
    pub radius: Option<f32>,
}

/// Estimates a normal at every point of `queries` from the neighbours in `support` (indexed by
/// `index`; usually the same points). Points with fewer than 3 neighbours get the unit vector to
/// the viewpoint.
pub fn estimate_normals(
    queries: &[Point3<f32>],
    support: &[Point3<f32>],
    index: &KdIndex,
    params: NormalParams,
    viewpoint: Point3<f32>,
) -> Normals {
    let neighbours = |p: &Point3<f32>| match params.radius {
        Some(r) => index.knn_within(p, params.k, r),
        None => index.knn(p, params.k),
    };
    normals_from(queries, support, neighbours, viewpoint)
}

/// [`estimate_normals`] of a cloud from its own points within `radius`, searched on a grid of
/// cells of that radius: the same neighbours, ties aside, with no tree to build and about a
/// fifth less search time for neighbourhoods of a few voxels (BENCHMARKS 26; normals were a
/// third of scene preparation).
pub fn estimate_normals_within(
    points: &[Point3<f32>],
    k: usize,
    radius: f32,
    viewpoint: Point3<f32>,
) -> Normals {
    let grid = GridIndex::new(points, radius);
    // Per thread, the query's buffer and the neighbours' points: nothing allocated per point.
    let (normals, curvature): (Vec<_>, Vec<_>) = points
        .par_iter()
        .map_init(
            || (Vec::new(), Vec::new()),
            |(found, pts): &mut (Vec<(f32, u32)>, Vec<Point3<f32>>), p| {
                grid.knn_within_into(p, k, radius, found);
                pts.clear();
                pts.extend(found.iter().map(|&(_, i)| points[i as usize]));
                normal_at(p, pts, viewpoint)
            },
        )
        .unzip();
    Normals { normals, curvature }
}

/// The normal at `p` from its neighbours' points `pts`, toward `viewpoint`, with the surface
/// variation.
fn normal_at(p: &Point3<f32>, pts: &[Point3<f32>], viewpoint: Point3<f32>) -> (Vector3<f32>, f32) {
    let to_view = (viewpoint - p).try_normalize(1e-12).unwrap_or(Vector3::z());
    if pts.len() < 3 {
        return (to_view, 1.0 / 3.0);
    }
    let (n, curv) = pca_normal(pts);
    let n = if n.dot(&to_view) < 0.0 { -n } else { n };
    (n, curv)
}

fn normals_from(
    queries: &[Point3<f32>],
    support: &[Point3<f32>],
    neighbours: impl Fn(&Point3<f32>) -> Vec<super::kdtree::Neighbor> + Sync,
    viewpoint: Point3<f32>,
) -> Normals {
    let (normals, curvature): (Vec<_>, Vec<_>) = queries
        .par_iter()
        .map(|p| {
            let pts: Vec<Point3<f32>> = neighbours(p).iter().map(|n| support[n.index]).collect();
            normal_at(p, &pts, viewpoint)
        })
        .unzip();
    Normals { normals, curvature }
}

/// Convenience: normals of a cloud from its own points.
pub fn estimate_normals_of(points: &[Point3<f32>], params: NormalParams, viewpoint: Point3<f32>) -> Normals {
    let index = KdIndex::new(points);
    estimate_normals(points, points, &index, params, viewpoint)
}

/// Covariance of a point set about its mean (divided by the count).
pub fn covariance(pts: &[Point3<f32>]) -> Matrix3<f64> {
    let n = pts.len() as f64;
    let mean: Vector3<f64> = pts.iter().map(|p| p.coords.cast::<f64>()).sum::<Vector3<f64>>() / n;
    let mut c = Matrix3::<f64>::zeros();
    for p in pts {
        let d = p.coords.cast::<f64>() - mean;
        c += d * d.transpose();
    }
    c / n
}

/// Normal (smallest-variance direction) and surface variation of a point set.
pub fn pca_normal(pts: &[Point3<f32>]) -> (Vector3<f32>, f32) {
    let (vals, v) = smallest_eigen(&covariance(pts));
    let sum = vals[0] + vals[1] + vals[2];
    let curv = if sum > 0.0 { (vals[0] / sum) as f32 } else { 0.0 };
    (v.cast::<f32>(), curv)
}

/// Eigenvalues (ascending) and the unit eigenvector of the smallest one of a symmetric 3x3
/// matrix, in closed form (trigonometric solution) because a general iterative solver per point
/// dominates normal estimation on million-point scans.
pub fn smallest_eigen(a: &Matrix3<f64>) -> ([f64; 3], Vector3<f64>) {
    let p1 = a[(0, 1)].powi(2) + a[(0, 2)].powi(2) + a[(1, 2)].powi(2);
    let scale = a.abs().max();
    if scale == 0.0 {
        return ([0.0; 3], Vector3::z());
    }
    if p1 <= 1e-30 * scale * scale {
        // Diagonal: the eigenvectors are the axes.
        let d = [a[(0, 0)], a[(1, 1)], a[(2, 2)]];
        let k = (0..3).min_by(|&i, &j| d[i].total_cmp(&d[j])).unwrap_or(2);
        let mut vals = d;
        vals.sort_by(f64::total_cmp);
        let mut v = Vector3::zeros();
        v[k] = 1.0;
        return (vals, v);
    }
    let q = a.trace() / 3.0;
    let p2 = (a[(0, 0)] - q).powi(2) + (a[(1, 1)] - q).powi(2) + (a[(2, 2)] - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    let b = (a - Matrix3::identity() * q) / p;
    let r = (b.determinant() / 2.0).clamp(-1.0, 1.0);
    let phi = r.acos() / 3.0;
    let l_max = q + 2.0 * p * phi.cos();
    let l_min = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
    let l_mid = 3.0 * q - l_max - l_min;
    let vals = [l_min, l_mid, l_max];
    let v = null_vector(&(a - Matrix3::identity() * l_min)).unwrap_or_else(|| {
        // l_min is (nearly) repeated: any direction orthogonal to the top eigenvector works.
        let top = null_vector(&(a - Matrix3::identity() * l_max)).unwrap_or(Vector3::x());
        let helper = if top.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        top.cross(&helper).normalize()
    });
    (vals, v)
}

/// A unit vector in the null space of a rank-2 matrix: the largest cross product of its rows.
fn null_vector(m: &Matrix3<f64>) -> Option<Vector3<f64>> {
    let r0 = m.row(0).transpose();
    let r1 = m.row(1).transpose();
    let r2 = m.row(2).transpose();
    let cands = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)];
    let best = cands.iter().max_by(|x, y| x.norm_squared().total_cmp(&y.norm_squared()))?;
    let rows = r0.norm_squared().max(r1.norm_squared()).max(r2.norm_squared());
    (best.norm_squared() > 1e-18 * rows * rows).then(|| best.normalize())
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    #[test]
    fn closed_form_matches_nalgebra() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..2000 {
            let m = Matrix3::<f64>::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let a = m * m.transpose() * rng.random_range(1e-6..1.0);
            let (vals, v) = smallest_eigen(&a);
            let e = a.symmetric_eigen();
            let mut want: Vec<f64> = e.eigenvalues.iter().copied().collect();
            want.sort_by(f64::total_cmp);
            for k in 0..3 {
                assert!((vals[k] - want[k]).abs() < 1e-9 * want[2].max(1e-12), "{vals:?} vs {want:?}");
            }
            // v is an eigenvector of the smallest eigenvalue (residual small vs. the spread).
            let res = (a * v - v * vals[0]).norm();
            assert!(res < 1e-6 * want[2], "residual {res}");
            assert!((v.norm() - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn degenerate_matrices() {
        // Diagonal, repeated smallest (a line), and all-equal.
        let (_, v) = smallest_eigen(&Matrix3::from_diagonal(&Vector3::new(3.0, 1.0, 2.0)));
        assert_eq!(v, Vector3::y());
        let line = Matrix3::from_diagonal(&Vector3::new(1.0, 0.0, 0.0));
        let (_, v) = smallest_eigen(&line);
        assert!(v.x.abs() < 1e-12 && (v.norm() - 1.0).abs() < 1e-12);
        let (_, v) = smallest_eigen(&Matrix3::identity());
        assert!((v.norm() - 1.0).abs() < 1e-12);
        let (_, v) = smallest_eigen(&Matrix3::zeros());
        assert!((v.norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn matches_brute_force_pca_and_faces_the_camera() {
        // A noisy wavy surface seen from the origin: z ~ 0.5 m ahead.
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let pts: Vec<Point3<f32>> = (0..4000)
            .map(|_| {
                let (x, y): (f32, f32) = (rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1));
                Point3::new(x, y, 0.5 + 0.02 * (20.0 * x).sin() + rng.random_range(-1e-4..1e-4))
            })
            .collect();
        let params = NormalParams { k: 16, radius: None };
        let got = estimate_normals_of(&pts, params, Point3::origin());
        for i in (0..pts.len()).step_by(37) {
            let mut d: Vec<(f32, usize)> =
                pts.iter().enumerate().map(|(j, q)| ((q - pts[i]).norm(), j)).collect();
            d.sort_by(|a, b| a.0.total_cmp(&b.0));
            let nb: Vec<Point3<f32>> = d[..16].iter().map(|x| pts[x.1]).collect();
            let (mut c, sum) =
                (Matrix3::<f64>::zeros(), nb.iter().map(|p| p.coords.cast::<f64>()).sum::<Vector3<f64>>());
            let mean = sum / 16.0;
            for p in &nb {
                let e = p.coords.cast::<f64>() - mean;
                c += e * e.transpose();
            }
            let e = c.symmetric_eigen();
            let k = e.eigenvalues.imin();
            let want = e.eigenvectors.column(k).into_owned().cast::<f32>();
            let n = got.normals[i];
            assert!(n.dot(&want).abs() > 0.999, "normal {i}: {n} vs {want}");
            assert!(n.dot(&(Point3::origin() - pts[i])) > 0.0, "normal {i} faces away from the camera");
        }
    }

    #[test]
    fn isolated_points_face_the_viewpoint() {
        let pts = vec![Point3::new(0.0f32, 0.0, 1.0), Point3::new(1.0, 0.0, 1.0)];
        let n = estimate_normals_of(&pts, NormalParams { k: 8, radius: Some(0.1) }, Point3::origin());
        assert!((n.normals[0] - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-6);
    }
}
