"""Inference post-processing, mirrored exactly by src/learned/focuser.rs: shift object nodes by
their offsets, DBSCAN (scikit-learn conventions, scan by index), mean per cluster, then drop
centers near a stronger one."""
import numpy as np


def dbscan(points, eps, min_samples):
    n = len(points)
    if n == 0:
        return np.zeros(0, dtype=np.int64), 0
    d2 = ((points[:, None, :] - points[None, :, :]) ** 2).sum(-1)
    nbrs = [np.nonzero(d2[i] <= eps * eps)[0] for i in range(n)]
    core = np.array([len(x) >= min_samples for x in nbrs])
    labels = -np.ones(n, dtype=np.int64)
    c = 0
    for seed in range(n):
        if labels[seed] >= 0 or not core[seed]:
            continue
        labels[seed] = c
        stack = [seed]
        while stack:
            i = stack.pop()
            for j in nbrs[i]:
                if labels[j] < 0:
                    labels[j] = c
                    if core[j]:
                        stack.append(j)
        c += 1
    return labels, c


def centers_from(nodes, objectness, offset, cfg):
    """Centers [K, 3] and scores [K] (sum of object probabilities), best first."""
    keep = objectness > cfg["objectness_logit"]
    shifted = (nodes + offset)[keep]
    prob = 1.0 / (1.0 + np.exp(-objectness[keep]))
    labels, k = dbscan(shifted, cfg["dbscan_eps"], cfg["dbscan_min_samples"])
    centers, scores = [], []
    for c in range(k):
        m = labels == c
        centers.append(shifted[m].mean(0))
        scores.append(prob[m].sum())
    order = np.argsort(-np.array(scores), kind="stable") if scores else np.zeros(0, dtype=np.int64)
    centers = np.array(centers, dtype=np.float32).reshape(-1, 3)[order]
    scores = np.array(scores, dtype=np.float32)[order]
    # A center closer than center_suppression to a stronger one is a second cluster on one part.
    kept = []
    for i in range(len(centers)):
        if all(np.linalg.norm(centers[i] - centers[j]) >= cfg.get("center_suppression", 0.0) for j in kept):
            kept.append(i)
    return centers[kept], scores[kept]


def center_scores(pred, scores, gt, radius):
    """One-to-one matching by decreasing score; a hit lies within `radius`. Returns (tp, n_pred, n_gt)."""
    used = np.zeros(len(gt), dtype=bool)
    tp = 0
    for p in pred:
        if len(gt) == 0:
            break
        d = np.linalg.norm(gt - p, axis=1)
        d[used] = np.inf
        j = int(np.argmin(d))
        if d[j] <= radius:
            used[j] = True
            tp += 1
    return tp, len(pred), len(gt)


def visible_centers(sample):
    """GT centers of the instances that own at least 3 superpoints (visible enough to be found):
    the targets of every validation figure."""
    inst = sample["node_instance"].cpu().numpy()
    counts = np.bincount(inst[inst >= 0], minlength=len(sample["centers"]))
    return sample["centers"].cpu().numpy()[counts >= 3]


def recall_precision(cases, radius):
    """Center recall and precision over (pred, scores, gt) cases, pooled over the set."""
    tp = npred = ngt = 0
    for pred, scores, gt in cases:
        a, b, c = center_scores(pred, scores, gt, radius)
        tp, npred, ngt = tp + a, npred + b, ngt + c
    return tp / max(ngt, 1), tp / max(npred, 1)
