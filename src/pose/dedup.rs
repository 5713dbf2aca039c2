//! Duplicate suppression across proposals.
//!
//! Two proposals often land on the same part, and a symmetric part is found under several
//! equivalent poses. Both are caught without knowing the symmetries: equivalent poses of one
//! part share its center (symmetries fix the centroid) and the scan cells that support it.

use nalgebra::Point3;
use rustc_hash::FxHashSet;

/// A verified candidate.
#[derive(Debug, Clone)]
pub struct Candidate<T> {
    pub center: Point3<f64>,
    pub confidence: f64,
    /// Range-image cells supporting it.
    pub cells: Vec<(i32, i32)>,
    pub payload: T,
}

/// Keeps candidates greedily by confidence; one is dropped when its center lies within
/// `center_distance` of a kept one, or when more than `max_shared` of its supporting cells are
/// already explained by kept ones.
pub fn suppress_duplicates<T>(
    mut cands: Vec<Candidate<T>>,
    center_distance: f64,
    max_shared: f64,
) -> Vec<Candidate<T>> {
    cands.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
    let mut kept: Vec<Candidate<T>> = Vec::new();
    let mut claimed: FxHashSet<(i32, i32)> = FxHashSet::default();
    for c in cands {
        if kept.iter().any(|k| (k.center - c.center).norm() < center_distance) {
            continue;
        }
        let shared = c.cells.iter().filter(|x| claimed.contains(x)).count();
        if !c.cells.is_empty() && shared as f64 > max_shared * c.cells.len() as f64 {
            continue;
        }
        claimed.extend(c.cells.iter().copied());
        kept.push(c);
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(x: f64, conf: f64, cells: &[(i32, i32)]) -> Candidate<u32> {
        Candidate { center: Point3::new(x, 0.0, 0.0), confidence: conf, cells: cells.to_vec(), payload: 0 }
    }

    #[test]
    fn keeps_the_best_of_each_cluster() {
        let c = vec![
            cand(0.0, 0.5, &[(0, 0)]),
            cand(0.001, 0.9, &[(0, 1)]),
            cand(0.1, 0.7, &[(5, 5), (5, 6)]),
            // Far center but explained by the second part's cells: a wrong pose on the same part.
            cand(0.05, 0.6, &[(5, 5), (5, 6), (9, 9)]),
        ];
        let kept = suppress_duplicates(c, 0.01, 0.5);
        let confs: Vec<f64> = kept.iter().map(|k| k.confidence).collect();
        assert_eq!(confs, vec![0.9, 0.7]);
    }
}
