"""The 3DFMNet focusing network, faithful in structure and scaled for CPU.

Scene and model go through the same KPConv encoder (grid pyramid, rigid kernel points,
GroupNorm, ResNet bottleneck blocks; no decoder, as in the reference FocusingNet). On the
superpoints, three layers each run geometric self-attention (kNN graph with the geometric
structure embedding, weights shared by scene and model) and a cross-attention in which the
scene attends to the model. Heads: objectness (max over the kNN of an MLP on feature
differences and the geodesic embedding) and the center offset.

The model side never looks at the scene, so it is a separate graph (`ModelBranch`) computed
once per CAD model; the scene graph (`SceneBranch`) takes its per-layer outputs as inputs.
All lengths are in model diameters. Index conventions: see src/learned/inputs.rs.
"""
import math

import torch
import torch.nn as nn
import torch.nn.functional as F

SHADOW = 1.0e6


def kernel_disposition(k=15, seed=42):
    """Rigid kernel points: center, 6 axis and 8 corner directions on a sphere of 0.66 radius
    (close to KPConv's optimised 15-point disposition), randomly rotated once, fixed."""
    assert k == 15
    dirs = [[0, 0, 0]]
    for a in range(3):
        for s in (-1, 1):
            v = [0, 0, 0]
            v[a] = s
            dirs.append(v)
    for x in (-1, 1):
        for y in (-1, 1):
            for z in (-1, 1):
                dirs.append([x / math.sqrt(3), y / math.sqrt(3), z / math.sqrt(3)])
    pts = torch.tensor(dirs, dtype=torch.float32) * 0.66
    g = torch.Generator().manual_seed(seed)
    q, _ = torch.linalg.qr(torch.randn(3, 3, generator=g))
    if torch.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return pts @ q.T


class GroupNorm1d(nn.Module):
    """GroupNorm over channels of an [N, C] point feature matrix."""

    def __init__(self, c, groups=8):
        super().__init__()
        self.gn = nn.GroupNorm(min(groups, c), c)

    def forward(self, x):
        return self.gn(x.transpose(0, 1).unsqueeze(0)).squeeze(0).transpose(0, 1)


def pad_rows(x, value):
    return torch.cat([x, torch.full_like(x[:1], value)], 0)


class KPConv(nn.Module):
    def __init__(self, cin, cout, radius, sigma):
        super().__init__()
        self.register_buffer("kp", kernel_disposition() * radius)
        self.sigma = sigma
        self.weight = nn.Parameter(torch.empty(15, cin, cout))
        nn.init.kaiming_uniform_(self.weight, a=math.sqrt(5))

    def forward(self, q_pts, s_pts, nbr, feats):
        s_pad = pad_rows(s_pts, SHADOW)
        f_pad = pad_rows(feats, 0.0)
        rel = s_pad[nbr] - q_pts.unsqueeze(1)  # [Nq, H, 3]
        # |rel - kp|^2 expanded: one matmul instead of an [Nq, H, K, 3] difference tensor.
        d2 = (rel * rel).sum(-1, keepdim=True) - 2.0 * rel @ self.kp.T + (self.kp * self.kp).sum(-1)
        w = torch.clamp(1.0 - torch.sqrt(torch.clamp(d2, min=1e-12)) / self.sigma, min=0.0)
        wf = torch.einsum("nhk,nhc->nkc", w, f_pad[nbr])
        out = torch.einsum("nkc,kcd->nd", wf, self.weight)
        valid = (nbr < s_pts.shape[0]).to(out.dtype).sum(1, keepdim=True).clamp(min=1.0)
        return out / valid


class Unary(nn.Module):
    def __init__(self, cin, cout, act=True):
        super().__init__()
        self.lin = nn.Linear(cin, cout, bias=False)
        self.norm = GroupNorm1d(cout)
        self.act = act

    def forward(self, x):
        x = self.norm(self.lin(x))
        return F.leaky_relu(x, 0.1) if self.act else x


