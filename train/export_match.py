"""Exports the trained matching network to ONNX (match_model_branch.onnx per CAD model or view,
match_crop_branch.onnx per proposal, match_proposal_branch.onnx per proposal and model side),
writes OUT/{config.json, training_curve.csv, training_curve.png}, and the golden parity data:
the sample's inputs, the torch outputs (out_<name>.npy) and the reference post-processing
results (pp_corr.npy, pp_pose.npy, pp_hyps.npy).

    python train/export_match.py --work DATA/match-run --out models/match --golden tests/data/match_golden \
        --sample DATA/match/val/<sample>
"""
import argparse
import csv
import json
import math
import os
import shutil

import numpy as np
import torch

import config
from matchnet import (CROP_GRAPH_INPUTS, MODEL_BRANCH_INPUTS, MODEL_GRAPH_INPUTS, OUTPUTS, PROPOSAL_INPUTS,
                      CropBranch, MatchNet, ModelBranch, ProposalBranch, model_branch_inputs, net_config)
from postprocess_match import run as postprocess_run
from train_match import load_match_sample

LEVEL = {"points_0": 0, "points_1": 1, "points_2": 2, "neighbors_0": 0, "neighbors_1": 1, "neighbors_2": 2,
         "pool_1": 1, "pool_2": 2, "knn": 2, "dist": 2, "angle": 2, "geodesic": 2, "up_1": 1, "crop_up_1": 1,
         "crop_nodes": 2, "crop_fine": 1}


def model_args(s):
    return tuple(s["model"]["center" if k == "model_center" else k] for k in model_branch_inputs(net_config()))


def crop_args(s):
    return tuple(s["crop"][k] for k in MODEL_BRANCH_INPUTS)


def proposal_args(s, crop_nodes, crop_fine, model_nodes, model_fine):
    return (tuple(s["crop"][k] for k in CROP_GRAPH_INPUTS) + (s["crop_up_1"], crop_nodes, crop_fine) +
            tuple(s["model"][k] for k in MODEL_GRAPH_INPUTS) + (s["model_up_1"], model_nodes, model_fine))


def export(net, s, out):
    mb, cb, pb = ModelBranch(net).eval(), CropBranch(net).eval(), ProposalBranch(net).eval()
    margs = model_args(s)
    names = model_branch_inputs(net_config())
    axes = {k: {0: f"m{LEVEL[k]}"} for k in names if k in LEVEL}
    axes.update({"model_nodes": {0: "m2"}, "model_fine": {0: "m1"}})
    torch.onnx.export(mb, margs, os.path.join(out, "match_model_branch.onnx"), input_names=names,
                      output_names=["model_nodes", "model_fine"], dynamic_axes=axes, opset_version=17,
                      dynamo=False)
    with torch.no_grad():
        nodes, fine = mb(*margs)
    axes = {k: {0: f"n{LEVEL[k]}"} for k in MODEL_BRANCH_INPUTS}
    axes.update({"crop_nodes": {0: "n2"}, "crop_fine": {0: "n1"}})
    torch.onnx.export(cb, crop_args(s), os.path.join(out, "match_crop_branch.onnx"), input_names=MODEL_BRANCH_INPUTS,
                      output_names=["crop_nodes", "crop_fine"], dynamic_axes=axes, opset_version=17, dynamo=False)
    with torch.no_grad():
        crop_nodes, crop_fine = cb(*crop_args(s))
    axes = {k: {0: f"n{LEVEL[k]}"} for k in CROP_GRAPH_INPUTS + ["crop_up_1", "crop_nodes", "crop_fine"]}
    axes.update({f"model_{k}": {0: "m2"} for k in MODEL_GRAPH_INPUTS})
    axes.update({"model_up_1": {0: "m1"}, "model_nodes": {0: "m2"}, "model_fine": {0: "m1"}})
    axes.update({"inst_logit": {0: "n2"}, "overlap_logit": {0: "m2"}, "crop_node_feat": {0: "n2"},
                 "model_node_feat": {0: "m2"}, "crop_fine_feat": {0: "n1"}, "model_fine_feat": {0: "m1"}})
    torch.onnx.export(pb, proposal_args(s, crop_nodes, crop_fine, nodes, fine),
                      os.path.join(out, "match_proposal_branch.onnx"),
                      input_names=PROPOSAL_INPUTS, output_names=OUTPUTS, dynamic_axes=axes, opset_version=17,
                      dynamo=False)


