#!/usr/bin/env python3
"""Time per scene with and without a region of interest, on a bench set (same run, alternating).

    scripts/roi_timing.py SET [--per-model N] [--bin target/release/focusreg]

The ROI is what an integrator would set for the bin: its inside (from gt.json's bin size and
camera pose), 1 mm off the walls, up to 0.5 m above the floor; poses are asked in the bin's
frame (`--camera-pose` = inverse of T_cam_world). Prints per scene the instances and the total
milliseconds of both runs, and the median ratio.
"""

import argparse
import json
import pathlib
import statistics
import subprocess


def inverse(t):
    r = [[t[0], t[1], t[2]], [t[4], t[5], t[6]], [t[8], t[9], t[10]]]
    p = [t[3], t[7], t[11]]
    rt = [[r[j][i] for j in range(3)] for i in range(3)]
    q = [-sum(rt[i][k] * p[k] for k in range(3)) for i in range(3)]
    return [rt[0][0], rt[0][1], rt[0][2], q[0], rt[1][0], rt[1][1], rt[1][2], q[1],
            rt[2][0], rt[2][1], rt[2][2], q[2], 0, 0, 0, 1]


def run(binary, model, scene, extra):
    out = subprocess.run([binary, "register", "--model", str(model), "--scene", str(scene), *extra],
                         check=True, capture_output=True, text=True).stdout
    d = json.loads(out)
    return len(d["instances"]), d["timing_ms"]["total"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("set", type=pathlib.Path)
    ap.add_argument("--per-model", type=int, default=1)
    ap.add_argument("--bin", default="target/release/focusreg")
    a = ap.parse_args()
    taken, ratios = {}, []
    print("scene | instances (full / ROI) | total ms (full / ROI) | ratio")
    for gt_path in sorted((a.set / "scenes").glob("*/gt.json")):
        gt = json.loads(gt_path.read_text())
        key = gt["model"]
        if taken.get(key, 0) >= a.per_model:
            continue
        taken[key] = taken.get(key, 0) + 1
        x, y, _ = gt["scene"]["bin_inner_xyz_m"]
        cam = ",".join(f"{v:.10g}" for v in inverse(gt["camera"]["T_cam_world"]))
        roi = f"{-x / 2 + 1e-3},{-y / 2 + 1e-3},-0.001,{x / 2 - 1e-3},{y / 2 - 1e-3},0.5"
        model = (gt_path.parent / gt["model"]).resolve()
        scene = next(p for p in gt_path.parent.iterdir() if p.name.startswith("scene."))
        n_full, t_full = run(a.bin, model, scene, [f"--camera-pose={cam}"])
        n_roi, t_roi = run(a.bin, model, scene, [f"--camera-pose={cam}", f"--roi={roi}"])
        ratios.append(t_roi / t_full)
        print(f"{gt_path.parent.name} | {n_full} / {n_roi} | {t_full:.0f} / {t_roi:.0f} | {t_roi / t_full:.2f}")
    print(f"median ratio ROI / full: {statistics.median(ratios):.2f} over {len(ratios)} scenes")


if __name__ == "__main__":
    main()