class ResnetB(nn.Module):
    """KPConv bottleneck: unary -> KPConv -> GN -> LReLU -> unary, plus a shortcut."""

    def __init__(self, cin, cout, radius, sigma, strided, conv=None):
        """`conv(width)` builds the convolution (default KPConv); ppfconv.py passes its own."""
        super().__init__()
        mid = cout // 4
        self.u1 = Unary(cin, mid)
        self.conv = conv(mid) if conv is not None else KPConv(mid, mid, radius, sigma)
        self.norm = GroupNorm1d(mid)
        self.u2 = Unary(mid, cout, act=False)
        self.short = Unary(cin, cout, act=False) if cin != cout else None
        self.strided = strided

    def forward(self, q_pts, s_pts, nbr, feats):
        x = self.u1(feats)
        x = F.leaky_relu(self.norm(self.conv(q_pts, s_pts, nbr, x)), 0.1)
        x = self.u2(x)
        sc = feats
        if self.strided:
            sc = pad_rows(feats, 0.0)[nbr].max(1).values
        if self.short is not None:
            sc = self.short(sc)
        return F.leaky_relu(x + sc, 0.1)


class Encoder(nn.Module):
    """Three-level KPConv encoder: widths w0, w1, w2 at levels 0, 1, 2 (superpoints)."""

    def __init__(self, cfg, widths=(32, 64, 128)):
        super().__init__()
        v0, cr, ke = cfg["voxel_l0"], cfg["conv_radius"], cfg["kp_extent"]
        r = [cr * v0 * 2**l for l in range(3)]
        s = [ke * v0 * 2**l for l in range(3)]
        w0, w1, w2 = widths
        self.simple = KPConv(1, w0, r[0], s[0])
        self.simple_norm = GroupNorm1d(w0)
        self.b0 = ResnetB(w0, w0, r[0], s[0], False)
        self.b1s = ResnetB(w0, w1, r[0], s[0], True)
        self.b1 = ResnetB(w1, w1, r[1], s[1], False)
        self.b2s = ResnetB(w1, w2, r[1], s[1], True)
        self.b2 = ResnetB(w2, w2, r[2], s[2], False)

    def levels(self, p0, p1, p2, n0, n1, n2, pool1, pool2):
        """Features at levels 1 and 2: (f1 [n1, w1], f2 [n2, w2])."""
        l0, l1, l2 = self.sides((p0, n0), (p1, n1), (p2, n2))
        f = torch.ones_like(p0[:, :1])
        f = F.leaky_relu(self.simple_norm(self.simple(l0, l0, n0, f)), 0.1)
        f = self.b0(l0, l0, n0, f)
        f = self.b1s(l1, l0, pool1, f)
        f1 = self.b1(l1, l1, n1, f)
        f = self.b2s(l2, l1, pool2, f1)
        return f1, self.b2(l2, l2, n2, f)

    def sides(self, *levels):
        """What the convolutions take for each (points, neighbours) level: KPConv the points."""
        return [p for p, _ in levels]

    def forward(self, p0, p1, p2, n0, n1, n2, pool1, pool2):
        return self.levels(p0, p1, p2, n0, n1, n2, pool1, pool2)[1]


def sinusoid(x, d):
    """Interleaved sin/cos embedding of a scalar index (GeoTransformer's, base 10000)."""
    div = torch.exp(torch.arange(0, d, 2, dtype=torch.float32, device=x.device) * (-math.log(10000.0) / d))
    o = x.unsqueeze(-1) * div
    return torch.stack([torch.sin(o), torch.cos(o)], -1).flatten(-2)


