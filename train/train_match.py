"""Trains the dual-masking matching network on the crops of `focusreg train-data --match`
(one proposal crop per step); resumes from WORK/last.pt, logs WORK/training_curve.csv with the
loss parts and, every val_every steps, the validation registration errors of the reference
post-processing (postprocess_match.py).

    python train/train_match.py --data DATA/match --work DATA/match-run [--steps N] [--threads 1]
        [--device auto] [--minutes M]

Losses (weights in config.MATCH["train"]["loss_weights"]):
- circle loss on the node features of the crop's instance nodes i and the model nodes j:
  positives |T m_j - c_i| < node_pos_radius, negatives |T m_j - c_i| > node_neg_radius;
- OT negative log-likelihood on up to ot_num_pairs node pairs (for every crop node with a
  positive, its closest one; a random subset), patches = the first patch_k level-1 points whose
  parent is the node, GT point matches = mutual nearest under T within point_pos_radius with the
  crop point on the instance; unmatched valid points go to the dustbins;
- BCE + Dice of the instance mask (target crop_inst_2) and of the overlap mask (target: a model
  node is visible if an instance crop level-1 point lies within overlap_radius of T m_j).
"""
import argparse
import csv
import math
import os
import random
import time

import numpy as np
import torch
import torch.nn.functional as F

import config
from data import load_branch, load_optional, sample_dirs
from matchnet import OUTPUTS, MatchNet, net_config
from postprocess_match import pose_errors, run as postprocess_run
from train import circle_loss, out_of_time, pick_device, resume, save_checkpoint, to_device, train_step


def pairwise(a, b):
    return np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)


def build_targets(s, tg, k):
    """Targets that do not depend on the network, computed once per sample (numpy)."""
    T = s["gt_pose"].numpy().astype(np.float64)
    R, t = T[:3, :3], T[:3, 3]
    c2 = s["crop"]["points_2"].numpy().astype(np.float64)
    m2 = s["model"]["points_2"].numpy().astype(np.float64) @ R.T + t
    c1 = s["crop"]["points_1"].numpy().astype(np.float64)
    m1 = s["model"]["points_1"].numpy().astype(np.float64) @ R.T + t
    inst2 = s["crop_inst_2"].numpy() > 0.5
    inst1 = s["crop_inst_1"].numpy() > 0.5
    d = pairwise(c2, m2)
    # Only instance nodes take part: the crop's other nodes are often other copies of the part,
    # whose poses the sample does not hold. As negatives they would ask for different features
    # on identical geometry; which copy is the instance is the instance mask's job, and coarse
    # matching only sees masked nodes.
    pos = inst2[:, None] & (d < tg["node_pos_radius"])
    neg = inst2[:, None] & (d > tg["node_neg_radius"])
    # Overlap target: model node visible in the crop.
    if inst1.any():
        overlap = (pairwise(m2, c1[inst1]) < tg["overlap_radius"]).any(1)
    else:
        overlap = np.zeros(len(m2), dtype=bool)
    # Candidate node pairs for the OT loss: each crop node with a positive and its closest positive.
    cup, mup = s["crop_up_1"].numpy(), s["model_up_1"].numpy()
    n1, nm1 = len(c1), len(m1)
    rows, cols, gts = [], [], []
    for i in np.nonzero(pos.any(1))[0]:
        j = int(np.argmin(np.where(pos[i], d[i], np.inf)))
        pa = np.nonzero(cup == i)[0][:k]
        pb = np.nonzero(mup == j)[0][:k]
        if len(pa) == 0 or len(pb) == 0:
            continue
        dd = pairwise(c1[pa], m1[pb])
        gt = np.zeros((k + 1, k + 1), dtype=bool)
        rb = np.argmin(dd, 1)
        cb = np.argmin(dd, 0)
        for a in range(len(pa)):
            b = rb[a]
            if inst1[pa[a]] and cb[b] == a and dd[a, b] < tg["point_pos_radius"]:
                gt[a, b] = True
        gt[:len(pa), k] = ~gt[:len(pa), :len(pb)].any(1)
        gt[k, :len(pb)] = ~gt[:len(pa), :len(pb)].any(0)
        rows.append(np.concatenate([pa, np.full(k - len(pa), n1)]))
        cols.append(np.concatenate([pb, np.full(k - len(pb), nm1)]))
        gts.append(gt)
    s["pos"] = torch.from_numpy(pos)
    s["neg"] = torch.from_numpy(neg)
    s["overlap"] = torch.from_numpy(overlap.astype(np.float32))
    s["ot_rows"] = torch.from_numpy(np.array(rows, dtype=np.int64).reshape(-1, k))
    s["ot_cols"] = torch.from_numpy(np.array(cols, dtype=np.int64).reshape(-1, k))
    s["ot_gt"] = torch.from_numpy(np.array(gts, dtype=bool).reshape(-1, k + 1, k + 1))
    return s


