"""Trains the focusing network on samples from `focusreg train-data`; resumes from its last
checkpoint, logs a training curve (CSV) and validation center recall / precision.

    python train/train.py --data DATA/samples --work DATA/run [--steps N] [--device auto] [--minutes M]
"""
import argparse
import csv
import os
import random
import time

import numpy as np
import torch
import torch.nn.functional as F

import config
from data import load_all, load_sample, sample_dirs
from focusnet import FocusNet
from postprocess import centers_from, recall_precision, visible_centers


def circle_loss(pos, neg, dist, c):
    ls = c["log_scale"]
    pos_w = torch.clamp(dist - 1e5 * (~pos).float() - c["pos_optimal"], min=0).detach()
    neg_w = torch.clamp(c["neg_optimal"] - (dist + 1e5 * (~neg).float()), min=0).detach()
    lp_r = torch.logsumexp(ls * (dist - c["pos_margin"]) * pos_w, dim=-1)
    lp_c = torch.logsumexp(ls * (dist - c["pos_margin"]) * pos_w, dim=-2)
    ln_r = torch.logsumexp(ls * (c["neg_margin"] - dist) * neg_w, dim=-1)
    ln_c = torch.logsumexp(ls * (c["neg_margin"] - dist) * neg_w, dim=-2)
    rows = (pos.sum(-1) > 0) & (neg.sum(-1) > 0)
    cols = (pos.sum(-2) > 0) & (neg.sum(-2) > 0)
    if rows.sum() == 0 or cols.sum() == 0:
        return dist.sum() * 0.0
    return 0.5 * (F.softplus(lp_r + ln_r)[rows].mean() + F.softplus(lp_c + ln_c)[cols].mean()) / ls


def losses(net, s, tcfg):
    model_layers, model_final = net.model_branch(s["model"])
    objectness, offset, scene_f = net.scene_branch(s["scene"], model_layers)
    inst = s["node_instance"] >= 0
    bce = F.binary_cross_entropy_with_logits(objectness, inst.float())
    if inst.any():
        gt = s["node_offset"][inst]
        pr = offset[inst]
        l1 = (pr - gt).abs().sum(-1).mean()
        direction = -(F.normalize(pr, dim=-1) * F.normalize(gt, dim=-1)).sum(-1).mean()
    else:
        l1 = direction = offset.sum() * 0.0
    dist = torch.sqrt(torch.clamp(2.0 - 2.0 * scene_f @ model_final.T, min=1e-8))
    circ = circle_loss(s["pairs"] == 1, s["pairs"] == -1, dist, tcfg["circle"])
    w = tcfg["loss_weights"]
    total = w["circle"] * circ + w["offset_l1"] * l1 + w["offset_dir"] * direction + w["objectness"] * bce
    return total, {"circle": circ.item(), "offset_l1": l1.item(), "offset_dir": direction.item(), "objectness": bce.item()}


