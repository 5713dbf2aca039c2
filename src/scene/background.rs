//! Removal of large support planes (bin floor, walls, rims, tables) from a scene.
//!
//! Planes much larger than the part carry no information about the instances but dominate
//! point-pair votes (a plane matches every flat face of the model). A plane is found by RANSAC
//! over oriented points; of its inliers only the connected patches whose extent exceeds the
//! model's diameter are removed, so the coplanar top faces of parts lying side by side survive.

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// Parameters, in metres; derived from the model by [`PlaneRemoval::for_model`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneRemoval {
    /// Most planes removed.
    pub max_planes: usize,
    /// A plane is only considered when it holds at least this fraction of the remaining points.
    pub min_fraction: f32,
    /// Inlier distance to the plane.
    pub distance: f32,
    /// Cell size of the in-plane grid used to find connected patches.
    pub cell: f32,
    /// A patch is background when its larger in-plane extent exceeds this.
    pub min_extent: f32,
    /// A plane with fewer than this fraction of the points behind it is a support surface.
    pub max_behind: f32,
    pub iterations: usize,
    pub seed: u64,
}

impl PlaneRemoval {
    pub fn for_model(voxel: f32, diameter: f32) -> Self {
        Self {
            max_planes: 8,
            min_fraction: 0.01,
            distance: 1.5 * voxel,
            cell: 2.5 * voxel,
            min_extent: 1.5 * diameter,
            max_behind: 0.005,
            iterations: 300,
            seed: 0x5eed,
        }
    }
}

/// A plane n.x + d = 0 with unit n.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    pub normal: Vector3<f32>,
    pub offset: f32,
}

impl Plane {
    #[inline]
    pub fn distance(&self, p: &Point3<f32>) -> f32 {
        self.normal.dot(&p.coords) + self.offset
    }
}

/// Returns a keep-mask (true = not background) and the planes removed.
pub fn remove_support_planes(
    points: &[Point3<f32>],
    normals: &[Vector3<f32>],
    params: &PlaneRemoval,
) -> (Vec<bool>, Vec<Plane>) {
    let mut keep = vec![true; points.len()];
    // Points of planes already tried: removed ones, and planes without a large patch (object
    // faces), which are excluded from further hypotheses but kept in the scene.
    let mut tried = vec![false; points.len()];
    let mut planes = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    let cos_tol = 25f32.to_radians().cos();
    let total = points.len();
    for _ in 0..2 * params.max_planes {
        if planes.len() == params.max_planes {
            break;
        }
        let alive: Vec<usize> = (0..total).filter(|&i| !tried[i]).collect();
        if alive.len() < 3 {
            break;
        }
        let is_inlier = |pl: &Plane, i: usize| {
            pl.distance(&points[i]).abs() < params.distance && pl.normal.dot(&normals[i]).abs() > cos_tol
        };
        // Hypotheses from single oriented points: cheap and, on scans, as good as 3-point samples.
        // Drawn first, scored in parallel: the same hypotheses as drawing one at a time.
        let seeds: Vec<usize> =
            (0..params.iterations).map(|_| alive[rng.random_range(0..alive.len())]).collect();
        // Scoring on every 4th point ranks hypotheses as well and is 4x cheaper.
        let sample = Oriented::gather(points, normals, alive.iter().copied().step_by(4));
        let scored: Vec<(usize, Plane)> = seeds
            .par_iter()
            .map(|&i| {
                let pl = Plane { normal: normals[i], offset: -normals[i].dot(&points[i].coords) };
                (sample.inliers(&pl, params.distance, cos_tol) * 4, pl)
            })
            .collect();
        // The first of the best counts, as the sequential search kept it.
        let best = scored.into_iter().reduce(|b, h| if h.0 > b.0 { h } else { b });
        let Some((count, rough)) = best else { break };
        if (count as f32) < params.min_fraction * total as f32 {
            break;
        }
        // A hypothesis from one point's normal is tilted by that normal's noise; a few
        // least-squares rounds on the inliers settle the plane over its whole extent.
        let mut plane = rough;
        let mut inliers: Vec<usize> = alive.iter().copied().filter(|&i| is_inlier(&plane, i)).collect();
        for _ in 0..3 {
            plane = refit(points, &inliers).unwrap_or(plane);
            inliers = alive.iter().copied().filter(|&i| is_inlier(&plane, i)).collect();
        }
        for &i in &inliers {
            tried[i] = true;
        }
        // A support plane has nothing behind it (the sensor cannot see through a floor); a
        // coplanar set of part faces has the floor behind it. Other planes (rims, walls seen
        // edge-on) only lose their patches wider than the part.
        let plane = facing_camera(plane);
        let behind = (0..total).filter(|&i| plane.distance(&points[i]) < -2.0 * params.distance).count();
        let removed = if (behind as f32) < params.max_behind * total as f32 {
            inliers
        } else {
            large_patches(points, &inliers, &plane, params)
        };
        if !removed.is_empty() {
            for i in removed {
                keep[i] = false;
            }
            planes.push(plane);
        }
    }
    (keep, planes)
}

