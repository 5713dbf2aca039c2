//! k-nearest-neighbour and radius search over a fixed point set (kiddo's immutable k-d tree).
//!
//! Distances in and out of this module are plain Euclidean metres, not squared: callers think
//! in radii, and the squaring stays an implementation detail here.

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Point3;

/// A neighbour found by a query: index into the indexed points and its distance in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbor {
    pub index: usize,
    pub distance: f32,
}

/// The squared distance summed as kiddo sums it, so that a scan without the tree (and the
/// grid index) selects exactly the points the tree's radius queries select.
#[inline]
pub fn squared_distance(p: &[f32; 3], q: &Point3<f32>) -> f32 {
    let (dx, dy, dz) = (p[0] - q.x, p[1] - q.y, p[2] - q.z);
    0.0 + dx * dx + dy * dy + dz * dz
}

/// Spatial index over a point slice. Indices returned refer to that slice.
pub struct KdIndex {
    tree: Option<ImmutableKdTree<f32, 3>>,
    len: usize,
}

impl KdIndex {
    /// Builds the index; an empty slice gives an index that finds nothing.
    pub fn new(points: &[Point3<f32>]) -> Self {
        let arrays: Vec<[f32; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        Self::from_arrays(&arrays)
    }

    pub fn from_arrays(points: &[[f32; 3]]) -> Self {
        assert!(points.len() < u32::MAX as usize, "k-d tree items are u32");
        let tree = if points.is_empty() {
            None
        } else {
            // Construction only fails for an empty source, excluded above.
            Some(ImmutableKdTree::new_from_slice(points).expect("non-empty k-d tree construction"))
        };
        Self { tree, len: points.len() }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The closest point, or `None` for an empty index.
    pub fn nearest(&self, q: &Point3<f32>) -> Option<Neighbor> {
        let tree = self.tree.as_ref()?;
        let r = tree.query(&[q.x, q.y, q.z]).nearest_one::<SquaredEuclidean<f32>>().execute();
        Some(Neighbor { index: r.item as usize, distance: r.distance.sqrt() })
    }

    /// The `k` closest points, nearest first (fewer if the index is smaller).
    pub fn knn(&self, q: &Point3<f32>, k: usize) -> Vec<Neighbor> {
        let (Some(tree), Some(k)) = (self.tree.as_ref(), NonZeroUsize::new(k)) else {
            return Vec::new();
        };
        tree.query(&[q.x, q.y, q.z])
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .execute()
            .into_iter()
            .map(|r| Neighbor { index: r.item as usize, distance: r.distance.sqrt() })
            .collect()
    }

    /// Up to `k` closest points no farther than `radius`, nearest first.
    pub fn knn_within(&self, q: &Point3<f32>, k: usize, radius: f32) -> Vec<Neighbor> {
        let (Some(tree), Some(k)) = (self.tree.as_ref(), NonZeroUsize::new(k)) else {
            return Vec::new();
        };
        tree.query(&[q.x, q.y, q.z])
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .within(radius * radius)
            .execute()
            .into_iter()
            .map(|r| Neighbor { index: r.item as usize, distance: r.distance.sqrt() })
            .collect()
    }

    /// Indices of all points with distance <= `radius`, in no particular order.
    pub fn within(&self, q: &Point3<f32>, radius: f32) -> Vec<usize> {
        let Some(tree) = self.tree.as_ref() else {
            return Vec::new();
        };
        tree.query(&[q.x, q.y, q.z])
            .within::<SquaredEuclidean<f32>>(radius * radius)
            .unsorted()
            .execute()
            .into_iter()
            .map(|r| r.item as usize)
            .collect()
    }

    /// All points with distance <= `radius`, nearest first.
    pub fn within_sorted(&self, q: &Point3<f32>, radius: f32) -> Vec<Neighbor> {
        let Some(tree) = self.tree.as_ref() else {
            return Vec::new();
        };
        tree.query(&[q.x, q.y, q.z])
            .within::<SquaredEuclidean<f32>>(radius * radius)
            .execute()
            .into_iter()
            .map(|r| Neighbor { index: r.item as usize, distance: r.distance.sqrt() })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    fn random_points(n: usize, seed: u64) -> Vec<Point3<f32>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| Point3::new(rng.random(), rng.random(), rng.random())).collect()
    }

    fn brute_sorted(points: &[Point3<f32>], q: &Point3<f32>) -> Vec<(usize, f32)> {
        let mut d: Vec<(usize, f32)> = points.iter().enumerate().map(|(i, p)| (i, (p - q).norm())).collect();
        d.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        d
    }

    #[test]
    fn knn_matches_brute_force() {
        let pts = random_points(3000, 1);
        let idx = KdIndex::new(&pts);
        for q in random_points(50, 2) {
            let got = idx.knn(&q, 12);
            let want = brute_sorted(&pts, &q);
            assert_eq!(got.len(), 12);
            for (g, w) in got.iter().zip(&want) {
                assert!((g.distance - w.1).abs() < 1e-6, "{g:?} vs {w:?}");
            }
            let nn = idx.nearest(&q).unwrap();
            assert!((nn.distance - want[0].1).abs() < 1e-6);
        }
    }

    #[test]
    fn radius_matches_brute_force() {
        let pts = random_points(3000, 3);
        let idx = KdIndex::new(&pts);
        for q in random_points(50, 4) {
            let mut got = idx.within(&q, 0.1);
            got.sort_unstable();
            let mut want: Vec<usize> =
                brute_sorted(&pts, &q).into_iter().filter(|x| x.1 <= 0.1).map(|x| x.0).collect();
            want.sort_unstable();
            assert_eq!(got, want);
            let sorted = idx.within_sorted(&q, 0.1);
            assert_eq!(sorted.len(), want.len());
            assert!(sorted.windows(2).all(|w| w[0].distance <= w[1].distance));
            let bounded = idx.knn_within(&q, 5, 0.1);
            assert_eq!(bounded.len(), want.len().min(5));
        }
    }

    #[test]
    fn empty_and_duplicate_points() {
        let empty = KdIndex::new(&[]);
        assert!(empty.nearest(&Point3::origin()).is_none());
        assert!(empty.knn(&Point3::origin(), 3).is_empty());
        assert!(empty.within(&Point3::origin(), 1.0).is_empty());
        // Many identical points must not break bucket splitting.
        let dup = vec![Point3::new(0.5f32, 0.5, 0.5); 500];
        let idx = KdIndex::new(&dup);
        assert_eq!(idx.within(&Point3::new(0.5, 0.5, 0.5), 1e-6).len(), 500);
        assert_eq!(idx.knn(&Point3::origin(), 10).len(), 10);
    }
}
