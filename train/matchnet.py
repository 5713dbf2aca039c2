"""The 3DFMNet dual-masking instance-matching network, faithful in structure and scaled for CPU.

Per proposal: a crop of the scene centred on the proposal center and the CAD model, both in
model diameters. One KPConv encoder (shared weights) gives level-1 and superpoint (level-2)
features of each side. On the superpoints, three layers each run geometric self-attention on
both sides (kNN graph + geometric structure embedding, weights shared by crop and model),
then cross-attention both ways (the crop attends to the model, then the model attends to the
updated crop, as the reference's sequential 'cross' block). Heads, both with the geodesic
embedding (max over the kNN of an MLP on (f_j - q_i, geodesic embedding), as FocusNet's
objectness head): the instance mask on the crop nodes and the overlap mask on the model nodes.
The crop nodes also get an embedding of their distance to the crop origin (= the proposal
center; config center_embedding): everything else is translation invariant, and a crop usually
holds several copies of the object, of which only the one at the center is the instance.
Fine features for point matching: MLP of the level-1 feature and its parent node's feature,
not normalised by default (as the reference's fine features; config fine_normalize): with unit
features the Sinkhorn scores <f, g> / sqrt(c_fine) would be confined to +-0.18, too flat for
the assignment to concentrate.

The model-side encoder never sees the crop, so it is its own graph (`ModelBranch`, once per CAD
model); the proposal graph (`ProposalBranch`) reads its outputs. The Sinkhorn dustbin score
`alpha` is a parameter of MatchNet but not part of either graph (it goes to config.json).
"""

import torch
import torch.nn as nn
import torch.nn.functional as F

from focusnet import (CrossAttention, Encoder, GeometricEmbedding, RpeSelfAttention, key_mask, pad_rows,
                      sinusoid)
from ppfconv import PPFEncoder


class LevelEncoder(Encoder):
    """focusnet.Encoder that also returns the level-1 features: (f1 [n1, w1], f2 [n2, w2])."""

    forward = Encoder.levels


class MaskHead(nn.Module):
    """Node logit = max over the node's kNN of MLP(cat(f_j - LN(W f_i), geodesic embedding_ij))."""

    def __init__(self, d):
        super().__init__()
        self.q = nn.Sequential(nn.Linear(d, d), nn.LayerNorm(d))
        self.mlp = nn.Sequential(nn.Linear(2 * d, d), nn.LayerNorm(d), nn.ReLU(), nn.Linear(d, 1))

    def forward(self, f, knn, geo_pe):
        n = f.shape[0]
        fj = pad_rows(f, 0.0)[knn]
        h = self.mlp(torch.cat([fj - self.q(f).unsqueeze(1), geo_pe], -1)).squeeze(-1)
        return h.masked_fill(knn >= n, -1e9).max(1).values


def net_config():
    """Network config: the pre-processing (voxel, radii, kNN; shared with focusing) plus
    config.MATCH["network"]."""
    import config
    return {**config.PREPROCESS, **config.MATCH["network"]}


