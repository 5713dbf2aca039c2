//! Ball query: the points within a radius of a center, capped at a maximum count.
//!
//! 3DFMNet crops one proposal per predicted instance center this way (4096 points). When the
//! ball holds more points than the cap, a uniform random subset is kept (seeded, so a request
//! is reproducible); unlike the reference CUDA kernel, short balls are not padded with copies of
//! the first hit, since duplicates only add work downstream.

use nalgebra::Point3;
use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;

use super::kdtree::KdIndex;

/// Indices (ascending) of at most `max_points` points of `index` within `radius` of `center`.
pub fn ball_query(
    index: &KdIndex,
    center: &Point3<f32>,
    radius: f32,
    max_points: usize,
    seed: u64,
) -> Vec<usize> {
    let mut hits = index.within(center, radius);
    hits.sort_unstable();
    if hits.len() > max_points {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut keep: Vec<usize> =
            sample(&mut rng, hits.len(), max_points).into_iter().map(|k| hits[k]).collect();
        keep.sort_unstable();
        hits = keep;
    }
    hits
}

#[cfg(test)]
mod tests {
    use rand::Rng;

    use super::*;

    #[test]
    fn matches_brute_force_and_caps() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let pts: Vec<Point3<f32>> =
            (0..20000).map(|_| Point3::new(rng.random(), rng.random(), rng.random())).collect();
        let index = KdIndex::new(&pts);
        let c = Point3::new(0.5, 0.5, 0.5);
        let brute: Vec<usize> = (0..pts.len()).filter(|&i| (pts[i] - c).norm() <= 0.2).collect();
        assert!(brute.len() > 500);
        assert_eq!(ball_query(&index, &c, 0.2, usize::MAX, 0), brute);
        let capped = ball_query(&index, &c, 0.2, 256, 7);
        assert_eq!(capped.len(), 256);
        assert!(capped.windows(2).all(|w| w[0] < w[1]));
        assert!(capped.iter().all(|i| brute.binary_search(i).is_ok()));
        assert_eq!(capped, ball_query(&index, &c, 0.2, 256, 7), "same seed, same subset");
        assert_ne!(capped, ball_query(&index, &c, 0.2, 256, 8));
        // The subset is spread over the ball, not its first hits: mean close to the center.
        let mean = capped.iter().map(|&i| pts[i].coords).sum::<nalgebra::Vector3<f32>>() / 256.0;
        assert!((mean - c.coords).norm() < 0.03);
    }
}
