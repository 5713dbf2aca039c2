//! Choosing the instances: duplicates removed and conflicts resolved jointly.
//!
//! Two proposals often land on the same part, and a symmetric part is found under several
//! equivalent poses. Both are caught without knowing the symmetries: equivalent poses of one
//! part share its center (symmetries fix the centroid) and the scan cells that support it.
//!
//! Conflicting candidates (one center near the other's, or one explaining much of what the
//! other explains) cannot both be right. Instead of keeping the most confident and dropping
//! whatever conflicts with it, each group of conflicting candidates is resolved as a whole
//! (explaining away, as in global hypotheses verification): the set without conflicts whose
//! members are together most likely right. A pose straddling two parts loses to the two poses
//! that each explain one of them, even when it alone scores higher than either.

use nalgebra::Point3;
use rustc_hash::FxHashSet;

/// A verified candidate.
#[derive(Debug, Clone)]
pub struct Candidate<T> {
    pub center: Point3<f64>,
    /// Estimated probability that the candidate is right.
    pub confidence: f64,
    /// Range-image cells supporting it.
    pub cells: Vec<(i32, i32)>,
    pub payload: T,
}

/// Groups of conflicting candidates larger than this are resolved greedily (the exact search
/// is exponential in the group size; bins rarely give groups of more than a handful).
const EXACT_GROUP: usize = 14;

/// Keeps the most probable set of candidates without conflicts, best first. Two candidates
/// conflict when their centers are closer than `center_distance`, or when more than
/// `max_shared` of the smaller one's supporting cells also support the other.
pub fn suppress_duplicates<T>(
    cands: Vec<Candidate<T>>,
    center_distance: f64,
    max_shared: f64,
) -> Vec<Candidate<T>> {
    suppress_duplicates_by(cands, |_, _| center_distance, max_shared)
}

/// [`suppress_duplicates`] with the conflict distance of each pair (candidates of different
/// models: the smaller part's).
pub fn suppress_duplicates_by<T>(
    mut cands: Vec<Candidate<T>>,
    center_distance: impl Fn(&Candidate<T>, &Candidate<T>) -> f64,
    max_shared: f64,
) -> Vec<Candidate<T>> {
    cands.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
    let n = cands.len();
    let sets: Vec<FxHashSet<(i32, i32)>> = cands.iter().map(|c| c.cells.iter().copied().collect()).collect();
    let conflict = |i: usize, j: usize| {
        if (cands[i].center - cands[j].center).norm() < center_distance(&cands[i], &cands[j]) {
            return true;
        }
        let (small, large) = if sets[i].len() <= sets[j].len() { (i, j) } else { (j, i) };
        let shared = sets[small].iter().filter(|c| sets[large].contains(c)).count();
        !sets[small].is_empty() && shared as f64 > max_shared * sets[small].len() as f64
    };
    let mut adjacent = vec![Vec::new(); n];
    for i in 0..n {
        for j in i + 1..n {
            if conflict(i, j) {
                adjacent[i].push(j);
                adjacent[j].push(i);
            }
        }
    }
    // -ln(1 - p): the log-probability that not all of a set are wrong grows with it, and two
    // candidates at 0.9 weigh as much as one at 0.99.
    let weight: Vec<f64> = cands.iter().map(|c| -(1.0 - c.confidence.clamp(0.0, 1.0 - 1e-9)).ln()).collect();
    let mut keep = vec![false; n];
    let mut seen = vec![false; n];
    for start in 0..n {
        if seen[start] {
            continue;
        }
        let mut group = vec![start];
        seen[start] = true;
        let mut k = 0;
        while k < group.len() {
            for &j in &adjacent[group[k]] {
                if !seen[j] {
                    seen[j] = true;
                    group.push(j);
                }
            }
            k += 1;
        }
        group.sort_unstable(); // by decreasing confidence
        for i in best_independent_set(&group, &adjacent, &weight) {
            keep[i] = true;
        }
    }
    let mut i = 0;
    cands.retain(|_| {
        i += 1;
        keep[i - 1]
    });
    cands
}

/// The heaviest subset of `group` with no two members adjacent: exact for small groups,
/// greedy by weight otherwise. `group` is sorted by decreasing weight.
fn best_independent_set(group: &[usize], adjacent: &[Vec<usize>], weight: &[f64]) -> Vec<usize> {
    let greedy = || {
        let mut chosen: Vec<usize> = Vec::new();
        for &i in group {
            if chosen.iter().all(|c| !adjacent[i].contains(c)) {
                chosen.push(i);
            }
        }
        chosen
    };
    if group.len() > EXACT_GROUP {
        return greedy();
    }
    let mut best = greedy();
    let mut best_w: f64 = best.iter().map(|&i| weight[i]).sum();
    // Depth-first over the members in weight order, pruned by the weight still available.
    let mut chosen = Vec::new();
    search(group, adjacent, weight, 0, 0.0, &mut chosen, &mut best, &mut best_w);
    best.sort_unstable();
    best
}

#[allow(clippy::too_many_arguments)]
fn search(
    group: &[usize],
    adjacent: &[Vec<usize>],
    weight: &[f64],
    at: usize,
    w: f64,
    chosen: &mut Vec<usize>,
    best: &mut Vec<usize>,
    best_w: &mut f64,
) {
    if at == group.len() {
        if w > *best_w + 1e-12 {
            *best_w = w;
            *best = chosen.clone();
        }
        return;
    }
    let rest: f64 = group[at..].iter().map(|&i| weight[i]).sum();
    if w + rest <= *best_w + 1e-12 {
        return;
    }
    let i = group[at];
    if chosen.iter().all(|c| !adjacent[i].contains(c)) {
        chosen.push(i);
        search(group, adjacent, weight, at + 1, w + weight[i], chosen, best, best_w);
        chosen.pop();
    }
    search(group, adjacent, weight, at + 1, w, chosen, best, best_w);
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

    #[test]
    fn a_pose_straddling_two_parts_loses_to_the_two_it_overlaps() {
        let left: Vec<(i32, i32)> = (0..10).map(|i| (i, 0)).collect();
        let right: Vec<(i32, i32)> = (10..20).map(|i| (i, 0)).collect();
        let straddling: Vec<(i32, i32)> = (5..15).map(|i| (i, 0)).collect();
        let c = vec![cand(0.0, 0.85, &left), cand(0.2, 0.85, &right), cand(0.1, 0.95, &straddling)];
        let kept = suppress_duplicates(c, 0.01, 0.25);
        let xs: Vec<f64> = kept.iter().map(|k| k.center.x).collect();
        assert_eq!(xs, vec![0.0, 0.2], "greedy would keep the straddling pose alone");
        // Alone against one of them, the more probable pose wins.
        let c = vec![cand(0.0, 0.85, &left), cand(0.1, 0.95, &straddling)];
        assert_eq!(suppress_duplicates(c, 0.01, 0.25)[0].confidence, 0.95);
    }

    #[test]
    fn large_groups_fall_back_to_greedy() {
        // A chain of 30 candidates each conflicting with the next: alternate ones survive.
        let c: Vec<Candidate<u32>> =
            (0..30).map(|i| cand(i as f64 * 0.006, 0.9 - 0.001 * i as f64, &[(i, 0)])).collect();
        let kept = suppress_duplicates(c, 0.01, 0.25);
        assert_eq!(kept.len(), 15);
        assert!(kept.windows(2).all(|w| w[1].center.x - w[0].center.x > 0.01));
    }
}
