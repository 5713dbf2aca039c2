//! Barycentric voxel-grid subsampling, the grid rule of KPConv: the grid origin is
//! `floor(min / dl) * dl` per axis, and every occupied cell is replaced by the mean of its points
//! (normals are averaged and re-normalised).
//!
//! Cells are emitted in order of first occurrence, so the output is deterministic and a point
//! order that means something (image row-major for scans) roughly survives.

use nalgebra::{Point3, Vector3};
use rustc_hash::FxHashMap;

use crate::cloud::PointCloud;

/// Result of [`voxel_grid_indexed`]: the cell means and, per input point, its cell.
#[derive(Debug, Clone, PartialEq)]
pub struct VoxelGrid {
    pub points: Vec<Point3<f32>>,
    /// `cell_of[i]` indexes `points` for input point `i`.
    pub cell_of: Vec<u32>,
    /// Number of input points per cell.
    pub counts: Vec<u32>,
}

/// Integer cell coordinates of `p` for cell size `dl` and grid origin `origin`.
#[inline]
fn cell(p: &Point3<f32>, origin: &Point3<f64>, inv: f64) -> [i64; 3] {
    [
        ((p.x as f64 - origin.x) * inv).floor() as i64,
        ((p.y as f64 - origin.y) * inv).floor() as i64,
        ((p.z as f64 - origin.z) * inv).floor() as i64,
    ]
}

/// Grid origin of the KPConv rule: `floor(min / dl) * dl` per axis.
pub fn grid_origin(points: &[Point3<f32>], dl: f64) -> Point3<f64> {
    let mut lo = [f64::INFINITY; 3];
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k] as f64);
        }
    }
    Point3::new((lo[0] / dl).floor() * dl, (lo[1] / dl).floor() * dl, (lo[2] / dl).floor() * dl)
}

/// Subsamples points to one barycenter per occupied cell of size `dl` (metres, > 0).
pub fn voxel_grid_indexed(points: &[Point3<f32>], dl: f64) -> VoxelGrid {
    assert!(dl > 0.0 && dl.is_finite(), "voxel size must be positive, got {dl}");
    if points.is_empty() {
        return VoxelGrid { points: Vec::new(), cell_of: Vec::new(), counts: Vec::new() };
    }
    let origin = grid_origin(points, dl);
    let inv = 1.0 / dl;
    // Cells are non-negative from the origin; pack three 21-bit coordinates into one key when
    // they fit (always, for scenes under ~2 million cells per axis), else hash the triple.
    let fits = {
        let mut hi = [0i64; 3];
        for p in points {
            let c = cell(p, &origin, inv);
            for k in 0..3 {
                hi[k] = hi[k].max(c[k]);
            }
        }
        hi.iter().all(|&h| h < (1 << 21))
    };
    let mut sums: Vec<[f64; 3]> = Vec::new();
    let mut counts: Vec<u32> = Vec::new();
    let mut cell_of = Vec::with_capacity(points.len());
    let add = |slot: usize, p: &Point3<f32>, sums: &mut Vec<[f64; 3]>, counts: &mut Vec<u32>| {
        if slot == sums.len() {
            sums.push([0.0; 3]);
            counts.push(0);
        }
        let s = &mut sums[slot];
        s[0] += p.x as f64;
        s[1] += p.y as f64;
        s[2] += p.z as f64;
        counts[slot] += 1;
    };
    if fits {
        let mut map: FxHashMap<u64, u32> = FxHashMap::default();
        map.reserve(points.len() / 4);
        for p in points {
            let c = cell(p, &origin, inv);
            let key = (c[0] as u64) | ((c[1] as u64) << 21) | ((c[2] as u64) << 42);
            let next = map.len() as u32;
            let slot = *map.entry(key).or_insert(next);
            add(slot as usize, p, &mut sums, &mut counts);
            cell_of.push(slot);
        }
    } else {
        let mut map: FxHashMap<[i64; 3], u32> = FxHashMap::default();
        for p in points {
            let next = map.len() as u32;
            let slot = *map.entry(cell(p, &origin, inv)).or_insert(next);
            add(slot as usize, p, &mut sums, &mut counts);
            cell_of.push(slot);
        }
    }
    let points = sums
        .iter()
        .zip(&counts)
        .map(|(s, &n)| {
            let n = n as f64;
            Point3::new((s[0] / n) as f32, (s[1] / n) as f32, (s[2] / n) as f32)
        })
        .collect();
    VoxelGrid { points, cell_of, counts }
}

/// Subsamples a cloud (normals, when present, are averaged per cell and re-normalised).
pub fn voxel_downsample(cloud: &PointCloud, dl: f64) -> PointCloud {
    let grid = voxel_grid_indexed(&cloud.points, dl);
    let normals = cloud.normals.as_ref().map(|ns| {
        let mut acc = vec![Vector3::<f32>::zeros(); grid.points.len()];
        for (n, &c) in ns.iter().zip(&grid.cell_of) {
            acc[c as usize] += n;
        }
        acc.into_iter().map(|v| v.try_normalize(1e-12).unwrap_or(v)).collect()
    });
    PointCloud { points: grid.points, normals }
}

