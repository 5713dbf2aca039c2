"""Experiment, not part of the shipped network: would offsets predicted per level-1 point
(0.1 D grid) instead of per superpoint (0.2 D) give more precise centers? The trained focusing
network is frozen; a new head on [level-1 encoder feature, the nearest superpoint's final
feature, the point's position relative to it] learns level-1 offsets (target: the nearest
superpoint's GT center; objectness: the nearest superpoint's). Prints validation center
recall / precision at 0.05, 0.125 and 0.5 diameters for the shipped node head and for the
level-1 head under a few DBSCAN settings. Result: BENCHMARKS.md section 11.

    python train/exp_level1_offsets.py --data DATA/samples --work DATA/run [--steps 4000]
"""
import argparse
import os
import random
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

import config
from data import load_all
from focusnet import FocusNet
from postprocess import centers_from, recall_precision, visible_centers

ap = argparse.ArgumentParser()
ap.add_argument("--data", required=True, help="folder with train/ and val/ sample folders")
ap.add_argument("--work", required=True, help="folder with the trained network's last.pt")
ap.add_argument("--steps", type=int, default=4000)
ap.add_argument("--threads", type=int, default=2)
a = ap.parse_args()
torch.set_num_threads(a.threads)
cfg = config.net_config()
net = FocusNet(cfg)
net.load_state_dict(torch.load(os.path.join(a.work, "last.pt"), weights_only=False)["net"])
net.eval()
for p in net.parameters():
    p.requires_grad_(False)

class Head(nn.Module):
    def __init__(self, w1=64, d=64):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(w1 + d + 3, 128), nn.LayerNorm(128), nn.ReLU(),
                                 nn.Linear(128, 64), nn.LayerNorm(64), nn.ReLU(), nn.Linear(64, 3))
    def forward(self, f1, fup, rel):
        return self.mlp(torch.cat([F.normalize(f1, dim=-1), fup, rel], -1))

def forward(s):
    b = s["scene"]
    with torch.no_grad():
        layers, _ = net.model_branch(s["model"])
        obj, off, f = net.scene_branch(b, layers)
        f1, _ = net.encoder.levels(b["points_0"], b["points_1"], b["points_2"], b["neighbors_0"], b["neighbors_1"],
                                   b["neighbors_2"], b["pool_1"], b["pool_2"])
        p1, p2 = b["points_1"], b["points_2"]
        near = torch.cdist(p1, p2).argmin(1)
    # The level-1 point's position relative to its superpoint, in superpoint voxels.
    rel = (p1 - p2[near]) / (cfg["voxel_l0"] * 4)
    return obj, off, f1, f[near], near, rel

torch.manual_seed(1)
head = Head()
opt = torch.optim.Adam(head.parameters(), lr=1e-3)
train = load_all(os.path.join(a.data, "train"))
val = load_all(os.path.join(a.data, "val"))
random.seed(1)
steps = a.steps
t0 = time.time()
for step in range(steps):
    s = train[random.randrange(len(train))]
    obj, off, f1, fup, near, rel = forward(s)
    inst = s["node_instance"] >= 0
    m = inst[near]
    if not m.any():
        continue
    p1 = s["scene"]["points_1"]; p2 = s["scene"]["points_2"]
    tgt_center = (p2 + s["node_offset"])[near]
    gt = (tgt_center - p1)[m]
    pr = head(f1, fup, rel)[m]
    loss = 5 * (pr - gt).abs().sum(-1).mean() - (F.normalize(pr, dim=-1) * F.normalize(gt, dim=-1)).sum(-1).mean()
    for g in opt.param_groups:
        g["lr"] = 1e-3 * 0.8 ** (step / 1000)
    opt.zero_grad(); loss.backward(); opt.step()
    if step % 250 == 0:
        print(f"step {step} loss {loss.item():.4f} l1 {(pr - gt).abs().sum(-1).mean().item():.4f} ({time.time()-t0:.0f} s)", flush=True)

outs = []
head.eval()
with torch.no_grad():
    for s in val:
        obj, off, f1, fup, near, rel = forward(s)
        o1 = head(f1, fup, rel)
        outs.append((s["scene"]["points_2"].numpy(), obj.numpy(), off.numpy(), s["scene"]["points_1"].numpy(),
                     o1.numpy(), near.numpy(), visible_centers(s)))
def score(fn):
    found = [(*fn(o), o[-1]) for o in outs]
    return "  ".join("R/P@{} {:.3f}/{:.3f}".format(r, *recall_precision(found, r)) for r in (0.05, 0.125, 0.5))
print("node head (shipped post-processing):", score(lambda o: centers_from(o[0], o[1], o[2], cfg)))
for eps in (0.04, 0.06, 0.08):
    for ms in (4, 8, 16):
        def fn(o, eps=eps, ms=ms):
            # Level-1 points vote like superpoints, with their superpoint's objectness.
            nodes, obj, off, p1, o1, near, gt = o
            return centers_from(p1, obj[near], o1, dict(cfg, dbscan_eps=eps, dbscan_min_samples=ms))
        print(f"level-1 head eps {eps} min {ms}:", score(fn), flush=True)
