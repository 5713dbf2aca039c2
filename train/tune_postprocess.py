"""Chooses the post-processing settings (objectness threshold, DBSCAN eps / min_samples) on the
validation objects, never on benchmark parts. Prints center recall / precision per setting at
the paper's hit radius (0.1 x instance radius, about 0.05 diameters) and at 0.15 diameters."""
import argparse
import itertools
import os

import torch

import config
from data import load_all
from focusnet import FocusNet
from postprocess import centers_from, recall_precision, visible_centers


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--work", required=True)
    a = ap.parse_args()
    torch.set_num_threads(1)
    cfg = config.net_config()
    net = FocusNet(cfg)
    net.load_state_dict(torch.load(os.path.join(a.work, "last.pt"), weights_only=False)["net"])
    net.eval()
    outs = []
    with torch.no_grad():
        for s in load_all(os.path.join(a.data, "val")):
            layers, _ = net.model_branch(s["model"])
            obj, off, _ = net.scene_branch(s["scene"], layers)
            outs.append((s["scene"]["points_2"].numpy(), obj.numpy(), off.numpy(), visible_centers(s)))
    for thr, eps, ms in itertools.product([-1.0, 0.0, 1.0], [0.08, 0.12, 0.16, 0.2], [2, 3, 4]):
        c = dict(cfg, objectness_logit=thr, dbscan_eps=eps, dbscan_min_samples=ms)
        found = [(*centers_from(nodes, obj, off, c), gt) for nodes, obj, off, gt in outs]
        res = {radius: recall_precision(found, radius) for radius in (0.05, 0.15)}
        print(f"thr {thr:+.1f} eps {eps:.2f} min {ms}: R/P@0.05 {res[0.05][0]:.3f}/{res[0.05][1]:.3f}  "
              f"R/P@0.15 {res[0.15][0]:.3f}/{res[0.15][1]:.3f}")


if __name__ == "__main__":
    main()
