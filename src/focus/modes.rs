//! Weighted mode seeking (mean shift with a flat kernel) over center votes.
//!
//! Votes for one instance scatter by the alpha quantisation and normal noise, and votes from
//! wrong pairs scatter everywhere; the dense spots are the instances. Mean shift finds them
//! without knowing how many there are, and a bandwidth tied to the part's smallest extent keeps
//! two touching parts apart.

use nalgebra::{Point3, Vector3};

use crate::geometry::KdIndex;

/// A located mode: position, summed weight and number of votes within the bandwidth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mode {
    pub position: Point3<f64>,
    pub weight: f64,
    pub count: usize,
}

/// Finds modes of weighted points. Starts are taken in decreasing weight; a start already
/// within `bandwidth` of a found mode is skipped, and modes converging within half a bandwidth
/// of an earlier one are merged into it.
pub fn find_modes(points: &[Point3<f32>], weights: &[f64], bandwidth: f32, max_iter: usize) -> Vec<Mode> {
    assert_eq!(points.len(), weights.len());
    let index = KdIndex::new(points);
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_by(|&a, &b| weights[b].total_cmp(&weights[a]));
    let mut covered = vec![false; points.len()];
    let mut modes: Vec<Mode> = Vec::new();
    let shift = |start: Point3<f32>| -> (Point3<f32>, Vec<usize>) {
        let mut x = start;
        let mut members = Vec::new();
        for _ in 0..max_iter {
            members = index.within(&x, bandwidth);
            let w: f64 = members.iter().map(|&i| weights[i]).sum();
            if w <= 0.0 {
                break;
            }
            let m: Vector3<f64> =
                members.iter().map(|&i| points[i].coords.cast::<f64>() * weights[i]).sum::<Vector3<f64>>()
                    / w;
            let next = Point3::from(m.cast::<f32>());
            let moved = (next - x).norm();
            x = next;
            if moved < 1e-3 * bandwidth {
                break;
            }
        }
        (x, members)
    };
    for &s in &order {
        if covered[s] {
            continue;
        }
        let (x, members) = shift(points[s]);
        for &i in &index.within(&x, bandwidth) {
            covered[i] = true;
        }
        covered[s] = true;
        let weight: f64 = members.iter().map(|&i| weights[i]).sum();
        if let Some(m) = modes.iter_mut().find(|m| (m.position.cast::<f32>() - x).norm() < 0.5 * bandwidth) {
            // Same mode reached again: keep the heavier estimate.
            if weight > m.weight {
                *m = Mode { position: x.cast::<f64>(), weight, count: members.len() };
            }
            continue;
        }
        modes.push(Mode { position: x.cast::<f64>(), weight, count: members.len() });
    }
    modes.sort_by(|a, b| b.weight.total_cmp(&a.weight));
    modes
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    #[test]
    fn finds_separated_blobs_in_noise() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let truth =
            [Point3::new(0.0f32, 0.0, 0.5), Point3::new(0.02, 0.0, 0.5), Point3::new(0.0, 0.05, 0.52)];
        let mut pts = Vec::new();
        for c in &truth {
            for _ in 0..60 {
                pts.push(c + Vector3::from_fn(|_, _| rng.random_range(-0.002f32..0.002)));
            }
        }
        for _ in 0..100 {
            pts.push(Point3::new(
                rng.random_range(-0.1..0.1),
                rng.random_range(-0.1..0.1),
                rng.random_range(0.4..0.6),
            ));
        }
        let w = vec![1.0; pts.len()];
        let modes = find_modes(&pts, &w, 0.005, 20);
        for c in &truth {
            let m = modes
                .iter()
                .take(3)
                .map(|m| (m.position.cast::<f32>() - c).norm())
                .fold(f32::INFINITY, f32::min);
            assert!(m < 0.001, "no mode near {c}: {modes:?}");
        }
        assert!(modes[3].weight < 0.3 * modes[2].weight);
    }
}