def radius_neighbors(q, s, radius, width):
    """src/learned/inputs.rs's radius_neighbors in torch: up to `width` points of s within
    `radius` of each query, nearest first, padded with len(s)."""
    d = torch.cdist(q, s)
    d = d.masked_fill(d > radius, math.inf)
    k = min(width, s.shape[0])
    vals, idx = d.sort(1)
    idx, vals = idx[:, :k], vals[:, :k]
    idx = idx.masked_fill(torch.isinf(vals), s.shape[0])
    if k < width:
        idx = torch.cat([idx, torch.full((q.shape[0], width - k), s.shape[0], dtype=idx.dtype)], 1)
    return idx


def visible_model(s, radius=0.1):
    """Experiment (--visible-model, BENCHMARKS.md section 34): the model side's levels 0 and 1
    cut to the points that the crop's instance shows under the true pose (within `radius` of an
    instance level-1 crop point), their neighbourhoods rebuilt. The level-2 nodes and their
    graph stay, and the center embedding keeps the whole model's center. Only training can do
    this, since the pose is the answer: it asks whether matching fails because the model's
    neighbourhoods hold surface that the scan cannot see. False when too little is visible."""
    cfg = net_config()
    T = s["gt_pose"].to(torch.float32)
    m = s["model"]
    inst = s["crop"]["points_1"][s["crop_inst_1"] > 0.5]
    if inst.shape[0] == 0:
        return False
    seen = [torch.cdist(m[f"points_{l}"] @ T[:3, :3].T + T[:3, 3], inst).min(1).values < radius for l in (0, 1)]
    if seen[0].sum() < 4 or seen[1].sum() < 2:
        return False
    p0, p1, p2 = m["points_0"][seen[0]], m["points_1"][seen[1]], m["points_2"]
    r = [cfg["conv_radius"] * cfg["voxel_l0"] * 2**level for level in range(3)]
    m.update(points_0=p0, points_1=p1, center=m["points_0"].mean(0, keepdim=True),
             neighbors_0=radius_neighbors(p0, p0, r[0], cfg["neighbor_limits"][0]),
             neighbors_1=radius_neighbors(p1, p1, r[1], cfg["neighbor_limits"][1]),
             pool_1=radius_neighbors(p1, p0, r[0], cfg["pool_limits"][0]),
             pool_2=radius_neighbors(p2, p1, r[1], cfg["pool_limits"][1]))
    s["model_up_1"] = torch.cdist(p1, p2).argmin(1)
    return True


def load_match_sample(d, targets=True, visible=False):
    """One crop with its targets; None where `visible` (the experiment) finds too little seen."""
    s = {"dir": d, "crop": load_branch(d, "crop", True), "model": load_branch(d, "model", True)}
    load_optional(s, d, ("crop_up_1", "model_up_1", "crop_inst_1", "crop_inst_2", "gt_pose"))
    if os.path.exists(os.path.join(d, "model_center.npy")):
        # The model's center in the model side's frame: a view's points have another mean.
        s["model"]["center"] = torch.from_numpy(np.load(os.path.join(d, "model_center.npy")))
    if visible and not visible_model(s):
        return None
    if targets and "gt_pose" in s:
        build_targets(s, config.MATCH["targets"], config.MATCH["post"]["patch_k"])
    return s


def log_optimal_transport(scores, row_masks, col_masks, alpha, iters):
    """GeoTransformer's LearnableLogOptimalTransport: scores [B, M, N], masks [B, M] / [B, N]
    (True = valid) -> log assignment [B, M + 1, N + 1] with the dustbins last."""
    b, m, n = scores.shape
    pad_r = torch.zeros(b, m + 1, dtype=torch.bool, device=scores.device)
    pad_r[:, :m] = ~row_masks
    pad_c = torch.zeros(b, n + 1, dtype=torch.bool, device=scores.device)
    pad_c[:, :n] = ~col_masks
    z = torch.cat([torch.cat([scores, alpha.expand(b, m, 1)], -1), alpha.expand(b, 1, n + 1)], 1)
    z = z.masked_fill(pad_r.unsqueeze(2) | pad_c.unsqueeze(1), -1e12)
    nr = row_masks.float().sum(1)
    nc = col_masks.float().sum(1)
    norm = -torch.log(nr + nc)
    log_mu = torch.cat([norm.unsqueeze(1).expand(b, m), (torch.log(nc) + norm).unsqueeze(1)], 1)
    log_mu = log_mu.masked_fill(pad_r, -math.inf)
    log_nu = torch.cat([norm.unsqueeze(1).expand(b, n), (torch.log(nr) + norm).unsqueeze(1)], 1)
    log_nu = log_nu.masked_fill(pad_c, -math.inf)
    u = torch.zeros_like(log_mu)
    v = torch.zeros_like(log_nu)
    for _ in range(iters):
        u = log_mu - torch.logsumexp(z + v.unsqueeze(1), 2)
        v = log_nu - torch.logsumexp(z + u.unsqueeze(2), 1)
    return z + u.unsqueeze(2) + v.unsqueeze(1) - norm.view(b, 1, 1)


