"""Exports the trained focusing network to ONNX (model branch + scene branch), writes
models/focus/{config.json, training_curve.csv, training_curve.png}, and the golden parity data
(tests/data/focus_golden/: torch outputs and centers for inputs written by `focusreg train-data`).

    python train/export.py --work DATA/run --out models/focus --golden tests/data/focus_golden
"""
import argparse
import csv
import json
import os
import shutil

import numpy as np
import torch

import config
from data import load_sample
from focusnet import BRANCH_INPUTS, FocusNet, ModelBranch, SceneBranch
from postprocess import centers_from


def branch_args(b, geodesic):
    names = BRANCH_INPUTS + (["geodesic"] if geodesic else [])
    return names, tuple(b[k] for k in names)


def dynamic_axes(names, extra):
    level = {"points_0": 0, "points_1": 1, "points_2": 2, "neighbors_0": 0, "neighbors_1": 1, "neighbors_2": 2,
             "pool_1": 1, "pool_2": 2, "knn": 2, "dist": 2, "angle": 2, "geodesic": 2}
    axes = {n: {0: f"n{level[n]}"} for n in names}
    axes.update(extra)
    return axes


def export(net, sample, out):
    mb, sb = ModelBranch(net).eval(), SceneBranch(net).eval()
    names, margs = branch_args(sample["model"], False)
    torch.onnx.export(mb, margs, os.path.join(out, "model_branch.onnx"), input_names=names,
                      output_names=["model_layers"], dynamic_axes=dynamic_axes(names, {"model_layers": {1: "m"}}),
                      opset_version=17, dynamo=False)
    with torch.no_grad():
        layers = mb(*margs)
    names, sargs = branch_args(sample["scene"], True)
    torch.onnx.export(sb, sargs + (layers,), os.path.join(out, "scene_branch.onnx"),
                      input_names=names + ["model_layers"], output_names=["objectness", "offset"],
                      dynamic_axes=dynamic_axes(names, {"model_layers": {1: "m"}, "objectness": {0: "n2"},
                                                        "offset": {0: "n2"}}),
                      opset_version=17, dynamo=False)


def plot_curve(csv_path, png_path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = list(csv.DictReader(open(csv_path)))
    step = [int(r["step"]) for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for k in ("loss", "circle", "offset_l1", "objectness"):
        a.plot(step, [float(r[k]) for r in rows], label=k)
    a.set_xlabel("step")
    a.set_yscale("log")
    a.set_title("training losses (mean over 50 steps)")
    a.legend()
    v = [(int(r["step"]), float(r["val_recall"]), float(r["val_precision"])) for r in rows if r["val_recall"]]
    if v:
        b.plot([x[0] for x in v], [x[1] for x in v], "o-", label="center recall")
        b.plot([x[0] for x in v], [x[2] for x in v], "s-", label="center precision")
    b.set_ylim(0, 1)
    b.set_xlabel("step")
    b.set_title("validation (unseen random_urdfs objects)")
    b.legend()
    fig.tight_layout()
    fig.savefig(png_path, dpi=80)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--golden", required=True, help="a sample folder from focusreg train-data; outputs are added")
    a = ap.parse_args()
    torch.set_num_threads(1)
    ck = torch.load(os.path.join(a.work, "last.pt"), weights_only=False)
    cfg = config.net_config()
    net = FocusNet(cfg)
    net.load_state_dict(ck["net"])
    net.eval()
    os.makedirs(a.out, exist_ok=True)
    sample = load_sample(a.golden)
    export(net, sample, a.out)
    meta = dict(config.PREPROCESS)
    meta["network"] = config.NETWORK
    # The steps the checkpoint really ran (not the configured target, which a stopped run misses).
    meta["training"] = {**{k: v for k, v in config.TRAIN.items() if k != "loss_weights"}, "steps": ck["step"],
                        "loss_weights": config.TRAIN["loss_weights"]}
    with open(os.path.join(a.out, "config.json"), "w") as f:
        json.dump(meta, f, indent=1)
    shutil.copy(os.path.join(a.work, "training_curve.csv"), os.path.join(a.out, "training_curve.csv"))
    plot_curve(os.path.join(a.out, "training_curve.csv"), os.path.join(a.out, "training_curve.png"))
    # Golden outputs of the torch model on the golden inputs.
    with torch.no_grad():
        layers, _ = net.model_branch(sample["model"])
        obj, off, _ = net.scene_branch(sample["scene"], layers)
    np.save(os.path.join(a.golden, "out_model_layers.npy"), layers.numpy().astype(np.float32))
    np.save(os.path.join(a.golden, "out_objectness.npy"), obj.numpy().astype(np.float32))
    np.save(os.path.join(a.golden, "out_offset.npy"), off.numpy().astype(np.float32))
    centers, scores = centers_from(sample["scene"]["points_2"].numpy(), obj.numpy(), off.numpy(), cfg)
    np.save(os.path.join(a.golden, "out_centers.npy"), centers.astype(np.float32))
    np.save(os.path.join(a.golden, "out_center_scores.npy"), scores.astype(np.float32))
    try:
        import onnxruntime as ort
        so = ort.SessionOptions()
        so.intra_op_num_threads = 1
        ms = ort.InferenceSession(os.path.join(a.out, "model_branch.onnx"), so)
        names, margs = branch_args(sample["model"], False)
        ml = ms.run(None, {n: v.numpy() for n, v in zip(names, margs)})[0]
        ss = ort.InferenceSession(os.path.join(a.out, "scene_branch.onnx"), so)
        names, sargs = branch_args(sample["scene"], True)
        o, f = ss.run(None, {**{n: v.numpy() for n, v in zip(names, sargs)}, "model_layers": ml})
        print("onnxruntime vs torch: model", np.abs(ml - layers.numpy()).max(), "objectness",
              np.abs(o - obj.numpy()).max(), "offset", np.abs(f - off.numpy()).max())
    except ImportError:
        print("onnxruntime not installed: skipped the Python-side check")
    print(f"{len(centers)} golden centers; exported to {a.out}")


if __name__ == "__main__":
    main()
