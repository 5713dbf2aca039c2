//! Network inputs built from a point cloud: the KPConv grid pyramid with its radius-neighbour
//! and pooling indices, and the superpoint kNN graph with the geometric-structure quantities
//! (distances, angles, geodesic distances) that the attention layers embed.
//!
//! The graph receives raw quantities and does the sinusoidal embedding itself, so Rust and the
//! training code share one definition of every number here: training reads what
//! [`crate::learned::dataset`] writes with this very code.
//!
//! Index conventions follow KPConv: a missing neighbour is the "shadow" index `n` (one past the
//! last point), which the graph maps to a far-away point with zero features.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use super::config::FocusNetConfig;
use crate::geometry::kdtree::KdIndex;
use crate::geometry::voxel::voxel_grid_indexed;

/// Points of one pyramid level with their convolution neighbourhoods.
#[derive(Debug, Clone, PartialEq)]
pub struct Level {
    pub points: Vec<Point3<f32>>,
    /// `len() x width` neighbour indices into `points` (nearest first, padded with `len()`).
    pub neighbors: Vec<i64>,
    pub width: usize,
}

impl Level {
    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// Strided-convolution neighbourhoods: for each point of level `l`, points of level `l - 1`.
#[derive(Debug, Clone, PartialEq)]
pub struct Pool {
    pub indices: Vec<i64>,
    pub width: usize,
}

/// The superpoint graph: kNN (self first) and what the geometric embeddings are made of.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeGraph {
    /// `n x k` neighbour indices (padded with `n`).
    pub knn: Vec<i64>,
    /// `n x k` Euclidean distances (diameters; padding gets a large value the graph masks).
    pub dist: Vec<f32>,
    /// `n x k x angle_k` angles (radians) between the anchor `p_j - p_i` and the reference
    /// vectors from `p_j` to its own nearest neighbours.
    pub angle: Vec<f32>,
    /// `n x k` geodesic distances over the surface graph (diameters, capped), scene side only.
    pub geodesic: Option<Vec<f32>>,
    pub k: usize,
    pub angle_k: usize,
}

/// Everything one branch of the network reads.
#[derive(Debug, Clone, PartialEq)]
pub struct NetInputs {
    pub levels: Vec<Level>,
    pub pools: Vec<Pool>,
    pub graph: NodeGraph,
}

impl NetInputs {
    /// The superpoints (last level), where objectness and offsets are predicted.
    pub fn nodes(&self) -> &[Point3<f32>] {
        &self.levels.last().expect("at least two levels").points
    }
}

/// Distance given to padded kNN slots: far beyond any key mask.
pub const PAD_DISTANCE: f32 = 1.0e3;

/// Builds the inputs of one cloud already scaled to model diameters. `geodesic` is needed on
/// the scene side only. Returns `None` when the cloud has no points.
pub fn build(points: &[Point3<f32>], cfg: &FocusNetConfig, geodesic: bool) -> Option<NetInputs> {
    if points.is_empty() {
        return None;
    }
    let mut level_points = Vec::with_capacity(cfg.num_levels);
    let mut l0 = voxel_grid_indexed(points, cfg.voxel(0) as f64).points;
    if l0.len() > cfg.max_scene_points {
        // A safety valve for bins far larger than the part: an even stride keeps the coverage.
        let stride = l0.len().div_ceil(cfg.max_scene_points);
        l0 = l0.into_iter().step_by(stride).collect();
    }
    level_points.push(l0);
    for l in 1..cfg.num_levels {
        let next = voxel_grid_indexed(&level_points[l - 1], cfg.voxel(l) as f64).points;
        level_points.push(next);
    }
    let indices: Vec<KdIndex> = level_points.iter().map(|p| KdIndex::new(p)).collect();
    let levels = (0..cfg.num_levels)
        .map(|l| Level {
            neighbors: radius_neighbors(
                &level_points[l],
                &indices[l],
                level_points[l].len(),
                cfg.radius(l),
                cfg.neighbor_limits[l],
            ),
            width: cfg.neighbor_limits[l],
            points: level_points[l].clone(),
        })
        .collect();
    let pools = (1..cfg.num_levels)
        .map(|l| Pool {
            indices: radius_neighbors(
                &level_points[l],
                &indices[l - 1],
                level_points[l - 1].len(),
                cfg.radius(l - 1),
                cfg.pool_limits[l - 1],
            ),
            width: cfg.pool_limits[l - 1],
        })
        .collect();
    let last = cfg.num_levels - 1;
    let graph = node_graph(&level_points[last], &indices[last], cfg, geodesic);
    Some(NetInputs { levels, pools, graph })
}

/// For each query, the indices of up to `width` points of `index` within `radius`, nearest
/// first, padded with `shadow`.
fn radius_neighbors(
    queries: &[Point3<f32>],
    index: &KdIndex,
    shadow: usize,
    radius: f32,
    width: usize,
) -> Vec<i64> {
    queries
        .par_iter()
        .flat_map_iter(|q| {
            let found = index.within_sorted(q, radius);
            (0..width).map(move |m| found.get(m).map_or(shadow as i64, |n| n.index as i64))
        })
        .collect()
}