def plot_curve(csv_path, png_path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    # A resumed run logs the steps after its checkpoint again: keep the last row of each step.
    rows = sorted({int(r["step"]): r for r in csv.DictReader(open(csv_path))}.values(), key=lambda r: int(r["step"]))
    step = [int(r["step"]) for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for k in ("loss", "circle", "ot", "inst_bce", "inst_dice", "overlap_bce", "overlap_dice"):
        a.plot(step, [max(float(r[k]), 1e-6) for r in rows], label=k)
    a.set_xlabel("step")
    a.set_yscale("log")
    a.set_title("training losses (mean over 50 steps)")
    a.legend(fontsize=7)
    v = [(int(r["step"]), float(r["val_rr"]), float(r["val_re_median"]), float(r["val_inst_acc"]),
          float(r["val_overlap_acc"])) for r in rows if r["val_rr"]]
    if v:
        b.plot([x[0] for x in v], [x[1] for x in v], "o-", label="registration recall (RE<10, TE<0.1)")
        b.plot([x[0] for x in v], [x[3] for x in v], "s-", label="instance mask accuracy")
        b.plot([x[0] for x in v], [x[4] for x in v], "^-", label="overlap mask accuracy")
        b2 = b.twinx()
        b2.plot([x[0] for x in v], [x[2] for x in v], "k--", label="median RE (deg)")
        b2.set_ylabel("median RE (deg)")
        b2.legend(loc="lower right", fontsize=7)
    b.set_ylim(0, 1)
    b.set_xlabel("step")
    b.set_title("validation crops (unseen random_urdfs objects)")
    b.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    fig.savefig(png_path, dpi=80)


def random_rotation(seed):
    q, _ = torch.linalg.qr(torch.randn(3, 3, generator=torch.Generator().manual_seed(seed)))
    return q if torch.det(q) > 0 else -q


@torch.no_grad()
def report_invariance(net, s, reference):
    """Prints how much the outputs move when crop and model are each turned by a random rotation
    (the neighbourhood indices stay valid: a rotation keeps every distance): per output row, the
    largest change relative to the output's largest value; median and p90 over rows."""
    turned = {k: (dict(v) if isinstance(v, dict) else v) for k, v in s.items()}
    for side, seed in (("crop", 1), ("model", 2)):
        rot = random_rotation(seed)
        for level in range(3):
            turned[side][f"points_{level}"] = s[side][f"points_{level}"] @ rot.T
        if "center" in s[side]:
            turned[side]["center"] = s[side]["center"] @ rot.T
    nodes, fine = net.model_branch(turned["model"])
    outs = net.proposal_branch(turned["crop"], turned["crop_up_1"], turned["model"], turned["model_up_1"], nodes, fine)
    for k, v in zip(OUTPUTS, outs):
        ref = torch.from_numpy(reference[k])
        e = (v - ref).abs().reshape(v.shape[0], -1).max(1).values / ref.abs().max().clamp(min=1e-12)
        print(f"rotation invariance: {k:16s} relative change median {e.median():.4f} p90 {e.quantile(0.9):.4f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--mesh", required=True, help="the sample object's mesh (STL), copied as model.stl")
    ap.add_argument("--golden", required=True, help="golden folder: inputs are copied here, outputs added")
    ap.add_argument("--sample", required=True, help="a sample folder of focusreg train-data --match")
    a = ap.parse_args()
    torch.set_num_threads(1)
    ck = torch.load(os.path.join(a.work, "last.pt"), weights_only=False)
    cfg = net_config()
    net = MatchNet(cfg)
    net.load_state_dict(ck["net"])
    net.eval()
    alpha = float(net.alpha.item())
    os.makedirs(a.out, exist_ok=True)
    os.makedirs(a.golden, exist_ok=True)
    # Golden inputs: every .npy of the sample (targets included, so the parity test can use them) + meta.
    for f in sorted(os.listdir(a.sample)):
        if f.endswith(".npy") or f == "meta.json":
            shutil.copy(os.path.join(a.sample, f), os.path.join(a.golden, f))
    # The CAD model, so the Rust test can rebuild the model side from the mesh.
    shutil.copy(a.mesh, os.path.join(a.golden, "model.stl"))
    s = load_match_sample(a.golden, targets=False)
    export(net, s, a.out)
    post = config.MATCH["post"]
    meta = dict(config.PREPROCESS)
    meta["format_version"] = 1
    meta["c_fine"] = config.MATCH["network"]["c_fine"]  # width of the point-matching features
    meta["model_views"] = config.MATCH["network"].get("model_views", 0)  # 0: the whole model
    meta["network"] = config.MATCH["network"]
    meta["matching"] = {"alpha": alpha, **post}
    meta["training"] = {**config.MATCH["train"], "steps": ck["step"], "targets": config.MATCH["targets"]}
    with open(os.path.join(a.out, "config.json"), "w") as f:
        json.dump(meta, f, indent=1)
    shutil.copy(os.path.join(a.work, "training_curve.csv"), os.path.join(a.out, "training_curve.csv"))
    plot_curve(os.path.join(a.out, "training_curve.csv"), os.path.join(a.out, "training_curve.png"))
    with torch.no_grad():
        nodes, fine = net.model_branch(s["model"])
        outs = net.proposal_branch(s["crop"], s["crop_up_1"], s["model"], s["model_up_1"], nodes, fine)
        crop_nodes, crop_fine = net.crop_branch(s["crop"])
    torch_out = {"model_nodes": nodes.numpy(), "model_fine": fine.numpy(), "crop_nodes": crop_nodes.numpy(),
                 "crop_fine": crop_fine.numpy(),
                 **{k: v.numpy() for k, v in zip(OUTPUTS, outs)}}
    for k, v in torch_out.items():
        np.save(os.path.join(a.golden, f"out_{k}.npy"), v.astype(np.float32))
    report_invariance(net, s, torch_out)
    r = postprocess_run({k: torch_out[k] for k in OUTPUTS}, s, alpha, post)
    np.save(os.path.join(a.golden, "pp_corr.npy"), r["corr"].astype(np.float32))
    np.save(os.path.join(a.golden, "pp_pose.npy"), r["pose"].astype(np.float32))
    np.save(os.path.join(a.golden, "pp_hyps.npy"), r["hyps"].astype(np.float32).reshape(-1, 4, 4))
    np.save(os.path.join(a.golden, "pp_node_pairs.npy"), r["node_pairs"].astype(np.int64).reshape(-1, 2))
    with open(os.path.join(a.golden, "pp_summary.json"), "w") as f:
        json.dump({"alpha": alpha, "inliers": r["inliers"], "num_corr": len(r["corr"]),
                   "crop_nodes": r["crop_nodes"].tolist(), "model_nodes": r["model_nodes"].tolist(),
                   "node_pairs": r["node_pairs"].tolist()}, f, indent=1)
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    ms = ort.InferenceSession(os.path.join(a.out, "match_model_branch.onnx"), so)
    cs = ort.InferenceSession(os.path.join(a.out, "match_crop_branch.onnx"), so)
    ps = ort.InferenceSession(os.path.join(a.out, "match_proposal_branch.onnx"), so)
    graph_inputs = [i.name for i in ps.get_inputs()]
    assert graph_inputs == PROPOSAL_INPUTS, f"proposal graph inputs {graph_inputs}"
    graph_inputs = [i.name for i in ms.get_inputs()]
    assert graph_inputs == model_branch_inputs(cfg), f"model graph inputs {graph_inputs}"
    m_nodes, m_fine = ms.run(None, {k: v.numpy() for k, v in zip(model_branch_inputs(cfg), model_args(s))})
    c_nodes, c_fine = cs.run(None, {k: v.numpy() for k, v in zip(MODEL_BRANCH_INPUTS, crop_args(s))})
    feeds = {k: (v.numpy() if hasattr(v, "numpy") else v)
             for k, v in zip(PROPOSAL_INPUTS, proposal_args(s, *map(torch.from_numpy, (c_nodes, c_fine, m_nodes,
                                                                                          m_fine))))}
    o = dict(zip(OUTPUTS, ps.run(None, feeds)))
    o.update(model_nodes=m_nodes, model_fine=m_fine, crop_nodes=c_nodes, crop_fine=c_fine)
    worst = 0.0
    for k in torch_out:
        e = float(np.abs(o[k] - torch_out[k]).max())
        if not np.isfinite(e):  # a NaN on either side must fail, and max() would skip it
            e = math.inf
        worst = max(worst, e)
        print(f"onnxruntime vs torch: {k:16s} max abs diff {e:.2e}")
    print(f"worst {worst:.2e} ({'OK' if worst < 1e-4 else 'FAIL'}: tolerance 1e-4)")
    print(f"golden: {len(r['corr'])} correspondences, {r['inliers']} inliers, {len(r['hyps'])} hypotheses, "
          f"alpha {alpha:.4f}; exported to {a.out}")
    if len(r["hyps"]) == 0:
        print("warning: no pose hypothesis on this sample; pick another --sample for a stronger parity test")
    if worst >= 1e-4:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