def pick_device(name):
    """`auto` is the GPU where torch sees one (an accelerator machine), else the CPU."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    return torch.device(name)


def to_device(s, device):
    """A sample (nested dicts of tensors) with every tensor on `device`, the rest as it is."""
    if isinstance(s, dict):
        return {k: to_device(v, device) for k, v in s.items()}
    return s.to(device) if torch.is_tensor(s) else s


def out_of_time(t0, minutes):
    """Whether a run given `minutes` (None: no limit) that began at t0 should stop: a device
    call has a hard wall-clock limit, and a run stopped between steps keeps its checkpoint."""
    return minutes is not None and time.time() - t0 > 60.0 * minutes


def resume(path, net, opt):
    """Loads the checkpoint at `path` into `net` and `opt` (weights, optimiser, both RNGs) and
    returns its step and the rest of the epoch's sample order; (0, []) when there is none.
    Restoring the RNGs and the order makes a run done in pieces draw the same samples as one
    done at once (checkpoints from before the order was saved start a fresh epoch)."""
    if not os.path.exists(path):
        return 0, []
    # On the CPU: the RNG state must stay there; the weights and Adam's moments are copied onto
    # the parameters' device by the two load_state_dict calls.
    ck = torch.load(path, weights_only=False, map_location="cpu")
    net.load_state_dict(ck["net"])
    opt.load_state_dict(ck["opt"])
    random.setstate(ck["py_rng"])
    torch.set_rng_state(ck["torch_rng"])
    print(f"resumed at step {ck['step']}")
    return ck["step"], list(ck.get("order", []))


def save_checkpoint(path, net, opt, step, cfg, order):
    """Writes what `resume` reads, atomically (a killed run leaves the previous checkpoint)."""
    torch.save({"net": net.state_dict(), "opt": opt.state_dict(), "step": step, "py_rng": random.getstate(),
                "torch_rng": torch.get_rng_state(), "config": cfg, "order": list(order)}, path + ".tmp")
    os.replace(path + ".tmp", path)


def train_step(net, opt, loss_fn, s, tcfg, step, acc):
    """One Adam step on sample s at the learning rate decayed to `step`; appends the loss and its
    parts to acc. Shared by the focusing and the matching training. Returns the learning rate."""
    lr = tcfg["lr"] * tcfg["lr_decay_per_1k"] ** (step / 1000.0)
    for g in opt.param_groups:
        g["lr"] = lr
    total, parts = loss_fn(net, s, tcfg)
    opt.zero_grad()
    total.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), tcfg["grad_clip"])
    opt.step()
    for k, v in {"loss": total.item(), **parts}.items():
        acc.setdefault(k, []).append(v)
    return lr


@torch.no_grad()
def validate(net, samples, cfg):
    net.eval()
    cases = []
    for s in samples:
        layers, _ = net.model_branch(s["model"])
        obj, off, _ = net.scene_branch(s["scene"], layers)
        pred, scores = centers_from(s["scene"]["points_2"].cpu().numpy(), obj.cpu().numpy(), off.cpu().numpy(), cfg)
        cases.append((pred, scores, visible_centers(s)))
    net.train()
    return recall_precision(cases, 0.05)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True, help="folder with train/ and val/ sample folders")
    ap.add_argument("--work", required=True, help="checkpoints and training curve")
    ap.add_argument("--steps", type=int, default=config.TRAIN["steps"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--device", default="auto", help="cpu, cuda or auto (cuda where available)")
    ap.add_argument("--minutes", type=float, default=None, help="stop (with a checkpoint) after this long")
    a = ap.parse_args()
    device = pick_device(a.device)
    torch.set_num_threads(a.threads)
    tcfg = config.TRAIN
    cfg = config.net_config()
    os.makedirs(a.work, exist_ok=True)
    random.seed(tcfg["seed"])
    torch.manual_seed(tcfg["seed"])
    train = [to_device(s, device) for s in load_all(os.path.join(a.data, "train"), a.limit)]
    val = [to_device(s, device) for s in load_all(os.path.join(a.data, "val"))]
    print(f"{len(train)} training samples, {len(val)} validation samples on {device}")
    net = FocusNet(cfg).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=tcfg["lr"], weight_decay=tcfg["weight_decay"])
    ckpt_path = os.path.join(a.work, "last.pt")
    step, order = resume(ckpt_path, net, opt)
    curve = os.path.join(a.work, "training_curve.csv")
    fields = ["step", "lr", "loss", "circle", "offset_l1", "offset_dir", "objectness", "val_recall", "val_precision",
              "seconds"]
    if not os.path.exists(curve):
        with open(curve, "w", newline="") as f:
            csv.writer(f).writerow(fields)
    acc = {}
    t0 = time.time()
    net.train()
    while step < a.steps and not out_of_time(t0, a.minutes):
        if not order:
            # Data may still be being built: pick up samples written since the last epoch.
            have = {x["dir"] for x in train}
            fresh = [d for d in sample_dirs(os.path.join(a.data, "train")) if d not in have]
            if fresh and not a.limit:
                train.extend(to_device(load_sample(d), device) for d in fresh)
                print(f"{len(train)} training samples", flush=True)
            order = list(range(len(train)))
            random.shuffle(order)
        s = train[order.pop()]
        lr = train_step(net, opt, losses, s, tcfg, step, acc)
        step += 1
        val_r = val_p = ""
        if step % tcfg["val_every"] == 0 or step == a.steps:
            val_r, val_p = validate(net, val, cfg)
            print(f"step {step}: val center recall {val_r:.3f} precision {val_p:.3f}")
        if step % 50 == 0 or val_r != "":
            row = {k: float(np.mean(v)) for k, v in acc.items()}
            with open(curve, "a", newline="") as f:
                csv.writer(f).writerow([step, f"{lr:.6g}"] + [f"{row[k]:.5f}" for k in fields[2:7]] +
                                       [val_r if val_r == "" else f"{val_r:.4f}",
                                        val_p if val_p == "" else f"{val_p:.4f}", f"{time.time() - t0:.1f}"])
            print(f"step {step} loss {row['loss']:.4f} circle {row['circle']:.3f} l1 {row['offset_l1']:.3f} "
                  f"dir {row['offset_dir']:.3f} obj {row['objectness']:.3f} ({time.time() - t0:.0f} s)", flush=True)
            acc = {}
        if step % tcfg["ckpt_every"] == 0 or step == a.steps:
            save_checkpoint(ckpt_path, net, opt, step, cfg, order)
    if step < a.steps:
        print(f"stopped at step {step} after {a.minutes} minutes; re-run to continue", flush=True)
        save_checkpoint(ckpt_path, net, opt, step, cfg, order)


if __name__ == "__main__":
    main()
