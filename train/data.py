"""Reads the samples `focusreg train-data` writes (layout: src/learned/dataset.rs)."""
import json
import os

import numpy as np
import torch


def load_branch(d, prefix, geodesic):
    b = {}
    for l in range(3):
        b[f"points_{l}"] = np.load(os.path.join(d, f"{prefix}_points_{l}.npy"))
        b[f"neighbors_{l}"] = np.load(os.path.join(d, f"{prefix}_neighbors_{l}.npy"))
        if l > 0:
            b[f"pool_{l}"] = np.load(os.path.join(d, f"{prefix}_pool_{l}.npy"))
    for k in ("knn", "dist", "angle") + (("geodesic",) if geodesic else ()):
        b[k] = np.load(os.path.join(d, f"{prefix}_{k}.npy"))
    return {k: torch.from_numpy(v) for k, v in b.items()}


def load_sample(d):
    s = {"dir": d, "scene": load_branch(d, "scene", True), "model": load_branch(d, "model", False)}
    # Targets are absent in inference-only folders (the golden parity data).
    load_optional(s, d, ("node_instance", "node_offset", "pairs", "centers"))
    return s


def load_optional(s, d, keys):
    """Adds to s the arrays d/<key>.npy that exist, and d/meta.json as s["meta"]."""
    for key in keys:
        path = os.path.join(d, f"{key}.npy")
        if os.path.exists(path):
            s[key] = torch.from_numpy(np.load(path))
    meta = os.path.join(d, "meta.json")
    if os.path.exists(meta):
        with open(meta) as f:
            s["meta"] = json.load(f)


def sample_dirs(root):
    """Complete samples only: meta.json is written last."""
    return sorted(os.path.join(root, x) for x in os.listdir(root) if os.path.exists(os.path.join(root, x, "meta.json")))


def load_all(root, limit=None):
    dirs = sample_dirs(root)
    if limit:
        dirs = dirs[:limit]
    return [load_sample(d) for d in dirs]