class GeometricEmbedding(nn.Module):
    """Distance and angle embedding of the kNN graph (r_ij = rde + max_a rae)."""

    def __init__(self, d, sigma_d, sigma_a_deg):
        super().__init__()
        self.d, self.sigma_d, self.factor_a = d, sigma_d, 180.0 / (sigma_a_deg * math.pi)
        self.rde = nn.Linear(d, d)
        self.rae = nn.Linear(d, d)

    def forward(self, dist, angle):
        rde = self.rde(sinusoid(torch.clamp(dist, max=10.0) / self.sigma_d, self.d))
        rae = self.rae(sinusoid(angle * self.factor_a, self.d)).max(2).values
        return rde, rde + rae


class RpeSelfAttention(nn.Module):
    """Attention of each node over its kNN: softmax(q . (k_j + W_p r_ij) / sqrt(d_h)) v_j."""

    def __init__(self, d, heads):
        super().__init__()
        self.h, self.dh = heads, d // heads
        self.q, self.k, self.v, self.p = (nn.Linear(d, d) for _ in range(4))
        self.o = nn.Linear(d, d)
        self.ln1, self.ln2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.ffn = nn.Sequential(nn.Linear(d, 2 * d), nn.ReLU(), nn.Linear(2 * d, d))

    def forward(self, x, knn, rpe, key_mask):
        n, k = knn.shape
        xp = pad_rows(x, 0.0)
        q = self.q(x).view(n, 1, self.h, self.dh)
        kk = self.k(xp)[knn].view(n, k, self.h, self.dh)
        vv = self.v(xp)[knn].view(n, k, self.h, self.dh)
        pp = self.p(rpe).view(n, k, self.h, self.dh)
        score = ((q * (kk + pp)).sum(-1) / math.sqrt(self.dh)).masked_fill(key_mask.unsqueeze(-1), -1e9)
        att = torch.softmax(score, 1)  # over the k neighbours
        out = (att.unsqueeze(-1) * vv).sum(1).reshape(n, self.h * self.dh)
        x = self.ln1(x + self.o(out))
        return self.ln2(x + self.ffn(x))


class CrossAttention(nn.Module):
    """Global attention of every scene node to every model node."""

    def __init__(self, d, heads):
        super().__init__()
        self.h, self.dh = heads, d // heads
        self.q, self.k, self.v, self.o = (nn.Linear(d, d) for _ in range(4))
        self.ln1, self.ln2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.ffn = nn.Sequential(nn.Linear(d, 2 * d), nn.ReLU(), nn.Linear(2 * d, d))

    def forward(self, x, y):
        n, m = x.shape[0], y.shape[0]
        q = self.q(x).view(n, self.h, self.dh).transpose(0, 1)
        k = self.k(y).view(m, self.h, self.dh).transpose(0, 1)
        v = self.v(y).view(m, self.h, self.dh).transpose(0, 1)
        att = torch.softmax(q @ k.transpose(1, 2) / math.sqrt(self.dh), -1)
        out = (att @ v).transpose(0, 1).reshape(n, self.h * self.dh)
        x = self.ln1(x + self.o(out))
        return self.ln2(x + self.ffn(x))


def key_mask(knn, dist, n):
    """Padding and neighbours farther than half a diameter (the reference's mask) are not keys;
    self is always a key."""
    m = (knn >= n) | (dist > 0.5)
    return m & (torch.arange(knn.shape[1], device=knn.device) > 0).unsqueeze(0)