/// Oriented points one coordinate per array: scoring a hypothesis reads them in order, in
/// lanes the compiler vectorises (the plane search was a fifth of scene preparation).
struct Oriented {
    p: [Vec<f32>; 3],
    n: [Vec<f32>; 3],
}

impl Oriented {
    fn gather(points: &[Point3<f32>], normals: &[Vector3<f32>], idx: impl Iterator<Item = usize>) -> Self {
        let mut o = Oriented { p: Default::default(), n: Default::default() };
        for i in idx {
            for k in 0..3 {
                o.p[k].push(points[i][k]);
                o.n[k].push(normals[i][k]);
            }
        }
        o
    }

    /// How many points lie within `distance` of `pl` with a normal within the angle of
    /// `cos_tol` of its own: the test of `remove_support_planes`, in the same arithmetic.
    fn inliers(&self, pl: &Plane, distance: f32, cos_tol: f32) -> usize {
        let [a, b, c] = [pl.normal.x, pl.normal.y, pl.normal.z];
        let [px, py, pz] = [&self.p[0], &self.p[1], &self.p[2]];
        let [nx, ny, nz] = [&self.n[0], &self.n[1], &self.n[2]];
        let n = px.len();
        let (py, pz, nx, ny, nz) = (&py[..n], &pz[..n], &nx[..n], &ny[..n], &nz[..n]);
        let mut count = 0u32;
        for j in 0..n {
            let d = a * px[j] + b * py[j] + c * pz[j] + pl.offset;
            let cos = a * nx[j] + b * ny[j] + c * nz[j];
            count += ((d.abs() < distance) & (cos.abs() > cos_tol)) as u32;
        }
        count as usize
    }
}

/// The plane with its normal toward the camera (the origin on the positive side).
fn facing_camera(p: Plane) -> Plane {
    if p.offset < 0.0 { Plane { normal: -p.normal, offset: -p.offset } } else { p }
}

/// Least-squares plane through points (PCA), or `None` for fewer than 3.
fn refit(points: &[Point3<f32>], idx: &[usize]) -> Option<Plane> {
    if idx.len() < 3 {
        return None;
    }
    let pts: Vec<Point3<f32>> = idx.iter().map(|&i| points[i]).collect();
    let (n, _) = crate::geometry::normals::pca_normal(&pts);
    let c: Vector3<f32> = pts.iter().map(|p| p.coords).sum::<Vector3<f32>>() / pts.len() as f32;
    Some(Plane { normal: n, offset: -n.dot(&c) })
}