/// The points that are not within `spacing` of an earlier point, in order (the first of a
/// group of near-coincident points stands for it): a repeated or jittered copy of a return is
/// not a second return. `None` when every point is kept, the case of any real scan, so that
/// the caller keeps its slice. Greedy over a hash grid of cell `spacing`: each point looks at
/// the kept points of its 27 neighbouring cells.
pub fn distinct_points(points: &[Point3<f32>], spacing: f32) -> Option<Vec<Point3<f32>>> {
    if points.len() < 2 || spacing.is_nan() || spacing <= 0.0 {
        return None;
    }
    let inv = 1.0 / spacing as f64;
    let key = |p: &Point3<f32>| {
        [
            (p.x as f64 * inv).floor() as i64,
            (p.y as f64 * inv).floor() as i64,
            (p.z as f64 * inv).floor() as i64,
        ]
    };
    let r2 = spacing * spacing;
    let mut cells: FxHashMap<[i64; 3], Vec<u32>> = FxHashMap::default();
    cells.reserve(points.len());
    let mut kept = Vec::with_capacity(points.len());
    let mut dropped = false;
    for (i, p) in points.iter().enumerate() {
        let c = key(p);
        let near = (-1..=1).any(|dx| {
            (-1..=1).any(|dy| {
                (-1..=1).any(|dz| {
                    cells
                        .get(&[c[0] + dx, c[1] + dy, c[2] + dz])
                        .is_some_and(|ks| ks.iter().any(|&k| (points[k as usize] - p).norm_squared() < r2))
                })
            })
        });
        if near {
            dropped = true;
        } else {
            cells.entry(c).or_default().push(i as u32);
            kept.push(*p);
        }
    }
    dropped.then_some(kept)
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    #[test]
    fn matches_brute_force_grouping() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let pts: Vec<Point3<f32>> = (0..5000)
            .map(|_| {
                Point3::new(
                    rng.random_range(-0.3..0.2),
                    rng.random_range(0.1..0.4),
                    rng.random_range(0.5..0.6),
                )
            })
            .collect();
        let dl = 0.013;
        let g = voxel_grid_indexed(&pts, dl);
        // Brute force: cell of each point from the same origin rule, groups found by linear search.
        let origin = grid_origin(&pts, dl);
        let mut keys: Vec<[i64; 3]> = Vec::new();
        let mut members: Vec<Vec<usize>> = Vec::new();
        for (i, p) in pts.iter().enumerate() {
            let c = [
                ((p.x as f64 - origin.x) / dl).floor() as i64,
                ((p.y as f64 - origin.y) / dl).floor() as i64,
                ((p.z as f64 - origin.z) / dl).floor() as i64,
            ];
            match keys.iter().position(|k| *k == c) {
                Some(j) => members[j].push(i),
                None => {
                    keys.push(c);
                    members.push(vec![i]);
                }
            }
        }
        assert_eq!(g.points.len(), keys.len());
        for (j, m) in members.iter().enumerate() {
            let mean = m.iter().map(|&i| pts[i].coords.cast::<f64>()).sum::<Vector3<f64>>() / m.len() as f64;
            assert!((g.points[j].coords.cast::<f64>() - mean).norm() < 1e-6);
            assert_eq!(g.counts[j] as usize, m.len());
            assert!(m.iter().all(|&i| g.cell_of[i] as usize == j));
        }
    }

    #[test]
    fn origin_follows_the_kpconv_rule() {
        // Points straddling a multiple of dl split there, independent of the minimum.
        let dl = 0.1;
        let pts =
            [Point3::new(0.05f32, 0.0, 0.0), Point3::new(0.099, 0.0, 0.0), Point3::new(0.101, 0.0, 0.0)];
        let g = voxel_grid_indexed(&pts, dl);
        assert_eq!(g.points.len(), 2);
        assert_eq!(g.cell_of, vec![0, 0, 1]);
    }

    #[test]
    fn normals_are_averaged() {
        let c = PointCloud::with_normals(
            vec![Point3::new(0.0, 0.0, 0.0), Point3::new(0.01, 0.0, 0.0)],
            vec![Vector3::new(1.0, 0.0, 0.0), Vector3::new(0.0, 1.0, 0.0)],
        );
        let d = voxel_downsample(&c, 1.0);
        let n = d.normals.unwrap()[0];
        assert!((n - Vector3::new(1.0, 1.0, 0.0).normalize()).norm() < 1e-6);
        assert!((d.points[0].x - 0.005).abs() < 1e-7);
    }

    #[test]
    fn far_apart_points_use_the_wide_key() {
        let pts =
            [Point3::new(0.0f32, 0.0, 0.0), Point3::new(5000.0, 0.0, 0.0), Point3::new(5000.0, 0.0, 0.0)];
        let g = voxel_grid_indexed(&pts, 0.001);
        assert_eq!(g.points.len(), 2);
        assert_eq!(g.counts, vec![1, 2]);
    }
}