fn node_graph(nodes: &[Point3<f32>], index: &KdIndex, cfg: &FocusNetConfig, geodesic: bool) -> NodeGraph {
    let n = nodes.len();
    let k = cfg.knn;
    let knn: Vec<i64> = nodes
        .par_iter()
        .flat_map_iter(|q| {
            let found = index.knn(q, k);
            (0..k).map(move |m| found.get(m).map_or(n as i64, |nb| nb.index as i64))
        })
        .collect();
    let at = |i: usize, m: usize| -> Option<usize> {
        let j = knn[i * k + m];
        (j < n as i64).then_some(j as usize)
    };
    let mut dist = vec![PAD_DISTANCE; n * k];
    let mut angle = vec![0.0f32; n * k * cfg.angle_k];
    for i in 0..n {
        for m in 0..k {
            let Some(j) = at(i, m) else { continue };
            let anchor: Vector3<f32> = nodes[j] - nodes[i];
            dist[i * k + m] = anchor.norm();
            for a in 0..cfg.angle_k {
                // Reference vectors at the neighbour j: to j's (a+1)-th nearest node.
                if let Some(r) = at(j, a + 1) {
                    let refv: Vector3<f32> = nodes[r] - nodes[j];
                    angle[(i * k + m) * cfg.angle_k + a] =
                        anchor.cross(&refv).norm().atan2(anchor.dot(&refv));
                }
            }
        }
    }
    let geodesic = geodesic.then(|| geodesic_distances(nodes, &knn, k, cfg));
    NodeGraph { knn, dist, angle, geodesic, k, angle_k: cfg.angle_k }
}

/// Shortest paths over the surface graph (each node linked to its kNN within
/// `geodesic_edge` node voxels, both ways), read at each node's kNN. Two points on different
/// parts that touch in space are far apart along the surface: this is what tells the heads
/// where one instance ends.
fn geodesic_distances(nodes: &[Point3<f32>], knn: &[i64], k: usize, cfg: &FocusNetConfig) -> Vec<f32> {
    let n = nodes.len();
    let max_edge = cfg.geodesic_edge * cfg.voxel(cfg.num_levels - 1);
    let mut adj: Vec<Vec<(usize, f32)>> = vec![Vec::new(); n];
    for i in 0..n {
        for m in 1..k {
            let j = knn[i * k + m];
            if j >= n as i64 {
                continue;
            }
            let j = j as usize;
            let d = (nodes[j] - nodes[i]).norm();
            if d <= max_edge {
                adj[i].push((j, d));
                adj[j].push((i, d));
            }
        }
    }
    for list in &mut adj {
        list.sort_by_key(|e| e.0);
        list.dedup_by_key(|e| e.0);
    }
    let cap = cfg.geodesic_cap;
    (0..n)
        .into_par_iter()
        .flat_map_iter(|i| {
            let row = &knn[i * k..(i + 1) * k];
            let found = dijkstra_to(&adj, i, row, n, cap);
            found.into_iter()
        })
        .collect()
}

#[derive(PartialEq)]
struct Item(f32, usize);

impl Eq for Item {}

impl Ord for Item {
    fn cmp(&self, other: &Self) -> Ordering {
        // Min-heap on distance, ties by index for determinism.
        other.0.total_cmp(&self.0).then_with(|| other.1.cmp(&self.1))
    }
}

