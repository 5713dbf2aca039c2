"""Reference post-processing of the matching network (numpy only, deterministic), to be mirrored
by the Rust port and compared with it by the parity test. Every constant is in config.MATCH["post"]
(`p` below) except alpha, which is learned (config.json "matching.alpha").

All arithmetic is float64 on the float32 network outputs. Index order decides every tie: a
lower index wins (stable sorts, first argmax).

1. Masks: crop nodes with inst_logit > mask_logit, model nodes with overlap_logit > mask_logit;
   a side with fewer than min_nodes survivors keeps its min_nodes highest logits instead (all
   nodes if it has fewer). Kept nodes are in increasing index order.
2. Coarse matching among the kept nodes: S = exp(-(2 - 2 <f_i, f_j>)) (unit features), dual
   normalisation S / row_sum * S / col_sum, the num_corr highest entries (ties: lower flat index
   of the kept-crop x kept-model matrix, row-major).
3. Per node pair, in that order: patches = the first patch_k level-1 points (by index) whose
   parent is the node; scores = <crop_fine, model_fine> / sqrt(c_fine); log-domain Sinkhorn with
   a dustbin row and column of score alpha (GeoTransformer's LearnableLogOptimalTransport,
   sinkhorn_iters iterations), dustbins dropped, P = exp(log P). A point pair (a, b) is a
   correspondence if b is the first argmax of row a and a the first argmax of column b
   (mutual top-1, fine_topk = 1) and P[a, b] > fine_threshold; weight = P[a, b]. Order: by node
   pair, then by crop patch row.
4. Local-to-global: every node pair with >= min_local_corr correspondences gives a local pose by
   weighted Procrustes on its own correspondences; its score = number of ALL correspondences with
   residual |T q - p| < acceptance. Hypotheses: the num_hypotheses best scores (ties: lower pair
   index), each refined refine_iters times by weighted Procrustes on all correspondences with
   residual < acceptance under the current pose (a refinement step with fewer than 3 inliers
   keeps the current pose and stops). The pose is the refined best hypothesis; its inlier count
   is the number of correspondences with residual < acceptance under it.
   No node pair with enough correspondences: pose = identity, inliers = 0, no hypotheses.

Weighted Procrustes (model q -> crop p): w = w / (sum w + procrustes_eps), centroids
cq = sum w q / sum w, cp likewise, H = sum w (q - cq)(p - cp)^T, H = U S V^T,
R = V diag(1, 1, s) U^T with s = 1 if det(V U^T) >= 0 else -1, t = cp - R cq.
"""
import math

import numpy as np


def logsumexp(x, axis):
    m = np.max(x, axis=axis, keepdims=True)
    return (m + np.log(np.sum(np.exp(x - m), axis=axis, keepdims=True))).squeeze(axis)


def log_sinkhorn(scores, alpha, iters):
    """scores [M, N] (M, N >= 1) -> log assignment [M + 1, N + 1] with the dustbins last."""
    m, n = scores.shape
    z = np.full((m + 1, n + 1), float(alpha))
    z[:m, :n] = scores
    norm = -math.log(m + n)
    log_mu = np.full(m + 1, norm)
    log_mu[m] = math.log(n) + norm
    log_nu = np.full(n + 1, norm)
    log_nu[n] = math.log(m) + norm
    u = np.zeros(m + 1)
    v = np.zeros(n + 1)
    for _ in range(iters):
        u = log_mu - logsumexp(z + v[None, :], 1)
        v = log_nu - logsumexp(z + u[:, None], 0)
    return z + u[:, None] + v[None, :] - norm


def keep_nodes(logit, thr, min_nodes):
    idx = np.nonzero(logit > thr)[0]
    if len(idx) < min_nodes:
        idx = np.sort(np.argsort(-logit, kind="stable")[:min_nodes])
    return idx


