//! Post-processing of the matching network, from its six outputs to pose hypotheses: the two
//! masks select superpoints, coarse matching pairs them, point matching inside each pair's
//! patches is optimal transport with a dustbin (Sinkhorn), and local-to-global registration
//! picks the pose that the most correspondences agree with.
//!
//! This is a port of `train/postprocess_match.py` step for step (float64, lower index wins
//! every tie); the parity test compares the two on the golden sample.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::geometry::Pose;
use crate::geometry::procrustes::weighted_procrustes;

/// Post-processing settings (`models/match/config.json`, "matching").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MatchPostParams {
    /// Learned dustbin score of the optimal transport.
    pub alpha: f64,
    pub mask_logit: f32,
    pub min_nodes: usize,
    pub num_corr: usize,
    pub patch_k: usize,
    pub sinkhorn_iters: usize,
    pub fine_threshold: f64,
    pub min_local_corr: usize,
    /// Inlier residual, diameters.
    pub acceptance: f64,
    pub refine_iters: usize,
    pub num_hypotheses: usize,
    /// The dual-masking ablation switches: a disabled mask keeps every node of its side.
    #[serde(default = "enabled")]
    pub use_instance_mask: bool,
    #[serde(default = "enabled")]
    pub use_overlap_mask: bool,
}

fn enabled() -> bool {
    true
}

/// The network's outputs for one proposal (row-major feature matrices).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MatchOutputs {
    pub inst_logit: Vec<f32>,
    pub overlap_logit: Vec<f32>,
    pub crop_node_feat: Vec<f32>,
    pub model_node_feat: Vec<f32>,
    pub crop_fine_feat: Vec<f32>,
    pub model_fine_feat: Vec<f32>,
}

/// What the post-processing found, in the network's frames (model -> crop, diameters).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MatchResult {
    pub crop_nodes: Vec<usize>,
    pub model_nodes: Vec<usize>,
    pub node_pairs: Vec<(usize, usize)>,
    /// (crop level-1 index, model level-1 index, weight).
    pub corr: Vec<(usize, usize, f64)>,
    /// Refined hypotheses, best first (empty when no node pair had enough correspondences).
    pub hypotheses: Vec<Pose>,
    /// Correspondences within the acceptance residual of the best hypothesis.
    pub inliers: usize,
}

/// One side's level-1 geometry: points, their parent nodes and the fine features.
pub struct Side<'a> {
    pub points_1: &'a [Point3<f32>],
    pub up_1: &'a [i64],
}

/// Nodes whose logit exceeds the threshold, or the `min_nodes` highest when too few do.
pub fn keep_nodes(logit: &[f32], thr: f32, min_nodes: usize) -> Vec<usize> {
    let kept: Vec<usize> = (0..logit.len()).filter(|&i| logit[i] > thr).collect();
    if kept.len() >= min_nodes {
        return kept;
    }
    let mut order: Vec<usize> = (0..logit.len()).collect();
    order.sort_by(|&a, &b| logit[b].total_cmp(&logit[a]));
    let mut top: Vec<usize> = order.into_iter().take(min_nodes).collect();
    top.sort_unstable();
    top
}

fn row(m: &[f32], i: usize, c: usize) -> &[f32] {
    &m[i * c..(i + 1) * c]
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum()
}

/// Indices of the `k` largest values, largest first, ties to the lower index.
fn top_k(values: &[f64], k: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| values[b].total_cmp(&values[a]));
    order.truncate(k);
    order
}

/// Node pairs among the kept nodes by dual-normalised feature similarity, best first.
pub fn coarse_pairs(
    crop_feat: &[f32],
    model_feat: &[f32],
    d: usize,
    ci: &[usize],
    mj: &[usize],
    num_corr: usize,
) -> Vec<(usize, usize)> {
    let (n, m) = (ci.len(), mj.len());
    if n == 0 || m == 0 {
        return Vec::new();
    }
    let mut s = vec![0.0f64; n * m];
    for (a, &i) in ci.iter().enumerate() {
        for (b, &j) in mj.iter().enumerate() {
            s[a * m + b] = (-(2.0 - 2.0 * dot(row(crop_feat, i, d), row(model_feat, j, d)))).exp();
        }
    }
    let rows: Vec<f64> = (0..n).map(|a| s[a * m..(a + 1) * m].iter().sum()).collect();
    let cols: Vec<f64> = (0..m).map(|b| (0..n).map(|a| s[a * m + b]).sum()).collect();
    let dual: Vec<f64> = (0..n * m).map(|k| (s[k] / rows[k / m]) * (s[k] / cols[k % m])).collect();
    top_k(&dual, num_corr).into_iter().map(|k| (ci[k / m], mj[k % m])).collect()
}