impl PartialOrd for Item {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// Distances from `src` to each of `targets` (capped at `cap`; padding and unreachable get `cap`).
fn dijkstra_to(adj: &[Vec<(usize, f32)>], src: usize, targets: &[i64], n: usize, cap: f32) -> Vec<f32> {
    let mut best: rustc_hash::FxHashMap<usize, f32> = rustc_hash::FxHashMap::default();
    let mut heap = BinaryHeap::new();
    best.insert(src, 0.0);
    heap.push(Item(0.0, src));
    let mut remaining: Vec<usize> = targets.iter().filter(|&&t| t < n as i64).map(|&t| t as usize).collect();
    remaining.sort_unstable();
    remaining.dedup();
    let mut settled = rustc_hash::FxHashSet::default();
    while let Some(Item(d, u)) = heap.pop() {
        if d > cap || remaining.is_empty() {
            break;
        }
        if !settled.insert(u) {
            continue;
        }
        if let Ok(pos) = remaining.binary_search(&u) {
            remaining.remove(pos);
        }
        for &(v, w) in &adj[u] {
            let nd = d + w;
            if nd <= cap && best.get(&v).is_none_or(|&old| nd < old) {
                best.insert(v, nd);
                heap.push(Item(nd, v));
            }
        }
    }
    targets
        .iter()
        .map(|&t| {
            if t >= n as i64 {
                return cap;
            }
            let t = t as usize;
            if settled.contains(&t) { best[&t].min(cap) } else { cap }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn plane(n: usize, seed: u64) -> Vec<Point3<f32>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| Point3::new(rng.random::<f32>(), rng.random::<f32>(), 0.01 * rng.random::<f32>()))
            .collect()
    }

    #[test]
    fn pyramid_shrinks_and_neighbours_are_nearest_first_within_radius() {
        let cfg = FocusNetConfig::default();
        let pts = plane(20_000, 1);
        let inp = build(&pts, &cfg, true).unwrap();
        assert_eq!(inp.levels.len(), cfg.num_levels);
        for w in inp.levels.windows(2) {
            assert!(w[1].len() < w[0].len());
        }
        for (l, level) in inp.levels.iter().enumerate() {
            let n = level.len();
            assert_eq!(level.neighbors.len(), n * level.width);
            for i in (0..n).step_by(97) {
                let row = &level.neighbors[i * level.width..(i + 1) * level.width];
                // Self is nearest.
                assert_eq!(row[0], i as i64);
                let mut last = 0.0;
                for &j in row.iter().take_while(|&&j| j < n as i64) {
                    let d = (level.points[j as usize] - level.points[i]).norm();
                    assert!(d <= cfg.radius(l) + 1e-6 && d + 1e-6 >= last);
                    last = d;
                }
                // Brute force: the row holds min(count, width) points.
                let count =
                    level.points.iter().filter(|q| (*q - level.points[i]).norm() <= cfg.radius(l)).count();
                let held = row.iter().filter(|&&j| j < n as i64).count();
                assert_eq!(held, count.min(level.width));
            }
        }
        for (l, pool) in inp.pools.iter().enumerate() {
            let prev = &inp.levels[l];
            assert_eq!(pool.indices.len(), inp.levels[l + 1].len() * pool.width);
            assert!(pool.indices.iter().all(|&j| j <= prev.len() as i64));
        }
    }

    #[test]
    fn graph_distances_angles_and_geodesics_are_consistent() {
        let cfg = FocusNetConfig::default();
        let pts = plane(20_000, 2);
        let inp = build(&pts, &cfg, true).unwrap();
        let g = &inp.graph;
        let nodes = inp.nodes();
        let geo = g.geodesic.as_ref().unwrap();
        for i in 0..nodes.len() {
            assert_eq!(g.knn[i * g.k], i as i64);
            assert_eq!(g.dist[i * g.k], 0.0);
            assert_eq!(geo[i * g.k], 0.0);
            for m in 1..g.k {
                let j = g.knn[i * g.k + m] as usize;
                let d = (nodes[j] - nodes[i]).norm();
                assert!((g.dist[i * g.k + m] - d).abs() < 1e-6);
                // A path is never shorter than the straight line.
                assert!(geo[i * g.k + m] + 1e-5 >= d.min(cfg.geodesic_cap));
                for a in 0..g.angle_k {
                    let v = g.angle[(i * g.k + m) * g.angle_k + a];
                    assert!((0.0..=std::f32::consts::PI + 1e-5).contains(&v));
                }
            }
        }
        // On a connected sheet, near neighbours are reachable and close to their distance.
        let near: Vec<f32> = (0..nodes.len()).map(|i| geo[i * g.k + 1] / g.dist[i * g.k + 1]).collect();
        let mean = near.iter().sum::<f32>() / near.len() as f32;
        assert!(mean < 1.2, "mean geodesic / euclidean for the nearest neighbour: {mean}");
    }

    #[test]
    fn separated_parts_are_far_apart_along_the_surface() {
        let cfg = FocusNetConfig::default();
        // Two sheets 0.45 diameters apart in z, wider than a surface edge (1.75 node voxels =
        // 0.35): kNN crosses the gap near the sheets' borders, the surface graph never does.
        let mut pts = plane(10_000, 3);
        pts.extend(plane(10_000, 4).into_iter().map(|p| Point3::new(p.x, p.y, p.z + 0.45)));
        let inp = build(&pts, &cfg, true).unwrap();
        let g = &inp.graph;
        let nodes = inp.nodes();
        let geo = g.geodesic.as_ref().unwrap();
        let mut crossing = 0;
        for i in 0..nodes.len() {
            for m in 1..g.k {
                let j = g.knn[i * g.k + m] as usize;
                if (nodes[i].z > 0.2) != (nodes[j].z > 0.2) {
                    crossing += 1;
                    assert_eq!(geo[i * g.k + m], cfg.geodesic_cap);
                }
            }
        }
        assert!(crossing > 0, "the kNN graph should link the two sheets somewhere");
    }

    #[test]
    fn tiny_clouds_pad_instead_of_failing() {
        let cfg = FocusNetConfig::default();
        assert!(build(&[], &cfg, true).is_none());
        let inp = build(&[Point3::new(0.0, 0.0, 0.0), Point3::new(0.01, 0.0, 0.0)], &cfg, true).unwrap();
        let g = &inp.graph;
        let n = inp.nodes().len() as i64;
        assert!(g.knn.iter().skip(1).all(|&j| j == n || j == 0));
        assert!(g.dist[1..].iter().all(|&d| d == PAD_DISTANCE || d == 0.0));
    }
}