class FocusNet(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        d, heads = cfg["d_model"], cfg["heads"]
        self.cfg = cfg
        self.encoder = Encoder(cfg, tuple(cfg["widths"]))
        self.in_proj = nn.Linear(cfg["widths"][2], d)
        self.embed = GeometricEmbedding(d, cfg["sigma_d"], cfg["sigma_a_deg"])
        self.selfs = nn.ModuleList(RpeSelfAttention(d, heads) for _ in range(cfg["num_layers"]))
        self.crosses = nn.ModuleList(CrossAttention(d, heads) for _ in range(cfg["num_layers"]))
        self.out_proj = nn.Linear(d, d)
        self.geo_proj = nn.Linear(d, d)
        self.inst_q = nn.Sequential(nn.Linear(d, d), nn.LayerNorm(d))
        self.inst_head = nn.Sequential(nn.Linear(2 * d, d), nn.LayerNorm(d), nn.ReLU(), nn.Linear(d, 1))
        self.offset_head = nn.Sequential(
            nn.Linear(d, 64), nn.LayerNorm(64), nn.ReLU(), nn.Linear(64, 32), nn.LayerNorm(32), nn.ReLU(), nn.Linear(32, 3)
        )

    def encode(self, b):
        f = self.encoder(b["points_0"], b["points_1"], b["points_2"], b["neighbors_0"], b["neighbors_1"],
                         b["neighbors_2"], b["pool_1"], b["pool_2"])
        return self.in_proj(f)

    def model_branch(self, b):
        """Per-layer model features [L, M, d] and the final normalised ones [M, d]."""
        x = self.encode(b)
        n = x.shape[0]
        _, rpe = self.embed(b["dist"], b["angle"])
        mask = key_mask(b["knn"], b["dist"], n)
        layers = []
        for sa in self.selfs:
            x = sa(x, b["knn"], rpe, mask)
            layers.append(x)
        return torch.stack(layers, 0), F.normalize(self.out_proj(x), dim=-1)

    def scene_branch(self, b, model_layers):
        x = self.encode(b)
        n = x.shape[0]
        rde, rpe = self.embed(b["dist"], b["angle"])
        mask = key_mask(b["knn"], b["dist"], n)
        for l, (sa, ca) in enumerate(zip(self.selfs, self.crosses)):
            x = sa(x, b["knn"], rpe, mask)
            x = ca(x, model_layers[l])
        f = F.normalize(self.out_proj(x), dim=-1)
        # Objectness: max over the kNN of an MLP on (f_j - q_i, geodesic embedding).
        geo_pe = self.geo_proj(sinusoid(b["geodesic"] / self.cfg["sigma_geo"], f.shape[1])) + rde
        fj = pad_rows(f, 0.0)[b["knn"]]
        h = self.inst_head(torch.cat([fj - self.inst_q(f).unsqueeze(1), geo_pe], -1)).squeeze(-1)
        h = h.masked_fill(b["knn"] >= n, -1e9)
        objectness = h.max(1).values
        offset = self.offset_head(f)
        return objectness, offset, f


class ModelBranch(nn.Module):
    """Export wrapper: the model side, once per CAD model."""

    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, points_0, points_1, points_2, neighbors_0, neighbors_1, neighbors_2, pool_1, pool_2, knn, dist, angle):
        b = dict(points_0=points_0, points_1=points_1, points_2=points_2, neighbors_0=neighbors_0,
                 neighbors_1=neighbors_1, neighbors_2=neighbors_2, pool_1=pool_1, pool_2=pool_2, knn=knn,
                 dist=dist, angle=angle)
        layers, _ = self.net.model_branch(b)
        return layers


class SceneBranch(nn.Module):
    """Export wrapper: the scene side, per scene, reading the stored model features."""

    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, points_0, points_1, points_2, neighbors_0, neighbors_1, neighbors_2, pool_1, pool_2, knn, dist,
                angle, geodesic, model_layers):
        b = dict(points_0=points_0, points_1=points_1, points_2=points_2, neighbors_0=neighbors_0,
                 neighbors_1=neighbors_1, neighbors_2=neighbors_2, pool_1=pool_1, pool_2=pool_2, knn=knn,
                 dist=dist, angle=angle, geodesic=geodesic)
        objectness, offset, _ = self.net.scene_branch(b, model_layers)
        return objectness, offset


BRANCH_INPUTS = ["points_0", "points_1", "points_2", "neighbors_0", "neighbors_1", "neighbors_2", "pool_1", "pool_2",
                 "knn", "dist", "angle"]
