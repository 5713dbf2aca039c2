//! Nearest point within a bounded distance, over a uniform grid of cells.
//!
//! ICP asks tens of thousands of such queries per refinement, each for the nearest scene point
//! no farther than a capture range of a few voxels, on a voxel-level scan. Searching the
//! query's cell and then rings of cells around it, stopping as soon as no unvisited cell can
//! hold a nearer point, reads a few dozen points where a k-d tree descends and backtracks
//! through its buckets (refinement 0.7x on dev with cells of two voxels, BENCHMARKS 19).
//! Distances are computed as kiddo computes them (the sum of squared coordinate differences in
//! f32), so the answers are the k-d tree's, ties between equidistant points aside.

use nalgebra::Point3;

use super::kdtree::{Neighbor, squared_distance};

/// Most cells a grid allocates; a sparser cloud gets coarser cells instead.
const MAX_CELLS: usize = 1 << 21;
/// Queries farther than this many cells outside the grid's box read every point instead.
const FAR_CELLS: f64 = 64.0;

/// Points sorted into cells (compressed rows: `start[c]..start[c + 1]` are cell `c`'s).
pub struct GridIndex {
    origin: [f32; 3],
    cell: f32,
    inv_cell: f32,
    dims: [usize; 3],
    start: Vec<u32>,
    /// The points in cell order, and the index each had in the input.
    points: Vec<[f32; 3]>,
    ids: Vec<u32>,
}