def dice_loss(logit, target, eps=1e-6):
    p = torch.sigmoid(logit)
    return 1.0 - (2.0 * (p * target).sum() + eps) / (p.sum() + target.sum() + eps)


def losses(net, s, tr):
    inst, overlap, fx, fy, cf, mf = net.forward_sample(s)
    dist = torch.sqrt(torch.clamp(2.0 - 2.0 * fx @ fy.T, min=1e-8))
    circ = circle_loss(s["pos"], s["neg"], dist, tr["circle"])
    n_pairs = s["ot_rows"].shape[0]
    if n_pairs > 0:
        sel = torch.randperm(n_pairs, device=s["ot_rows"].device)[:config.MATCH["targets"]["ot_num_pairs"]]
        rows, cols, gt = s["ot_rows"][sel], s["ot_cols"][sel], s["ot_gt"][sel]
        a = torch.cat([cf, torch.zeros_like(cf[:1])], 0)[rows]  # [B, K, c]
        b = torch.cat([mf, torch.zeros_like(mf[:1])], 0)[cols]
        scores = a @ b.transpose(1, 2) / math.sqrt(cf.shape[1])
        logp = log_optimal_transport(scores, rows < cf.shape[0], cols < mf.shape[0], net.alpha,
                                     config.MATCH["post"]["sinkhorn_iters"])
        ot = -logp[gt].mean()
    else:
        ot = fx.sum() * 0.0
    t_inst = s["crop_inst_2"].float()
    parts = {
        "circle": circ,
        "ot": ot,
        "inst_bce": F.binary_cross_entropy_with_logits(inst, t_inst),
        "inst_dice": dice_loss(inst, t_inst),
        "overlap_bce": F.binary_cross_entropy_with_logits(overlap, s["overlap"]),
        "overlap_dice": dice_loss(overlap, s["overlap"]),
    }
    w = tr["loss_weights"]
    total = sum(w[k] * v for k, v in parts.items())
    return total, {k: v.item() for k, v in parts.items()}


@torch.no_grad()
def validate(net, samples):
    """Mean RE (deg), mean TE (diameters), registration recall, mean instance / overlap mask accuracy."""
    net.eval()
    tr, p = config.MATCH["train"], config.MATCH["post"]
    re, te, ok, acc_i, acc_o = [], [], [], [], []
    for s in samples:
        out = dict(zip(OUTPUTS, net.forward_sample(s)))
        r = postprocess_run(out, s, net.alpha.item(), p)
        a, b = pose_errors(r["pose"], s["gt_pose"].cpu().numpy().astype(np.float64))
        re.append(a)
        te.append(b)
        ok.append(a < tr["val_rre_deg"] and b < tr["val_rte"])
        acc_i.append(((out["inst_logit"] > 0).float() == s["crop_inst_2"]).float().mean().item())
        acc_o.append(((out["overlap_logit"] > 0).float() == s["overlap"]).float().mean().item())
    net.train()
    return {"val_n": len(samples), "val_re": float(np.mean(re)), "val_re_median": float(np.median(re)),
            "val_te": float(np.mean(te)), "val_rr": float(np.mean(ok)), "val_inst_acc": float(np.mean(acc_i)),
            "val_overlap_acc": float(np.mean(acc_o))}


