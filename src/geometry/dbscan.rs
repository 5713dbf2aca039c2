//! DBSCAN clustering (Ester et al. 1996) with the scikit-learn conventions the reference uses:
//! a point is a core point when at least `min_samples` points (itself included) lie within
//! `eps`; clusters are numbered in order of discovery, scanning points by index.
//!
//! A border point reachable from several clusters joins the first one discovered, so the
//! labelling is a pure function of the input order.

use nalgebra::Point3;
use rayon::prelude::*;

use super::kdtree::KdIndex;

/// Cluster label per point; `None` is noise.
pub type Labels = Vec<Option<u32>>;

/// Clusters `points`; returns the label of each point and the number of clusters.
pub fn dbscan(points: &[Point3<f32>], eps: f32, min_samples: usize) -> (Labels, usize) {
    let index = KdIndex::new(points);
    // Pass 1 (parallel): which points are core points.
    let core: Vec<bool> = points.par_iter().map(|p| index.within(p, eps).len() >= min_samples).collect();
    // Pass 2: grow clusters from unlabelled core points in index order.
    let mut labels: Labels = vec![None; points.len()];
    let mut n_clusters = 0u32;
    let mut stack = Vec::new();
    for seed in 0..points.len() {
        if labels[seed].is_some() || !core[seed] {
            continue;
        }
        labels[seed] = Some(n_clusters);
        stack.push(seed);
        while let Some(i) = stack.pop() {
            for j in index.within(&points[i], eps) {
                if labels[j].is_none() {
                    labels[j] = Some(n_clusters);
                    if core[j] {
                        stack.push(j);
                    }
                }
            }
        }
        n_clusters += 1;
    }
    (labels, n_clusters as usize)
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    /// Textbook DBSCAN on an O(n^2) neighbour matrix, scanning in index order.
    fn brute(points: &[Point3<f32>], eps: f32, min_samples: usize) -> Labels {
        let n = points.len();
        let nb: Vec<Vec<usize>> = (0..n)
            .map(|i| (0..n).filter(|&j| (points[i] - points[j]).norm_squared() <= eps * eps).collect())
            .collect();
        let core: Vec<bool> = nb.iter().map(|v| v.len() >= min_samples).collect();
        let mut labels = vec![None; n];
        let mut c = 0;
        for s in 0..n {
            if labels[s].is_some() || !core[s] {
                continue;
            }
            let mut queue = std::collections::VecDeque::from([s]);
            labels[s] = Some(c);
            while let Some(i) = queue.pop_front() {
                for &j in &nb[i] {
                    if labels[j].is_none() {
                        labels[j] = Some(c);
                        if core[j] {
                            queue.push_back(j);
                        }
                    }
                }
            }
            c += 1;
        }
        labels
    }

    #[test]
    fn matches_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        for trial in 0..6 {
            // Blobs plus uniform noise.
            let mut pts = Vec::new();
            for _ in 0..5 {
                let c = Point3::new(rng.random::<f32>(), rng.random::<f32>(), rng.random::<f32>());
                for _ in 0..rng.random_range(5..120) {
                    pts.push(c + nalgebra::Vector3::from_fn(|_, _| rng.random_range(-0.03..0.03)));
                }
            }
            for _ in 0..200 {
                pts.push(Point3::new(rng.random(), rng.random(), rng.random()));
            }
            let (eps, min_samples) = (0.02 + 0.01 * trial as f32, 2 + trial);
            let (got, n) = dbscan(&pts, eps, min_samples);
            assert_eq!(got, brute(&pts, eps, min_samples), "trial {trial}");
            assert_eq!(n, got.iter().flatten().map(|&l| l + 1).max().unwrap_or(0) as usize);
        }
    }

    #[test]
    fn separate_blobs_are_separate_clusters() {
        let mut pts = Vec::new();
        for c in [0.0f32, 1.0, 2.0] {
            for k in 0..10 {
                pts.push(Point3::new(c + 0.001 * k as f32, 0.0, 0.0));
            }
        }
        pts.push(Point3::new(10.0, 0.0, 0.0));
        let (labels, n) = dbscan(&pts, 0.005, 3);
        assert_eq!(n, 3);
        assert_eq!(labels[0], Some(0));
        assert_eq!(labels[15], Some(1));
        assert_eq!(labels[25], Some(2));
        assert_eq!(labels[30], None);
        assert_eq!(dbscan(&[], 1.0, 2), (vec![], 0));
    }
}