impl GridIndex {
    /// Indexes `points` in cells of `cell` metres (made coarser if the bounding box would need
    /// more than [`MAX_CELLS`]). Non-finite points are left out, so queries never return them.
    pub fn new(points: &[Point3<f32>], cell: f32) -> Self {
        assert!(points.len() < u32::MAX as usize, "grid items are u32");
        let finite = || points.iter().enumerate().filter(|(_, p)| p.coords.iter().all(|c| c.is_finite()));
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for (_, p) in finite() {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if lo[0] > hi[0] {
            lo = [0.0; 3];
            hi = [0.0; 3];
        }
        let mut cell = if cell.is_finite() && cell > 0.0 { cell } else { 1.0 };
        let dims_for = |cell: f32| [0, 1, 2].map(|k| ((hi[k] - lo[k]) / cell) as usize + 1);
        while dims_for(cell).iter().product::<usize>() > MAX_CELLS {
            cell *= 2.0;
        }
        let dims = dims_for(cell);
        let inv_cell = 1.0 / cell;
        let cell_of = |p: &Point3<f32>| {
            let c = [0, 1, 2].map(|k| (((p[k] - lo[k]) * inv_cell) as usize).min(dims[k] - 1));
            (c[2] * dims[1] + c[1]) * dims[0] + c[0]
        };
        let cells = dims.iter().product::<usize>();
        let mut start = vec![0u32; cells + 1];
        for (_, p) in finite() {
            start[cell_of(p) + 1] += 1;
        }
        for c in 0..cells {
            start[c + 1] += start[c];
        }
        let n = start[cells] as usize;
        let mut fill = start.clone();
        let (mut sorted, mut ids) = (vec![[0.0f32; 3]; n], vec![0u32; n]);
        for (i, p) in finite() {
            let c = cell_of(p);
            let slot = fill[c] as usize;
            sorted[slot] = [p.x, p.y, p.z];
            ids[slot] = i as u32;
            fill[c] += 1;
        }
        Self { origin: lo, cell, inv_cell, dims, start, points: sorted, ids }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The closest point no farther than `max_distance`, if any. The range is what bounds the
    /// search: an infinite or negative one finds nothing.
    pub fn nearest_within(&self, q: &Point3<f32>, max_distance: f32) -> Option<Neighbor> {
        if self.points.is_empty()
            || !max_distance.is_finite()
            || max_distance < 0.0
            || !q.coords.iter().all(|c| c.is_finite())
        {
            return None;
        }
        // A query farther than the range from the grid's box has nothing within it; any other
        // lies within a finite number of cells of the box, so the ring arithmetic stays small.
        // (In f64: the squares of f32 distances overflow f32.)
        let mut outside = 0.0f64;
        for k in 0..3 {
            let hi = self.origin[k] as f64 + self.dims[k] as f64 * self.cell as f64;
            let d = (self.origin[k] as f64 - q[k] as f64).max(q[k] as f64 - hi).max(0.0);
            outside += d * d;
        }
        if outside > max_distance as f64 * max_distance as f64 {
            return None;
        }
        if outside.sqrt() > FAR_CELLS * self.cell as f64 {
            // Far outside the box but within range (a range of many cells): reading every point
            // costs less than the empty rings between the query and the box, and keeps the
            // cell arithmetic below small.
            let mut best = Best::NONE;
            self.closest_of(0..self.points.len(), q, &mut best);
            return self.neighbor(best, max_distance);
        }
        let f = [0, 1, 2].map(|k| (q[k] - self.origin[k]) * self.inv_cell);
        // floor() without the libm call (the portable x86-64 target has no rounding instruction).
        let c = f.map(|x| {
            let t = x as i64;
            if (t as f32) > x { t - 1 } else { t }
        });
        // Distance from the query to the nearest face of its own cell: every point outside the
        // block of rings 0..=k is farther than k cells plus this.
        let mut margin = 0.5f32;
        for k in 0..3 {
            let t = (f[k] - c[k] as f32).clamp(0.0, 1.0);
            margin = margin.min(t.min(1.0 - t));
        }
        let margin = margin * self.cell;
        let dims = self.dims.map(|d| d as i64);
        let mut best = Best::NONE;
        let visit = |x: i64, y: i64, z: i64, best: &mut Best| {
            let cell = ((z * dims[1] + y) * dims[0] + x) as usize;
            self.closest_of(self.start[cell] as usize..self.start[cell + 1] as usize, q, best);
        };
        let clip = |lo: i64, hi: i64, k: usize| (lo.max(0), hi.min(dims[k] - 1));
        for ring in 0i64.. {
            // The cells at Chebyshev distance `ring` from the query's cell.
            let (z0, z1) = clip(c[2] - ring, c[2] + ring, 2);
            for z in z0..=z1 {
                let (y0, y1) = clip(c[1] - ring, c[1] + ring, 1);
                for y in y0..=y1 {
                    let shell_row = (z - c[2]).abs() == ring || (y - c[1]).abs() == ring;
                    if shell_row {
                        // The row's cells are contiguous in cell order: one run of slots, read
                        // in the order visiting them one by one would.
                        let (x0, x1) = clip(c[0] - ring, c[0] + ring, 0);
                        if x0 > x1 {
                            continue; // the row lies beside the grid
                        }
                        let row = ((z * dims[1] + y) * dims[0]) as usize;
                        let slots = self.start[row + x0 as usize] as usize
                            ..self.start[row + x1 as usize + 1] as usize;
                        self.closest_of(slots, q, &mut best);
                    } else {
                        for x in [c[0] - ring, c[0] + ring] {
                            if (0..dims[0]).contains(&x) {
                                visit(x, y, z, &mut best);
                            }
                        }
                    }
                }
            }
            let reached = ring as f32 * self.cell + margin;
            // Stop once nothing unvisited can be nearer than the best (with a hair of slack
            // for rounding), or farther than the range, or the grid is exhausted.
            let exhausted = (0..3).all(|k| c[k] - ring <= 0 && c[k] + ring >= dims[k] - 1);
            if best.d2.sqrt() < reached * (1.0 - 1e-5) || reached > max_distance * (1.0 + 1e-5) || exhausted {
                break;
            }
        }
        self.neighbor(best, max_distance)
    }

    /// Up to `k` closest points no farther than `radius`, nearest first (as
    /// [`KdIndex::knn_within`](super::KdIndex::knn_within) answers, ties between equidistant
    /// points aside). Reads every cell the ball touches, so it suits a radius of about a cell:
    /// the normals' neighbourhoods of a voxel-level scan, with cells of that radius.
    pub fn knn_within(&self, q: &Point3<f32>, k: usize, radius: f32) -> Vec<Neighbor> {
        let mut found: Vec<(f32, u32)> = Vec::with_capacity(4 * k.min(64));
        self.knn_within_into(q, k, radius, &mut found);
        found.into_iter().map(|(d2, id)| Neighbor { index: id as usize, distance: d2.sqrt() }).collect()
    }

    /// [`Self::knn_within`] into a buffer the caller keeps (squared distance, input index),
    /// so that a query per point of a cloud allocates nothing.
    pub fn knn_within_into(&self, q: &Point3<f32>, k: usize, radius: f32, found: &mut Vec<(f32, u32)>) {
        found.clear();
        if self.points.is_empty()
            || k == 0
            || radius.is_nan()
            || radius < 0.0
            || !q.coords.iter().all(|c| c.is_finite())
        {
            return;
        }
        let r2 = radius * radius;
        // The block of cells the ball's bounding box overlaps, clipped to the grid (in f64, so
        // that a query far outside cannot overflow the cell arithmetic).
        let span = |k: usize| {
            let lo = ((q[k] - radius - self.origin[k]) as f64 * self.inv_cell as f64).floor();
            let hi = ((q[k] + radius - self.origin[k]) as f64 * self.inv_cell as f64).floor();
            let top = self.dims[k] as f64 - 1.0;
            (lo.max(0.0), hi.min(top))
        };
        let [(x0, x1), (y0, y1), (z0, z1)] = [span(0), span(1), span(2)];
        if x0 > x1 || y0 > y1 || z0 > z1 {
            return;
        }
        let [x0, x1, y0, y1, z0, z1] = [x0, x1, y0, y1, z0, z1].map(|v| v as usize);
        for z in z0..=z1 {
            for y in y0..=y1 {
                // Cells x0..=x1 of one row are contiguous in cell order.
                let row = (z * self.dims[1] + y) * self.dims[0];
                let slots = self.start[row + x0] as usize..self.start[row + x1 + 1] as usize;
                for slot in slots {
                    let d2 = squared_distance(&self.points[slot], q);
                    if d2 <= r2 {
                        found.push((d2, self.ids[slot]));
                    }
                }
            }
        }
        // All within the radius first (a few dozen), then the k nearest of them, in order.
        let by = |a: &(f32, u32), b: &(f32, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        if found.len() > k {
            found.select_nth_unstable_by(k - 1, by);
            found.truncate(k);
        }
        found.sort_unstable_by(by);
    }

    /// Updates `best` with the points in `slots` (in cell order) nearer to `q`; the first of
    /// equal ones is kept.
    #[inline]
    fn closest_of(&self, slots: std::ops::Range<usize>, q: &Point3<f32>, best: &mut Best) {
        for (slot, p) in self.points[slots.clone()].iter().enumerate() {
            let d2 = squared_distance(p, q);
            if d2 < best.d2 {
                *best = Best { d2, slot: slots.start + slot };
            }
        }
    }

    fn neighbor(&self, best: Best, max_distance: f32) -> Option<Neighbor> {
        let distance = best.d2.sqrt();
        (best.slot != usize::MAX && distance <= max_distance)
            .then(|| Neighbor { index: self.ids[best.slot] as usize, distance })
    }
}

/// The nearest point seen so far: squared distance and slot in cell order.
#[derive(Clone, Copy)]
struct Best {
    d2: f32,
    slot: usize,
}

impl Best {
    const NONE: Best = Best { d2: f32::INFINITY, slot: usize::MAX };
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::geometry::KdIndex;

    /// A wavy sheet and a wall across it, about one point per `v` x `v`: what ICP queries.
    fn surface(v: f32, rng: &mut ChaCha8Rng) -> Vec<Point3<f32>> {
        let mut p = Vec::new();
        for i in 0..50 {
            for j in 0..50 {
                let (x, y) =
                    ((i as f32 + rng.random::<f32>() * 0.3) * v, (j as f32 + rng.random::<f32>() * 0.3) * v);
                p.push(Point3::new(x, y, 0.3 + 0.01 * (x * 50.0).sin()));
                if i < 25 && j < 20 {
                    p.push(Point3::new(x, 0.02, 0.28 + y * 0.3));
                }
            }
        }
        p
    }

    #[test]
    fn k_nearest_within_a_radius_as_the_k_d_tree() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let v = 0.0011;
        let pts = surface(v, &mut rng);
        let tree = KdIndex::new(&pts);
        for cell in [3.0 * v, v, 7.0 * v] {
            let grid = GridIndex::new(&pts, cell);
            for (k, radius) in [(12, 3.0 * v), (1, 2.0 * v), (40, 5.0 * v), (5, 0.0)] {
                for _ in 0..2000 {
                    let b = pts[rng.random_range(0..pts.len())];
                    let s = rng.random_range(0.0..4.0) * v;
                    let q = b + nalgebra::Vector3::from_fn(|_, _| rng.random_range(-s..=s));
                    assert_eq!(
                        grid.knn_within(&q, k, radius),
                        tree.knn_within(&q, k, radius),
                        "cell {cell} k {k} r {radius}"
                    );
                }
                // A grid point itself, at distance zero.
                assert_eq!(grid.knn_within(&pts[7], k, radius), tree.knn_within(&pts[7], k, radius));
            }
            assert!(grid.knn_within(&Point3::new(1.0, 1.0, 1.0), 12, 3.0 * v).is_empty());
            assert!(grid.knn_within(&Point3::new(3e38, -3e38, 0.0), 12, 1e30).len() <= 12);
            assert!(grid.knn_within(&pts[0], 12, f32::NAN).is_empty());
            assert!(grid.knn_within(&Point3::new(f32::NAN, 0.0, 0.0), 12, v).is_empty());
        }
        assert!(GridIndex::new(&[], v).knn_within(&Point3::origin(), 3, v).is_empty());
    }

    #[test]
    fn answers_as_the_k_d_tree_within_the_range() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let v = 0.0011;
        let pts = surface(v, &mut rng);
        let tree = KdIndex::new(&pts);
        for cell in [v, 1.7 * v, 0.4 * v] {
            let grid = GridIndex::new(&pts, cell);
            assert_eq!(grid.len(), pts.len());
            for range in [1.5 * v, 4.0 * v, 0.0] {
                for _ in 0..3000 {
                    // Near the surface, off it, and outside the grid's box.
                    let b = pts[rng.random_range(0..pts.len())];
                    let s = rng.random_range(0.0..6.0) * v;
                    let q = b + nalgebra::Vector3::from_fn(|_, _| rng.random_range(-s..=s));
                    let want = tree.nearest(&q).filter(|n| n.distance <= range);
                    assert_eq!(grid.nearest_within(&q, range), want, "cell {cell} range {range} at {q:?}");
                }
            }
            let far = Point3::new(1.0, 1.0, 1.0);
            assert_eq!(grid.nearest_within(&far, 4.0 * v), None);
            assert_eq!(grid.nearest_within(&far, 10.0), tree.nearest(&far));
            assert_eq!(grid.nearest_within(&far, f32::INFINITY), None);
            assert_eq!(grid.nearest_within(&Point3::new(1e30, -1e30, 0.0), 1e6), None);
            assert_eq!(grid.nearest_within(&Point3::new(3e38, -3e38, 0.0), 1e20), None);
            // A kilometre off the box with a larger range: every point is read (from there many
            // points are equally far in f32, so only the distance is compared).
            let off = Point3::new(1000.0, 0.0, 0.0);
            let distance = |n: Option<Neighbor>| n.map(|n| n.distance);
            assert_eq!(distance(grid.nearest_within(&off, 2000.0)), distance(tree.nearest(&off)));
        }
    }

    /// Queries a cell or more beside the grid's box, within range of it: the rows of cells
    /// clipped to the grid are empty there, and read as empty.
    #[test]
    fn queries_beside_the_box_answer_as_the_k_d_tree() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let cell = 0.01f32;
        // A block filled throughout, so that the cells before a clipped row are not empty.
        let pts: Vec<Point3<f32>> = (0..4000)
            .map(|_| Point3::from(nalgebra::Vector3::from_fn(|_, _| rng.random::<f32>() * 0.1)))
            .collect();
        let tree = KdIndex::new(&pts);
        let grid = GridIndex::new(&pts, cell);
        for _ in 0..4000 {
            let mut q = Point3::from(nalgebra::Vector3::from_fn(|_, _| rng.random::<f32>() * 0.1));
            let axis = rng.random_range(0..3);
            let off = rng.random_range(1.0..3.5) * cell;
            q[axis] = if rng.random::<bool>() { -off } else { 0.1 + off };
            let range = rng.random_range(0.5..4.0) * cell;
            let want = tree.nearest(&q).filter(|n| n.distance <= range);
            assert_eq!(grid.nearest_within(&q, range), want, "at {q:?} range {range}");
        }
    }

    #[test]
    fn empty_sparse_and_non_finite_input() {
        assert!(GridIndex::new(&[], 0.001).nearest_within(&Point3::origin(), 1.0).is_none());
        // Two points a kilometre apart: the cells grow instead of the allocation.
        let far = [Point3::new(0.0, 0.0, 0.0), Point3::new(1000.0, 1000.0, 1000.0)];
        let grid = GridIndex::new(&far, 0.001);
        assert!(grid.start.len() <= MAX_CELLS + 1);
        assert_eq!(grid.nearest_within(&Point3::new(999.0, 999.0, 999.0), 5.0).map(|n| n.index), Some(1));
        let with_nan = [Point3::new(f32::NAN, 0.0, 0.0), Point3::new(0.0, 0.0, 0.0)];
        let grid = GridIndex::new(&with_nan, 0.001);
        assert_eq!(grid.len(), 1);
        assert_eq!(grid.nearest_within(&Point3::origin(), 0.1).map(|n| n.index), Some(1));
        assert!(grid.nearest_within(&Point3::new(f32::NAN, 0.0, 0.0), 0.1).is_none());
    }
}
