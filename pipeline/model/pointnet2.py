"""PointNet++ set abstraction (Qi et al. 2017) in pure PyTorch, no custom ops (paper §III-C1).

The building blocks (farthest point sampling, ball query, grouping) are shared with
:mod:`pipeline.model.pointnext` and with preprocessing (:mod:`pipeline.inference`).  Each fast,
batched op has a naive loop reference beside it (``*_naive``), and ``tests/test_model.py`` checks
that they agree, as pytorch3d does for ``sample_farthest_points``.

Coordinates entering the encoders are centred on the cloud centroid and divided by
``POINT_SCALE_M`` (done in :mod:`pipeline.model.mvpnet`), so radii here are in those units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

POINT_SCALE_M = 0.1  # 10 cm: an object of the catalog (~7.5 cm) spans about one unit


# --- sampling and grouping -------------------------------------------------------------------


@torch.no_grad()
def farthest_point_sample(xyz: torch.Tensor, n: int) -> torch.Tensor:
    """Farthest point sampling, starting at index 0 (deterministic).

    xyz: (B, N, 3) float; n <= N.  Returns (B, n) int64 indices.  Ties go to the lowest index.
    """
    B, N, _ = xyz.shape
    if n > N:
        raise ValueError(f"farthest_point_sample: asked for {n} of {N} points")
    if xyz.device.type == "cpu":
        # fpsample's C++ FPS: the same sequence as the loop below (same start, same rule) at
        # ~15x the speed on a CPU, where FPS is otherwise the encoders' main cost
        import fpsample

        pts = xyz.detach().to(torch.float32).numpy()
        out = [fpsample.fps_sampling(pts[b], n, start_idx=0) for b in range(B)]
        return torch.from_numpy(np.stack(out).astype(np.int64))
    return farthest_point_sample_torch(xyz, n)


@torch.no_grad()
def farthest_point_sample_torch(xyz: torch.Tensor, n: int) -> torch.Tensor:
    """Batched pure-torch FPS (the GPU path of :func:`farthest_point_sample`)."""
    B, N, _ = xyz.shape
    idx = torch.zeros(B, n, dtype=torch.long, device=xyz.device)
    dist = torch.full((B, N), float("inf"), dtype=xyz.dtype, device=xyz.device)
    far = torch.zeros(B, dtype=torch.long, device=xyz.device)
    rows = torch.arange(B, device=xyz.device)
    for i in range(n):
        idx[:, i] = far
        c = xyz[rows, far].unsqueeze(1)  # (B, 1, 3)
        dist = torch.minimum(dist, ((xyz - c) ** 2).sum(-1))  # (B, N)
        far = dist.argmax(-1)  # (B,)
    return idx


def farthest_point_sample_naive(xyz: torch.Tensor, n: int) -> torch.Tensor:
    """Loop reference for :func:`farthest_point_sample` (one cloud and one point at a time)."""
    out = []
    for cloud in xyz.tolist():
        chosen = [0]
        best = [float("inf")] * len(cloud)
        while len(chosen) < n:
            last = cloud[chosen[-1]]
            for j, p in enumerate(cloud):
                d = sum((a - b) ** 2 for a, b in zip(p, last, strict=True))
                best[j] = min(best[j], d)
            m = max(best)
            chosen.append(best.index(m))
        out.append(chosen)
    return torch.tensor(out, dtype=torch.long)


@torch.no_grad()
def ball_query(xyz: torch.Tensor, centres: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    """The first ``k`` points (in index order) within ``radius`` of each centre, as in PointNet++.

    xyz: (B, N, 3); centres: (B, S, 3).  Returns (B, S, k) int64.  Slots beyond the points found
    repeat the first one found; a centre with no neighbour (never the case when centres are a
    subset of xyz) gets index 0.
    """
    N = xyz.shape[1]
    d2 = torch.cdist(centres, xyz).square()  # (B, S, N)
    order = torch.arange(N, device=xyz.device).expand_as(d2)  # (B, S, N)
    cand = torch.where(d2 < radius * radius, order, N)  # (B, S, N), N = "none"
    k_eff = min(k, N)
    idx = torch.topk(cand, k_eff, dim=-1, largest=False, sorted=True).values  # (B, S, k_eff)
    first = idx[..., :1]  # (B, S, 1)
    first = torch.where(first == N, torch.zeros_like(first), first)
    idx = torch.where(idx == N, first, idx)  # (B, S, k_eff)
    if k_eff < k:
        idx = torch.cat([idx, first.expand(*idx.shape[:2], k - k_eff)], dim=-1)  # (B, S, k)
    return idx


def ball_query_naive(
    xyz: torch.Tensor, centres: torch.Tensor, radius: float, k: int
) -> torch.Tensor:
    """Loop reference for :func:`ball_query`."""
    out = []
    for cloud, cs in zip(xyz.tolist(), centres.tolist(), strict=True):
        rows = []
        for c in cs:
            found = [
                j
                for j, p in enumerate(cloud)
                if sum((a - b) ** 2 for a, b in zip(p, c, strict=True)) < radius * radius
            ][:k]
            found = found or [0]
            rows.append(found + [found[0]] * (k - len(found)))
        out.append(rows)
    return torch.tensor(out, dtype=torch.long)


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x: (B, N, C), idx: (B, ...) int64 -> (B, ..., C)."""
    B = x.shape[0]
    flat = idx.reshape(B, -1)  # (B, S*K)
    out = torch.gather(x, 1, flat.unsqueeze(-1).expand(-1, -1, x.shape[-1]))  # (B, S*K, C)
    return out.reshape(*idx.shape, x.shape[-1])


