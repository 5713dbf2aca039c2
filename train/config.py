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
    "center_suppression": 0.3,  # chosen on the validation objects (BENCHMARKS.md section 8)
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
    "steps": 12000,
    "grad_clip": 5.0,
    "loss_weights": {"circle": 1.0, "offset_l1": 5.0, "offset_dir": 1.0, "objectness": 5.0},
    "circle": {"pos_margin": 0.1, "neg_margin": 1.4, "pos_optimal": 0.1, "neg_optimal": 1.4, "log_scale": 24.0},
    "val_every": 500,
    "ckpt_every": 250,
}


def net_config():
    return {**PREPROCESS, **NETWORK}


# The dual-masking instance-matching network (matchnet.py, train_match.py, postprocess_match.py,
# export_match.py). Its crop and model inputs are built with PREPROCESS (the same FocusNetConfig);
# all lengths are in model diameters. "post" is the reference post-processing, mirrored by the
# Rust port; export_match.py writes it (with the learned alpha) to models/match/config.json.
MATCH = {
    "network": {
        "widths": [32, 64, 128],  # encoder (shared by crop and model)
        # Kernel weights from point-pair features (ppfconv.py), not from offsets in the global
        # frame: the encoder, and with it the network, is rotation invariant (issue 21).
        "conv": "ppf",
        "d_model": 64,  # superpoint features
        "c_fine": 32,  # level-1 (point matching) features
        "num_layers": 3,  # [self-attention, cross-attention both ways] x 3
        "heads": 4,
        "kp_extent": NETWORK["kp_extent"],
        "sigma_d": NETWORK["sigma_d"],
        "sigma_a_deg": NETWORK["sigma_a_deg"],
        "sigma_geo": NETWORK["sigma_geo"],
        "alpha_init": 1.0,  # Sinkhorn dustbin score (GeoTransformer's init)
        # Unit fine features would bound the Sinkhorn scores <f, g> / sqrt(c_fine) to +-0.18 (a
        # near-uniform assignment); the reference's fine features are not normalised either.
        "fine_normalize": False,
        # Crop nodes get an embedding of their distance to the proposal center (the crop origin):
        # the rest of the network is translation invariant, and a crop often holds several copies.
        "center_embedding": True,
        # The model's nodes get the same embedding of their distance to the model's center: without
        # it the crop's center embedding has no counterpart to match, and the model's node features
        # collapsed to one vector (median distance 0.016 between them after 790 steps).
        "model_center_embedding": True,
        # The model side is one of this many views of the model (src/learned/match_views.rs): in
        # training the view nearest the crop's camera, in serving every view, verification choosing.
        # The whole model's neighbourhoods hold surface no scan shows (BENCHMARKS.md section 34).
        "model_views": 16,
    },
    "targets": {
        # Circle positives: a crop instance node within this of a posed model node (half the node
        # spacing of 0.2); negatives: farther than this (two node spacings: nearer nodes share
        # most of their receptive fields). Before issue 21: 0.075 and 0.2.
        "node_pos_radius": 0.1,
        "node_neg_radius": 0.4,
        "ot_num_pairs": 32,  # node pairs per sample for the OT loss
        "point_pos_radius": 0.05,  # GT point match (mutual nearest within a patch pair)
        "overlap_radius": 0.1,  # model node visible: an instance crop L1 point within this
    },
    "train": {
        "seed": 7351,
        "lr": 1e-3,
        "lr_decay_per_1k": 0.8,
        "weight_decay": 1e-6,
        "steps": 6000,
        "grad_clip": 5.0,
        "loss_weights": {"circle": 1.0, "ot": 1.0, "inst_bce": 1.0, "inst_dice": 1.0, "overlap_bce": 1.0,
                         "overlap_dice": 1.0},
        "circle": {"pos_margin": 0.1, "neg_margin": 1.4, "pos_optimal": 0.1, "neg_optimal": 1.4, "log_scale": 24.0},
        "val_every": 1000,
        "val_max": 200,  # validation samples used (the first by name)
        "ckpt_every": 250,
        "log_every": 50,
        "val_rre_deg": 10.0,  # registration recall: RE < this and TE < val_rte
        "val_rte": 0.1,
    },
    "post": {
        "mask_logit": 0.0,  # crop nodes with inst_logit > this, model nodes with overlap_logit > this
        "min_nodes": 3,  # keep at least this many per side (highest logits; ties: lower index)
        "num_corr": 32,  # coarse node pairs (top of the dual-normalised similarity; ties: lower flat index)
        "patch_k": 16,  # level-1 points per patch: the first patch_k whose parent is the node, by index
        "sinkhorn_iters": 100,
        "fine_topk": 1,  # mutual top-1 in the Sinkhorn matrix
        "fine_threshold": 0.05,  # and P > this
        "min_local_corr": 3,  # node pairs with at least this many correspondences give a local pose
        "acceptance": 0.05,  # inlier residual (scoring and refinement)
        "refine_iters": 5,
        "num_hypotheses": 3,
        "procrustes_eps": 1e-5,  # weights / (sum + eps)
        "crop_radius_factor": 1.5,  # crop radius = this x model radius (= ProposalParams::radius_factor)
    },
}
