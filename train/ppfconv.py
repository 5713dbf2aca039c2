"""A rotation-invariant KPConv encoder for the matching network (issue 21, item 1).

KPConv correlates each neighbour's offset with kernel points fixed in the global frame, so its
features change with the part's pose and a CPU-sized training set cannot teach the invariance.
Here a neighbour's kernel weights come instead from its point-pair feature with the query
(PPF-FoldNet, RoITr): the distance and the angles between the two normals and the offset, which
no rotation changes. The rest of the matching network (distance / angle embeddings on the
superpoint graph, the distance to the crop center) is already invariant, so the whole network
is; Sinkhorn and the weighted Procrustes stay equivariant.

The graph computes its own normals (PCA over each point's convolution neighbourhood, the
smallest eigenvector by repeated squaring), so the ONNX inputs are exactly KPConv's and the
Rust side does not change. PCA normals have no sign, so the features only use quantities that
neither normal's sign changes: |n_q . d|, |n_s . d|, |n_q . n_s| and (n_q . d)(n_s . d)(n_q . n_s),
with each normal scaled by how well its neighbourhood defines it.
"""

import torch
import torch.nn as nn
import torch.nn.functional as F

from focusnet import SHADOW, Encoder, GroupNorm1d, ResnetB, pad_rows

KERNELS = 15  # as KPConv's rigid kernel, so the weights have the same shape
HIDDEN = 16
FEATURES = 7
SQUARINGS = 10  # M^1024
ISOTROPIC = 1e-9
CONFIDENCE_POWER = 64  # the scale 1 - r^64 falls to zero before M^1024 stops converging


def pca_normals(pts, nbr):
    """Normal [N, 3] of each point, scaled by how well its neighbourhood `nbr` (indices into
    pts, padded with len(pts)) defines one: the covariance's smallest eigenvector, by repeated
    squaring of M = tr(C) I - C (whose largest eigenvector it is: M^(2^k) is close to v v^T,
    and its largest column lies along v). With r the ratio of M's two largest eigenvalues, the
    scale is 1 - r^64: it goes to zero where the two smallest eigenvalues of C meet (a line,
    two points, one point), where no normal exists, and it is small before M^1024 (error r^1024)
    stops converging, so no normal that depends on the frame gets a weight. In float64: the
    squarings and the eigenvalues from C's invariants amplify float32's rounding (ONNX Runtime
    then differed from torch by 1.4e-4)."""
    out_dtype, pts = pts.dtype, pts.double()
    n = pts.shape[0]
    p = pad_rows(pts, 0.0)[nbr]
    valid = (nbr < n).to(pts.dtype).unsqueeze(-1)
    cnt = valid.sum(1).clamp(min=1.0)
    mean = (p * valid).sum(1) / cnt
    d = (p - mean.unsqueeze(1)) * valid
    eye = torch.eye(3, dtype=pts.dtype, device=pts.device)
    # A tiny isotropic term (diameters^2; a level-0 voxel is 2.5e-3) keeps every trace above
    # zero, so no division below is 0 / 0: ONNX Runtime's graph optimisations turned the
    # isolated points' 0 / (0 + 1e-300) into NaN. Such a point comes out isotropic, scale 0.
    cov = d.transpose(1, 2) @ d / cnt.unsqueeze(-1) + ISOTROPIC * eye
    tr = (cov * eye).sum((1, 2))
    m = tr.view(-1, 1, 1) * eye - cov
    for _ in range(SQUARINGS):
        m = m @ m
        m = m / (m * eye).sum((1, 2)).view(-1, 1, 1)
    col = (m * m).sum(1).argmax(-1)
    v = F.normalize(torch.gather(m, 2, col.view(-1, 1, 1).expand(-1, 3, 1)).squeeze(-1), dim=-1)
    # C's eigenvalues from its invariants: l3 = v' C v, then l1 + l2 and l1 l2.
    l3 = (v.unsqueeze(1) @ cov @ v.unsqueeze(-1)).view(-1).clamp(min=0.0)
    e2 = 0.5 * (tr * tr - (cov * cov).sum((1, 2)))
    s12 = tr - l3
    p12 = e2 - l3 * s12
    half = torch.sqrt((0.25 * s12 * s12 - p12).clamp(min=0.0))
    l1, l2 = 0.5 * s12 + half, 0.5 * s12 - half
    r = ((l1 + l3) / (l1 + l2)).clamp(max=1.0)
    return (v * (1.0 - r**CONFIDENCE_POWER).unsqueeze(-1)).to(out_dtype)