/// The first `k` level-1 points (by index) whose parent is `node`.
pub fn patch(up_1: &[i64], node: usize, k: usize) -> Vec<usize> {
    (0..up_1.len()).filter(|&i| up_1[i] == node as i64).take(k).collect()
}

fn logsumexp(v: impl Iterator<Item = f64> + Clone) -> f64 {
    let m = v.clone().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + v.map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// Log-domain Sinkhorn with a dustbin row and column of score `alpha` (GeoTransformer's
/// learnable log optimal transport): `scores` is `m x n`, the result `(m + 1) x (n + 1)`.
pub fn log_sinkhorn(scores: &[f64], m: usize, n: usize, alpha: f64, iters: usize) -> Vec<f64> {
    let (rm, cn) = (m + 1, n + 1);
    let mut z = vec![alpha; rm * cn];
    for a in 0..m {
        z[a * cn..a * cn + n].copy_from_slice(&scores[a * n..(a + 1) * n]);
    }
    let norm = -((m + n) as f64).ln();
    let mut log_mu = vec![norm; rm];
    log_mu[m] = (n as f64).ln() + norm;
    let mut log_nu = vec![norm; cn];
    log_nu[n] = (m as f64).ln() + norm;
    let (mut u, mut v) = (vec![0.0f64; rm], vec![0.0f64; cn]);
    for _ in 0..iters {
        for a in 0..rm {
            u[a] = log_mu[a] - logsumexp((0..cn).map(|b| z[a * cn + b] + v[b]));
        }
        for b in 0..cn {
            v[b] = log_nu[b] - logsumexp((0..rm).map(|a| z[a * cn + b] + u[a]));
        }
    }
    (0..rm * cn).map(|k| z[k] + u[k / cn] + v[k % cn] - norm).collect()
}

/// First index of the maximum.
fn argmax(v: impl Iterator<Item = f64>) -> usize {
    let mut best = (0, f64::NEG_INFINITY);
    for (i, x) in v.enumerate() {
        if x > best.1 {
            best = (i, x);
        }
    }
    best.0
}

/// Mutual top-1 matches of one patch pair above the threshold: (row, col, probability).
pub fn point_matches(cf: &[&[f32]], mf: &[&[f32]], p: &MatchPostParams) -> Vec<(usize, usize, f64)> {
    let (m, n) = (cf.len(), mf.len());
    let c = cf.first().map_or(1, |r| r.len()) as f64;
    let scores: Vec<f64> = (0..m * n).map(|k| dot(cf[k / n], mf[k % n]) / c.sqrt()).collect();
    let log_p = log_sinkhorn(&scores, m, n, p.alpha, p.sinkhorn_iters);
    let prob = |a: usize, b: usize| log_p[a * (n + 1) + b].exp();
    let col_best: Vec<usize> = (0..n).map(|b| argmax((0..m).map(|a| prob(a, b)))).collect();
    (0..m)
        .filter_map(|a| {
            let b = argmax((0..n).map(|b| prob(a, b)));
            (col_best[b] == a && prob(a, b) > p.fine_threshold).then(|| (a, b, prob(a, b)))
        })
        .collect()
}

fn residual(pose: &Pose, q: &Point3<f32>, p: &Point3<f32>) -> f64 {
    (pose * q.cast::<f64>() - p.cast::<f64>()).norm()
}

/// The whole post-processing of one proposal.
pub fn postprocess(
    out: &MatchOutputs,
    crop: &Side,
    model: &Side,
    d_model: usize,
    c_fine: usize,
    p: &MatchPostParams,
) -> MatchResult {
    let threshold = |on: bool| if on { p.mask_logit } else { f32::NEG_INFINITY };
    let ci = keep_nodes(&out.inst_logit, threshold(p.use_instance_mask), p.min_nodes);
    let mj = keep_nodes(&out.overlap_logit, threshold(p.use_overlap_mask), p.min_nodes);
    let pairs = coarse_pairs(&out.crop_node_feat, &out.model_node_feat, d_model, &ci, &mj, p.num_corr);
    let mut corr = Vec::new();
    let mut owner = Vec::new();
    for (k, &(i, j)) in pairs.iter().enumerate() {
        let (pa, pb) = (patch(crop.up_1, i, p.patch_k), patch(model.up_1, j, p.patch_k));
        if pa.is_empty() || pb.is_empty() {
            continue;
        }
        let cf: Vec<&[f32]> = pa.iter().map(|&a| row(&out.crop_fine_feat, a, c_fine)).collect();
        let mf: Vec<&[f32]> = pb.iter().map(|&b| row(&out.model_fine_feat, b, c_fine)).collect();
        for (a, b, w) in point_matches(&cf, &mf, p) {
            corr.push((pa[a], pb[b], w));
            owner.push(k);
        }
    }
    let pts: Vec<Point3<f32>> = corr.iter().map(|c| crop.points_1[c.0]).collect();
    let q: Vec<Point3<f32>> = corr.iter().map(|c| model.points_1[c.1]).collect();
    let w: Vec<f32> = corr.iter().map(|c| c.2 as f32).collect();
    let inliers_of = |pose: &Pose| -> Vec<usize> {
        (0..q.len()).filter(|&i| residual(pose, &q[i], &pts[i]) < p.acceptance).collect()
    };
    let solve = |sel: &[usize]| {
        let (a, b, c): (Vec<_>, Vec<_>, Vec<_>) = sel.iter().map(|&i| (q[i], pts[i], w[i])).collect();
        weighted_procrustes(&a, &b, Some(&c))
    };
    let mut local = Vec::new();
    for k in 0..pairs.len() {
        let sel: Vec<usize> = (0..owner.len()).filter(|&i| owner[i] == k).collect();
        if sel.len() < p.min_local_corr {
            continue;
        }
        if let Some(t) = solve(&sel) {
            local.push((t, inliers_of(&t).len() as f64));
        }
    }
    let scores: Vec<f64> = local.iter().map(|l| l.1).collect();
    let hypotheses: Vec<Pose> = top_k(&scores, p.num_hypotheses)
        .into_iter()
        .map(|b| {
            let mut t = local[b].0;
            for _ in 0..p.refine_iters {
                let inl = inliers_of(&t);
                if inl.len() < 3 {
                    break;
                }
                match solve(&inl) {
                    Some(next) => t = next,
                    None => break,
                }
            }
            t
        })
        .collect();
    let inliers = hypotheses.first().map_or(0, |t| inliers_of(t).len());
    MatchResult { crop_nodes: ci, model_nodes: mj, node_pairs: pairs, corr, hypotheses, inliers }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keep_nodes_falls_back_to_the_highest() {
        assert_eq!(keep_nodes(&[1.0, -1.0, 2.0, 0.5], 0.0, 3), vec![0, 2, 3]);
        assert_eq!(keep_nodes(&[-3.0, -1.0, -2.0, -1.0], 0.0, 2), vec![1, 3]);
        assert_eq!(keep_nodes(&[-1.0], 0.0, 3), vec![0]);
    }

    #[test]
    fn sinkhorn_marginals_hold() {
        let (m, n) = (3, 4);
        let scores: Vec<f64> = (0..m * n).map(|k| ((k * 7 % 5) as f64) * 0.3).collect();
        let lp = log_sinkhorn(&scores, m, n, 1.0, 200);
        // Rows of the real points sum to 1 (in exp(log P) with the -norm shift undone by the
        // marginal: each real row carries mass 1 / (m + n) before the shift).
        for a in 0..m {
            let s: f64 = (0..=n).map(|b| lp[a * (n + 1) + b].exp()).sum();
            assert!((s - 1.0).abs() < 1e-6, "row {a}: {s}");
        }
        for b in 0..n {
            let s: f64 = (0..=m).map(|a| lp[a * (n + 1) + b].exp()).sum();
            assert!((s - 1.0).abs() < 1e-6, "col {b}: {s}");
        }
    }

    #[test]
    fn identical_features_match_one_to_one() {
        let p = MatchPostParams {
            alpha: 1.0,
            mask_logit: 0.0,
            min_nodes: 3,
            num_corr: 32,
            patch_k: 16,
            sinkhorn_iters: 100,
            fine_threshold: 0.05,
            min_local_corr: 3,
            acceptance: 0.05,
            refine_iters: 5,
            num_hypotheses: 3,
            use_instance_mask: true,
            use_overlap_mask: true,
        };
        let f: Vec<Vec<f32>> =
            (0..5).map(|i| (0..8).map(|c| if c == i { 4.0 } else { 0.0 }).collect()).collect();
        let rows: Vec<&[f32]> = f.iter().map(|r| r.as_slice()).collect();
        let mut shuffled = rows.clone();
        shuffled.reverse();
        let m = point_matches(&rows, &shuffled, &p);
        assert_eq!(
            m.iter().map(|x| (x.0, x.1)).collect::<Vec<_>>(),
            vec![(0, 4), (1, 3), (2, 2), (3, 1), (4, 0)]
        );
    }
}