def coarse_pairs(crop_feat, model_feat, ci, mj, num_corr):
    """Node pairs [(crop node, model node)] among the kept nodes, best first."""
    fc = crop_feat[ci].astype(np.float64)
    fm = model_feat[mj].astype(np.float64)
    s = np.exp(-(2.0 - 2.0 * fc @ fm.T))
    s = (s / s.sum(1, keepdims=True)) * (s / s.sum(0, keepdims=True))
    order = np.argsort(-s.ravel(), kind="stable")[:num_corr]
    return [(int(ci[k // len(mj)]), int(mj[k % len(mj)])) for k in order]


def patch(up_1, node, k):
    return np.nonzero(up_1 == node)[0][:k]


def point_matches(cf, mf, alpha, p):
    """Mutual top-1 correspondences of one patch pair: list of (row, col, P)."""
    scores = cf.astype(np.float64) @ mf.astype(np.float64).T / math.sqrt(cf.shape[1])
    prob = np.exp(log_sinkhorn(scores, alpha, p["sinkhorn_iters"])[:-1, :-1])
    row_best = np.argmax(prob, 1)
    col_best = np.argmax(prob, 0)
    out = []
    for a in range(prob.shape[0]):
        b = int(row_best[a])
        if col_best[b] == a and prob[a, b] > p["fine_threshold"]:
            out.append((a, b, float(prob[a, b])))
    return out


def weighted_procrustes(q, pts, w, eps):
    """Rigid T (4 x 4) minimising sum w |R q + t - pts|^2 (model q -> crop pts)."""
    w = w / (w.sum() + eps)
    ws = w.sum()
    cq = (w[:, None] * q).sum(0) / ws
    cp = (w[:, None] * pts).sum(0) / ws
    h = (q - cq).T @ (w[:, None] * (pts - cp))
    u, _, vt = np.linalg.svd(h)
    v = vt.T
    d = np.eye(3)
    d[2, 2] = 1.0 if np.linalg.det(v @ u.T) >= 0 else -1.0
    r = v @ d @ u.T
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = cp - r @ cq
    return t


def residuals(t, q, pts):
    return np.linalg.norm(q @ t[:3, :3].T + t[:3, 3] - pts, axis=1)


def refine(t, q, pts, w, p):
    for _ in range(p["refine_iters"]):
        inl = residuals(t, q, pts) < p["acceptance"]
        if inl.sum() < 3:
            break
        t = weighted_procrustes(q[inl], pts[inl], w[inl], p["procrustes_eps"])
    return t


def postprocess(out, crop_points_1, model_points_1, crop_up_1, model_up_1, alpha, p):
    """out: the six network outputs (dict of numpy arrays by name). Returns a dict: pose [4, 4]
    (model -> crop), corr [k, 3] (crop L1 index, model L1 index, weight), inliers (int),
    hyps [h, 4, 4], node_pairs [n, 2], crop_nodes / model_nodes (kept by the masks)."""
    ci = keep_nodes(out["inst_logit"], p["mask_logit"], p["min_nodes"])
    mj = keep_nodes(out["overlap_logit"], p["mask_logit"], p["min_nodes"])
    pairs = coarse_pairs(out["crop_node_feat"], out["model_node_feat"], ci, mj, p["num_corr"])
    corr, owner = [], []
    for k, (i, j) in enumerate(pairs):
        pa, pb = patch(crop_up_1, i, p["patch_k"]), patch(model_up_1, j, p["patch_k"])
        if len(pa) == 0 or len(pb) == 0:
            continue
        for a, b, w in point_matches(out["crop_fine_feat"][pa], out["model_fine_feat"][pb], alpha, p):
            corr.append((int(pa[a]), int(pb[b]), w))
            owner.append(k)
    corr_arr = np.array(corr, dtype=np.float64).reshape(-1, 3)
    owner = np.array(owner, dtype=np.int64)
    ia, ib = corr_arr[:, 0].astype(np.int64), corr_arr[:, 1].astype(np.int64)
    pts = crop_points_1.astype(np.float64)[ia]
    q = model_points_1.astype(np.float64)[ib]
    w = corr_arr[:, 2]
    local, scores = [], []
    for k in range(len(pairs)):
        sel = owner == k
        if sel.sum() < p["min_local_corr"]:
            continue
        t = weighted_procrustes(q[sel], pts[sel], w[sel], p["procrustes_eps"])
        local.append(t)
        scores.append(int((residuals(t, q, pts) < p["acceptance"]).sum()))
    result = {"corr": corr_arr, "node_pairs": np.array(pairs, dtype=np.int64).reshape(-1, 2), "crop_nodes": ci,
              "model_nodes": mj}
    if not local:
        result.update(pose=np.eye(4), inliers=0, hyps=np.zeros((0, 4, 4)))
        return result
    best = np.argsort(-np.array(scores), kind="stable")[:p["num_hypotheses"]]
    hyps = np.stack([refine(local[b], q, pts, w, p) for b in best])
    result.update(pose=hyps[0], inliers=int((residuals(hyps[0], q, pts) < p["acceptance"]).sum()), hyps=hyps)
    return result


def run(out, sample, alpha, p):
    """The whole post-processing from network outputs (numpy arrays by OUTPUTS name) and a sample's
    inputs (numpy or torch): crop_points_1, model_points_1, crop_up_1, model_up_1."""
    def arr(x):
        return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)

    return postprocess({k: arr(v) for k, v in out.items()}, arr(sample["crop"]["points_1"]),
                       arr(sample["model"]["points_1"]), arr(sample["crop_up_1"]), arr(sample["model_up_1"]),
                       float(alpha), p)


def pose_errors(est, gt):
    """Rotation error (degrees) and translation error (same units as the poses)."""
    r = est[:3, :3].T @ gt[:3, :3]
    c = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    return math.degrees(math.acos(c)), float(np.linalg.norm(est[:3, 3] - gt[:3, 3]))