/// The inliers lying in connected in-plane patches wider than `min_extent`.
fn large_patches(
    points: &[Point3<f32>],
    inliers: &[usize],
    plane: &Plane,
    params: &PlaneRemoval,
) -> Vec<usize> {
    use rustc_hash::FxHashMap;
    // In-plane axes.
    let n = plane.normal;
    let helper = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let e1 = n.cross(&helper).normalize();
    let e2 = n.cross(&e1);
    let cell_of = |p: &Point3<f32>| {
        ((p.coords.dot(&e1) / params.cell).floor() as i64, (p.coords.dot(&e2) / params.cell).floor() as i64)
    };
    let mut cells: FxHashMap<(i64, i64), Vec<usize>> = FxHashMap::default();
    for &i in inliers {
        cells.entry(cell_of(&points[i])).or_default().push(i);
    }
    let mut label: FxHashMap<(i64, i64), u32> = FxHashMap::default();
    let mut out = Vec::new();
    let mut next = 0u32;
    let keys: Vec<(i64, i64)> = cells.keys().copied().collect();
    for start in keys {
        if label.contains_key(&start) {
            continue;
        }
        // Flood fill with 8-connectivity.
        let mut stack = vec![start];
        let mut patch = Vec::new();
        label.insert(start, next);
        while let Some(c) = stack.pop() {
            patch.push(c);
            for dx in -1..=1 {
                for dy in -1..=1 {
                    let nb = (c.0 + dx, c.1 + dy);
                    if cells.contains_key(&nb) && !label.contains_key(&nb) {
                        label.insert(nb, next);
                        stack.push(nb);
                    }
                }
            }
        }
        next += 1;
        let (lo0, hi0) = patch.iter().fold((i64::MAX, i64::MIN), |a, c| (a.0.min(c.0), a.1.max(c.0)));
        let (lo1, hi1) = patch.iter().fold((i64::MAX, i64::MIN), |a, c| (a.0.min(c.1), a.1.max(c.1)));
        let extent = ((hi0 - lo0 + 1).max(hi1 - lo1 + 1)) as f32 * params.cell;
        if extent > params.min_extent {
            for c in &patch {
                out.extend_from_slice(&cells[c]);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_packed_inlier_count_is_the_plain_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut unit =
            || Vector3::new(rng.random::<f32>() - 0.5, rng.random::<f32>() - 0.5, rng.random::<f32>() - 0.5);
        let pts: Vec<Point3<f32>> = (0..5000).map(|_| Point3::from(unit() * 0.01)).collect();
        let ns: Vec<Vector3<f32>> = (0..5000).map(|_| unit().normalize()).collect();
        let packed = Oriented::gather(&pts, &ns, (0..pts.len()).step_by(3));
        let cos_tol = 25f32.to_radians().cos();
        for h in 0..50 {
            let pl = Plane { normal: ns[h], offset: -ns[h].dot(&pts[h].coords) };
            let plain = (0..pts.len())
                .step_by(3)
                .filter(|&i| pl.distance(&pts[i]).abs() < 0.001 && pl.normal.dot(&ns[i]).abs() > cos_tol)
                .count();
            assert!(plain > 0);
            assert_eq!(packed.inliers(&pl, 0.001, cos_tol), plain);
        }
    }

    #[test]
    fn removes_a_floor_but_keeps_small_coplanar_faces() {
        let mut pts = Vec::new();
        let mut ns = Vec::new();
        // Floor 0.3 x 0.3 m at z = 0.5 (camera looks down +z), 2 mm grid.
        for i in 0..150 {
            for j in 0..150 {
                pts.push(Point3::new(-0.15 + 0.002 * i as f32, -0.15 + 0.002 * j as f32, 0.5));
                ns.push(Vector3::new(0.0, 0.0, -1.0));
            }
        }
        let floor = pts.len();
        // Two small boxes' top faces, coplanar at z = 0.48, 2 cm wide, far apart.
        for (cx, cy) in [(-0.05f32, 0.0f32), (0.06, 0.03)] {
            for i in 0..10 {
                for j in 0..10 {
                    pts.push(Point3::new(cx + 0.002 * i as f32, cy + 0.002 * j as f32, 0.48));
                    ns.push(Vector3::new(0.0, 0.0, -1.0));
                }
            }
        }
        let params = PlaneRemoval::for_model(0.002, 0.03);
        let (keep, planes) = remove_support_planes(&pts, &ns, &params);
        assert!(!planes.is_empty());
        assert!(keep[..floor].iter().all(|k| !k), "floor points left");
        assert!(keep[floor..].iter().all(|&k| k), "part faces removed");
    }
}