class MatchNet(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        d, c, heads = cfg["d_model"], cfg["c_fine"], cfg["heads"]
        self.cfg = cfg
        w = tuple(cfg["widths"])
        # config "conv": "ppf" is the rotation-invariant encoder (ppfconv.py), "kpconv" the
        # reference's, whose features change with the part's pose.
        self.encoder = PPFEncoder(cfg, w) if cfg.get("conv", "kpconv") == "ppf" else LevelEncoder(cfg, w)
        self.node_proj = nn.Linear(w[2], d)
        self.fine_proj = nn.Linear(w[1], c)
        self.embed = GeometricEmbedding(d, cfg["sigma_d"], cfg["sigma_a_deg"])
        self.selfs = nn.ModuleList(RpeSelfAttention(d, heads) for _ in range(cfg["num_layers"]))
        self.crosses = nn.ModuleList(CrossAttention(d, heads) for _ in range(cfg["num_layers"]))
        self.out_proj = nn.Linear(d, d)
        self.geo_proj = nn.Linear(d, d)
        self.inst_head = MaskHead(d)
        self.overlap_head = MaskHead(d)
        # Crop nodes: embedding of the distance to the proposal center (the crop origin).
        self.center_embed = nn.Linear(d, d) if cfg["center_embedding"] else None
        self.fine_mlp = nn.Sequential(nn.Linear(c + d, 2 * c), nn.LayerNorm(2 * c), nn.ReLU(), nn.Linear(2 * c, c))
        self.alpha = nn.Parameter(torch.tensor(float(cfg["alpha_init"])))

    def model_branch(self, b):
        """Per CAD model: projected superpoint features [m2, d] and level-1 features [m1, c]."""
        f1, f2 = self.encoder(b["points_0"], b["points_1"], b["points_2"], b["neighbors_0"], b["neighbors_1"],
                              b["neighbors_2"], b["pool_1"], b["pool_2"])
        y = self.node_proj(f2)
        if self.cfg.get("model_center_embedding", False) and self.center_embed is not None:
            # The crop's counterpart, with the same weights: the crop is centred on the part's
            # center, so a node's distance to it is the same on both sides, up to focusing's
            # error (the center is the mean of the model's level-0 points, close to the
            # samples' centroid).
            center = b["center"] if "center" in b else b["points_0"].mean(0, keepdim=True)
            r = torch.sqrt(((b["points_2"] - center) ** 2).sum(-1))
            y = y + self.center_embed(sinusoid(r / self.cfg["sigma_d"], y.shape[1]))
        return y, self.fine_proj(f1)

    def _geo_pe(self, geodesic, rde):
        return self.geo_proj(sinusoid(geodesic / self.cfg["sigma_geo"], rde.shape[-1])) + rde

    def crop_branch(self, crop):
        """Per proposal, the same against every model side: the crop's projected superpoint
        features [n2, d] (with the center embedding) and level-1 features [n1, c]."""
        c1, c2 = self.encoder(crop["points_0"], crop["points_1"], crop["points_2"], crop["neighbors_0"],
                              crop["neighbors_1"], crop["neighbors_2"], crop["pool_1"], crop["pool_2"])
        x, x1 = self.node_proj(c2), self.fine_proj(c1)
        if self.center_embed is not None:
            r = torch.sqrt((crop["points_2"] * crop["points_2"]).sum(-1))
            x = x + self.center_embed(sinusoid(r / self.cfg["sigma_d"], x.shape[1]))
        return x, x1

    def proposal_branch(self, crop, crop_up_1, model, model_up_1, model_nodes, model_fine):
        """crop: crop branch inputs (with geodesic); model: model_{points_2, knn, dist, angle, geodesic}.
        Returns inst_logit [n2], overlap_logit [m2], crop_node_feat [n2, d], model_node_feat [m2, d],
        crop_fine_feat [n1, c], model_fine_feat [m1, c]."""
        crop_nodes, crop_fine = self.crop_branch(crop)
        return self.match_branch(crop, crop_nodes, crop_fine, crop_up_1, model, model_up_1, model_nodes, model_fine)

    def match_branch(self, crop, crop_nodes, crop_fine, crop_up_1, model, model_up_1, model_nodes, model_fine):
        """proposal_branch after the crop's encoder: crop holds the crop's graph (knn, dist, angle,
        geodesic), crop_nodes and crop_fine are crop_branch's outputs."""
        x, x1 = crop_nodes, crop_fine
        y, y1 = model_nodes, model_fine
        n, m = x.shape[0], model["points_2"].shape[0]
        rde_x, rpe_x = self.embed(crop["dist"], crop["angle"])
        rde_y, rpe_y = self.embed(model["dist"], model["angle"])
        mask_x = key_mask(crop["knn"], crop["dist"], n)
        mask_y = key_mask(model["knn"], model["dist"], m)
        for sa, ca in zip(self.selfs, self.crosses):
            x = sa(x, crop["knn"], rpe_x, mask_x)
            y = sa(y, model["knn"], rpe_y, mask_y)
            x = ca(x, y)
            y = ca(y, x)
        fx = F.normalize(self.out_proj(x), dim=-1)
        fy = F.normalize(self.out_proj(y), dim=-1)
        inst = self.inst_head(fx, crop["knn"], self._geo_pe(crop["geodesic"], rde_x))
        overlap = self.overlap_head(fy, model["knn"], self._geo_pe(model["geodesic"], rde_y))
        cf = self.fine_mlp(torch.cat([x1, fx[crop_up_1]], -1))
        mf = self.fine_mlp(torch.cat([y1, fy[model_up_1]], -1))
        if self.cfg["fine_normalize"]:
            cf, mf = F.normalize(cf, dim=-1), F.normalize(mf, dim=-1)
        return inst, overlap, fx, fy, cf, mf

    def forward_sample(self, s):
        """Both graphs on a loaded sample (see train_match.load_match_sample)."""
        nodes, fine = self.model_branch(s["model"])
        return self.proposal_branch(s["crop"], s["crop_up_1"], s["model"], s["model_up_1"], nodes, fine)


BRANCH_INPUTS = ["points_0", "points_1", "points_2", "neighbors_0", "neighbors_1", "neighbors_2", "pool_1", "pool_2",
                 "knn", "dist", "angle"]
MODEL_BRANCH_INPUTS = BRANCH_INPUTS[:8]  # points_0..2, neighbors_0..2, pool_1..2


def model_branch_inputs(cfg):
    """The model graph's inputs: with views (config model_views > 0) also the model's center, since a
    view's points have another mean."""
    return MODEL_BRANCH_INPUTS + (["model_center"] if cfg.get("model_views", 0) > 0 else [])
MODEL_GRAPH_INPUTS = ["points_2", "knn", "dist", "angle", "geodesic"]
OUTPUTS = ["inst_logit", "overlap_logit", "crop_node_feat", "model_node_feat", "crop_fine_feat", "model_fine_feat"]


class ModelBranch(nn.Module):
    """Export wrapper `match_model_branch.onnx`: model_branch_inputs(cfg) -> (model_nodes [m2, d],
    model_fine [m1, c]). Only the encoder runs here (self-attention is interleaved with the
    cross-attention, so it belongs to the proposal graph): the model's knn / dist / angle are
    not inputs of this graph (the exporter drops unused inputs), they go to the proposal graph."""

    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, points_0, points_1, points_2, neighbors_0, neighbors_1, neighbors_2, pool_1, pool_2,
                model_center=None):
        b = dict(points_0=points_0, points_1=points_1, points_2=points_2, neighbors_0=neighbors_0,
                 neighbors_1=neighbors_1, neighbors_2=neighbors_2, pool_1=pool_1, pool_2=pool_2)
        if model_center is not None:
            b["center"] = model_center
        return self.net.model_branch(b)