# --- modules ---------------------------------------------------------------------------------


def shared_mlp(channels: list[int]) -> nn.Sequential:
    """1x1 convolutions + BatchNorm + ReLU over a (B, C, S, K) grouped tensor."""
    layers: list[nn.Module] = []
    for c_in, c_out in zip(channels[:-1], channels[1:], strict=True):
        layers += [
            nn.Conv2d(c_in, c_out, 1, bias=False),
            nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True),
        ]
    return nn.Sequential(*layers)


@dataclass(frozen=True)
class SAStage:
    """One set-abstraction level: ``npoint`` centroids, ball of ``radius`` with ``nsample`` points."""

    npoint: int
    radius: float
    nsample: int
    channels: tuple[int, ...]  # output widths of the shared MLP


class SetAbstraction(nn.Module):
    """FPS -> ball query -> group (relative xyz / radius, features) -> shared MLP -> max-pool."""

    def __init__(self, stage: SAStage, c_in: int) -> None:
        super().__init__()
        self.stage = stage
        self.mlp = shared_mlp([3 + c_in, *stage.channels])
        self.out_channels = stage.channels[-1]

    def forward(
        self, xyz: torch.Tensor, feats: torch.Tensor | None, fps: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        s = self.stage
        if fps is None:
            fps = farthest_point_sample(xyz, s.npoint)  # (B, S)
        centres = gather_points(xyz, fps)  # (B, S, 3)
        nbr = ball_query(xyz, centres, s.radius, s.nsample)  # (B, S, K)
        rel = (gather_points(xyz, nbr) - centres.unsqueeze(2)) / s.radius  # (B, S, K, 3)
        grouped = rel if feats is None else torch.cat([rel, gather_points(feats, nbr)], -1)
        g = grouped.permute(0, 3, 1, 2)  # (B, 3+C, S, K)
        out = self.mlp(g).amax(dim=-1)  # (B, C', S)
        return centres, out.transpose(1, 2)  # (B, S, 3), (B, S, C')


class CentroidEmbedding(nn.Module):
    """Position embedding of a token's centroid xyz: a small MLP (as in Point-BERT / Point-MAE)."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(3, width), nn.GELU(), nn.Linear(width, width))

    def forward(self, xyz: torch.Tensor) -> torch.Tensor:
        return self.net(xyz)  # (B, T, width)


def sampling_plan(xyz: torch.Tensor, stages: tuple[SAStage, ...]) -> list[torch.Tensor]:
    """FPS indices of every level, computed once: encoders with the same levels share them
    (FPS is the encoders' main cost on a CPU and identical for identical inputs)."""
    plan = []
    for st in stages:
        idx = farthest_point_sample(xyz, st.npoint)  # (B, S)
        plan.append(idx)
        xyz = gather_points(xyz, idx)  # (B, S, 3)
    return plan


def default_stages(centroids: int) -> tuple[SAStage, SAStage]:
    """Two levels: 4x``centroids`` balls of 2 cm, then ``centroids`` balls of 4 cm (scaled units)."""
    return (
        SAStage(npoint=4 * centroids, radius=0.2, nsample=16, channels=(32, 32, 64)),
        SAStage(npoint=centroids, radius=0.4, nsample=16, channels=(64, 64, 128)),
    )


class PointNet2Encoder(nn.Module):
    """PointNet++ (SSG) encoder; its last level's centroids are the tokens.

    forward(xyz (B, P, 3) centred and scaled) -> tokens (B, centroids, width).
    """

    def __init__(self, width: int, centroids: int, stages: tuple[SAStage, ...] | None = None):
        super().__init__()
        stages = stages or default_stages(centroids)
        self.sa = nn.ModuleList()
        c = 0
        for st in stages:
            self.sa.append(SetAbstraction(st, c))
            c = self.sa[-1].out_channels
        self.proj = nn.Linear(c, width)
        self.pos = CentroidEmbedding(width)
        self.stages = tuple(stages)
        self.n_tokens = stages[-1].npoint

    def forward(self, xyz: torch.Tensor, plan: list[torch.Tensor] | None = None) -> torch.Tensor:
        plan = plan if plan is not None else sampling_plan(xyz, self.stages)
        feats = None
        for sa, fps in zip(self.sa, plan, strict=True):
            xyz, feats = sa(xyz, feats, fps)  # (B, S, 3), (B, S, C)
        return self.proj(feats) + self.pos(xyz)  # (B, T, width)