PARTS = ["circle", "ot", "inst_bce", "inst_dice", "overlap_bce", "overlap_dice"]
VAL = ["val_n", "val_re", "val_re_median", "val_te", "val_rr", "val_inst_acc", "val_overlap_acc"]
FIELDS = ["step", "lr", "loss"] + PARTS + ["alpha"] + VAL + ["seconds"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True, help="folder with train/ and val/ sample folders")
    ap.add_argument("--work", required=True, help="checkpoints and training curve")
    ap.add_argument("--steps", type=int, default=config.MATCH["train"]["steps"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--limit", type=int, default=None, help="use only the first N training samples")
    ap.add_argument("--device", default="auto", help="cpu, cuda or auto (cuda where available)")
    ap.add_argument("--minutes", type=float, default=None, help="stop (with a checkpoint) after this long")
    ap.add_argument("--init", default=None,
                    help="a checkpoint whose weights start a new run (no last.pt in --work yet): a fine-tune")
    ap.add_argument("--visible-model", action="store_true",
                    help="experiment: the model side cut to what the scan shows (see visible_model)")
    a = ap.parse_args()
    device = pick_device(a.device)
    torch.set_num_threads(a.threads)
    tr = config.MATCH["train"]
    cfg = net_config()
    os.makedirs(a.work, exist_ok=True)
    random.seed(tr["seed"])
    torch.manual_seed(tr["seed"])
    train_root, val_root = os.path.join(a.data, "train"), os.path.join(a.data, "val")
    train, val = [], []
    net = MatchNet(cfg).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=tr["lr"], weight_decay=tr["weight_decay"])
    ckpt_path = os.path.join(a.work, "last.pt")
    if a.init and not os.path.exists(ckpt_path):
        net.load_state_dict(torch.load(a.init, weights_only=False, map_location="cpu")["net"])
        print(f"weights from {a.init}; a new schedule from step 0")
    step, order = resume(ckpt_path, net, opt)
    curve = os.path.join(a.work, "training_curve.csv")
    if not os.path.exists(curve):
        with open(curve, "w", newline="") as f:
            csv.writer(f).writerow(FIELDS)
    acc = {}
    skipped = set()  # samples the experiment left out
    t0 = time.time()
    net.train()
    while step < a.steps and not out_of_time(t0, a.minutes):
        if not order or not train:
            # Data may still be being built: pick up samples written since the last epoch (and
            # after a resume, whose restored order indexes samples not loaded yet).
            while True:
                have = {x["dir"] for x in train}
                dirs = sample_dirs(train_root) if os.path.isdir(train_root) else []
                fresh = [d for d in dirs[:a.limit] if d not in have and d not in skipped]
                loaded = [load_match_sample(d, visible=a.visible_model) for d in fresh]
                train.extend(to_device(x, device) for x in loaded if x is not None)
                skipped.update(d for d, x in zip(fresh, loaded) if x is None)
                if fresh:
                    print(f"{len(train)} training samples", flush=True)
                if train:
                    break
                if out_of_time(t0, a.minutes):
                    raise SystemExit("no training samples appeared before the time was up")
                print("no training samples yet; waiting", flush=True)
                time.sleep(30)
            order = [i for i in order if i < len(train)]
            if not order:
                order = list(range(len(train)))
                random.shuffle(order)
        s = train[order.pop()]
        lr = train_step(net, opt, losses, s, tr, step, acc)
        step += 1
        vals = {}
        if step % tr["val_every"] == 0 or step == a.steps:
            if len(val) < tr["val_max"] and os.path.isdir(val_root):
                have = {x["dir"] for x in val}
                loaded = (load_match_sample(d, visible=a.visible_model)
                          for d in sample_dirs(val_root)[:tr["val_max"]] if d not in have and d not in skipped)
                val.extend(to_device(x, device) for x in loaded if x is not None)
            if val:
                vals = validate(net, val)
                print(f"step {step}: val ({vals['val_n']}) RE mean {vals['val_re']:.1f} median "
                      f"{vals['val_re_median']:.1f} deg, TE {vals['val_te']:.3f}, recall {vals['val_rr']:.3f}, "
                      f"mask acc inst {vals['val_inst_acc']:.3f} overlap {vals['val_overlap_acc']:.3f}", flush=True)
        if step % tr["log_every"] == 0 or vals:
            row = {k: float(np.mean(v)) for k, v in acc.items()}
            with open(curve, "a", newline="") as f:
                csv.writer(f).writerow([step, f"{lr:.6g}"] + [f"{row[k]:.5f}" for k in ["loss"] + PARTS] +
                                       [f"{net.alpha.item():.5f}"] +
                                       [("" if k not in vals else f"{vals[k]:.4f}") for k in VAL] +
                                       [f"{time.time() - t0:.1f}"])
            print(f"step {step} loss {row['loss']:.4f} " + " ".join(f"{k} {row[k]:.3f}" for k in PARTS) +
                  f" alpha {net.alpha.item():.3f} ({time.time() - t0:.0f} s)", flush=True)
            acc = {}
        if step % tr["ckpt_every"] == 0 or step == a.steps:
            save_checkpoint(ckpt_path, net, opt, step, cfg, order)
    if step < a.steps:
        print(f"stopped at step {step} after {a.minutes} minutes; re-run to continue", flush=True)
        save_checkpoint(ckpt_path, net, opt, step, cfg, order)


if __name__ == "__main__":
    main()
