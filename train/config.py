"""Training configuration of the shipped focusing network. The pre-processing half must equal
`FocusNetConfig::default()` in src/learned/config.rs (export.py writes it to
models/focus/config.json, which the Rust side reads and checks)."""

PREPROCESS = {
    "format_version": 1,
    "voxel_l0": 0.05,
    "num_levels": 3,
    "conv_radius": 2.5,
    "neighbor_limits": [32, 32, 32],
    "pool_limits": [32, 32],
    "knn": 16,
    "angle_k": 3,
    "geodesic_edge": 1.75,
    "geodesic_cap": 1.5,
    "max_scene_points": 20000,
    "d_model": 64,
    "num_layers": 3,
    "objectness_logit": 1.0,
    "dbscan_eps": 0.08,
    "dbscan_min_samples": 4,
}

NETWORK = {
    "kp_extent": 2.0,
    "widths": [32, 64, 128],
    "heads": 4,
    "sigma_d": 0.2,  # = superpoint voxel (reference: sigma_d = superpoint grid)
    "sigma_a_deg": 15.0,
    "sigma_geo": 0.1,  # sigma_d / 2, as the reference
}

TRAIN = {
    "seed": 7351,
    "lr": 1e-3,
    "lr_decay_per_1k": 0.8,
    "weight_decay": 1e-6,
    "steps": 5000,
    "grad_clip": 5.0,
    "loss_weights": {"circle": 1.0, "offset_l1": 5.0, "offset_dir": 1.0, "objectness": 5.0},
    "circle": {"pos_margin": 0.1, "neg_margin": 1.4, "pos_optimal": 0.1, "neg_optimal": 1.4, "log_scale": 24.0},
    "val_every": 500,
    "ckpt_every": 250,
}


def net_config():
    return {**PREPROCESS, **NETWORK}