class CropBranch(nn.Module):
    """Export wrapper `match_crop_branch.onnx`, once per proposal: MODEL_BRANCH_INPUTS of the crop ->
    (crop_nodes [n2, d], crop_fine [n1, c]), which the proposal graph then reads once per model
    side (the model's views share them)."""

    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, points_0, points_1, points_2, neighbors_0, neighbors_1, neighbors_2, pool_1, pool_2):
        crop = dict(points_0=points_0, points_1=points_1, points_2=points_2, neighbors_0=neighbors_0,
                    neighbors_1=neighbors_1, neighbors_2=neighbors_2, pool_1=pool_1, pool_2=pool_2)
        return self.net.crop_branch(crop)


class ProposalBranch(nn.Module):
    """Export wrapper `match_proposal_branch.onnx`, once per proposal and model side. Inputs, in
    order: PROPOSAL_INPUTS (the crop's graph, its parents and CropBranch's outputs, then the model
    side's). Outputs: OUTPUTS."""

    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, knn, dist, angle, geodesic, crop_up_1, crop_nodes, crop_fine, model_points_2, model_knn,
                model_dist, model_angle, model_geodesic, model_up_1, model_nodes, model_fine):
        crop = dict(knn=knn, dist=dist, angle=angle, geodesic=geodesic)
        model = dict(points_2=model_points_2, knn=model_knn, dist=model_dist, angle=model_angle,
                     geodesic=model_geodesic)
        return self.net.match_branch(crop, crop_nodes, crop_fine, crop_up_1, model, model_up_1, model_nodes,
                                     model_fine)


CROP_GRAPH_INPUTS = ["knn", "dist", "angle", "geodesic"]
PROPOSAL_INPUTS = (CROP_GRAPH_INPUTS + ["crop_up_1", "crop_nodes", "crop_fine"] +
                   [f"model_{k}" for k in MODEL_GRAPH_INPUTS] + ["model_up_1", "model_nodes", "model_fine"])