def pair_features(q_pts, q_nrm, s_pts, s_nrm, nbr, radius):
    """[Nq, H, FEATURES] point-pair features of each query with its neighbours (the normals
    carry their confidence as their length, which is also a feature), and the valid mask."""
    valid = nbr < s_pts.shape[0]
    d = pad_rows(s_pts, SHADOW)[nbr] - q_pts.unsqueeze(1)
    r = torch.sqrt((d * d).sum(-1, keepdim=True) + 1e-12)
    dh = d / r.clamp(min=1e-6)
    sn = pad_rows(s_nrm, 0.0)[nbr]
    qn = q_nrm.unsqueeze(1)
    a = (qn * dh).sum(-1)
    b = (sn * dh).sum(-1)
    c = (qn * sn).sum(-1)
    dist = torch.clamp(r.squeeze(-1) / radius, max=2.0)
    qs = (qn * qn).sum(-1).sqrt().expand_as(a)
    ss = (sn * sn).sum(-1).sqrt()
    return torch.stack([dist, a.abs(), b.abs(), c.abs(), a * b * c, qs, ss], -1), valid


class PPFConv(nn.Module):
    """KPConv with the kernel correlation replaced by an MLP of the point-pair feature."""

    def __init__(self, cin, cout, radius):
        super().__init__()
        self.radius = radius
        self.kernel = nn.Sequential(nn.Linear(FEATURES, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, KERNELS))
        self.weight = nn.Parameter(torch.empty(KERNELS, cin, cout))
        nn.init.kaiming_uniform_(self.weight, a=5 ** 0.5)

    def forward(self, q, s, nbr, feats):
        (q_pts, q_nrm), (s_pts, s_nrm) = q, s
        ppf, valid = pair_features(q_pts, q_nrm, s_pts, s_nrm, nbr, self.radius)
        w = self.kernel(ppf) * valid.to(ppf.dtype).unsqueeze(-1)
        wf = torch.einsum("nhk,nhc->nkc", w, pad_rows(feats, 0.0)[nbr])
        out = torch.einsum("nkc,kcd->nd", wf, self.weight)
        return out / valid.to(out.dtype).sum(1, keepdim=True).clamp(min=1.0)


def ppf_block(cin, cout, radius, strided):
    """focusnet.ResnetB with a PPFConv; its q and s are then (points, normals)."""
    return ResnetB(cin, cout, radius, None, strided, conv=lambda width: PPFConv(width, width, radius))


class PPFEncoder(Encoder):
    """focusnet.Encoder's three levels and call signature, rotation invariant:
    forward(...) -> (f1 [n1, w1], f2 [n2, w2])."""

    def __init__(self, cfg, widths=(32, 64, 128)):
        nn.Module.__init__(self)
        v0, cr = cfg["voxel_l0"], cfg["conv_radius"]
        r = [cr * v0 * 2**level for level in range(3)]
        w0, w1, w2 = widths
        self.simple = PPFConv(1, w0, r[0])
        self.simple_norm = GroupNorm1d(w0)
        self.b0 = ppf_block(w0, w0, r[0], False)
        self.b1s = ppf_block(w0, w1, r[0], True)
        self.b1 = ppf_block(w1, w1, r[1], False)
        self.b2s = ppf_block(w1, w2, r[1], True)
        self.b2 = ppf_block(w2, w2, r[2], False)

    forward = Encoder.levels

    def sides(self, *levels):
        """Each level's points with their normals (pca_normals over its neighbourhoods)."""
        return [(p, pca_normals(p, n)) for p, n in levels]
