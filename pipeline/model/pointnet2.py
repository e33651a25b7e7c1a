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
    B, S = centres.shape[:2]
    N = xyz.shape[1]
    within = torch.cdist(centres, xyz).square() < radius * radius  # (B, S, N)
    # the j-th in-ball point (index order) is where the running count first reaches j
    count = within.cumsum(-1, dtype=torch.int32)  # (B, S, N), non-decreasing
    j = torch.arange(1, k + 1, dtype=torch.int32, device=xyz.device).expand(B, S, k)
    idx = torch.searchsorted(count, j.contiguous())  # (B, S, k), N where fewer than j
    first = idx[..., :1]  # (B, S, 1)
    first = torch.where(first == N, torch.zeros_like(first), first)
    return torch.where(idx == N, first, idx)  # (B, S, k)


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
    """x: (B, N, C), idx: (B, ...) int64 -> (B, ..., C).

    Rows are copied with one ``index_select`` over the flattened (B*N, C) array: on a CPU that
    is several times faster than ``torch.gather`` with an index expanded over C.
    """
    B, N, C = x.shape
    flat = idx.reshape(B, -1)  # (B, S*K)
    if B > 1:
        flat = flat + N * torch.arange(B, device=idx.device).unsqueeze(1)
    out = x.reshape(B * N, C).index_select(0, flat.reshape(-1))  # (B*S*K, C)
    return out.view(*idx.shape, C)


# --- modules ---------------------------------------------------------------------------------


def batch_norm_last(bn: nn.modules.batchnorm._BatchNorm, x: torch.Tensor) -> torch.Tensor:
    """``bn`` (BatchNorm1d/2d) applied to a channels-last tensor (..., C): the statistics run over
    every leading dimension, as BatchNorm does over (B, *spatial) of a channels-first one."""
    if bn.training and bn.track_running_stats and bn.num_batches_tracked is not None:
        bn.num_batches_tracked.add_(1)
    if bn.momentum is None:  # cumulative moving average, as _BatchNorm.forward
        momentum = 1.0 / float(bn.num_batches_tracked) if bn.training else 0.0
    else:
        momentum = bn.momentum
    batch_stats = bn.training or bn.running_mean is None
    track = not bn.training or bn.track_running_stats
    y = nn.functional.batch_norm(
        x.reshape(-1, x.shape[-1]),
        bn.running_mean if track else None,
        bn.running_var if track else None,
        bn.weight,
        bn.bias,
        batch_stats,
        momentum,
        bn.eps,
    )
    return y.view(x.shape)


def _linear_bn(
    conv: nn.Module, bn: nn.Module | None, training: bool
) -> tuple[torch.Tensor, torch.Tensor | None, bool]:
    """A 1x1 conv's (C', C) weight and bias, with the following eval-mode BatchNorm folded in.

    Returns (weight, bias, folded): ``folded`` False when ``bn`` is still to be applied (training,
    or no BatchNorm)."""
    w = conv.weight.flatten(1)
    b = conv.bias
    if bn is None or training or bn.running_mean is None:
        return w, b, False
    scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)  # (C',)
    shift = bn.bias - bn.running_mean * scale
    if b is not None:
        shift = shift + b * scale
    return w * scale.unsqueeze(1), shift, True


class PointwiseMLP(nn.Sequential):
    """1x1 convolutions + BatchNorm (+ ReLU), evaluated channels-last.

    The modules are the usual ``Conv1d/Conv2d(k=1)``, ``BatchNorm1d/2d`` and ``ReLU`` (so
    checkpoints and parameter counts are those of the channels-first form), but ``forward`` takes
    (..., C) and applies each 1x1 convolution as a matrix product over the last dimension, with an
    eval-mode BatchNorm folded into it: on a CPU at batch 1 that is several times faster than
    torch's 1x1 convolutions, and a max-pool over a ball's K neighbours then reduces a non-inner
    dimension, which vectorises.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (..., C_in) -> (..., C_out)
        return self._run(x, 0)

    def pool_grouped(
        self,
        xyz: torch.Tensor,
        centres: torch.Tensor,
        radius: float,
        feats: torch.Tensor | None,
        nbr: torch.Tensor,
    ) -> torch.Tensor:
        """max over K of ``forward(cat([(xyz[nbr] - centre) / radius, feats[nbr]], -1))``.

        xyz: (B, N, 3); centres: (B, S, 3); feats: (B, N, C) or None; nbr: (B, S, K) indices.
        Returns (B, S, C_out).  The first layer is linear, so it is applied once per point (and
        once per centre for the ``- centre`` term) and the result gathered, instead of once per
        (centre, neighbour) pair.  In eval mode a single Conv-BN-ReLU layer pools before its
        per-centre offset and ReLU (both monotone per channel), so no (S, K, C') tensor but the
        gathered one is ever formed.
        """
        mods = list(self)
        bn = (
            mods[1]
            if len(mods) > 1 and isinstance(mods[1], nn.modules.batchnorm._BatchNorm)
            else None
        )
        w, b, folded = _linear_bn(mods[0], bn, self.training)
        w_xyz = w[:, :3] / radius  # (C', 3)
        per_point = nn.functional.linear(xyz, w_xyz)  # (B, N, C')
        if feats is not None:
            per_point = per_point + nn.functional.linear(feats, w[:, 3:])
        offset = -nn.functional.linear(centres, w_xyz)  # (B, S, C'): - W c / r (+ bias)
        if b is not None:
            offset = offset + b
        rest = 2 if folded else 1
        if folded and len(mods) == rest + 1 and isinstance(mods[rest], nn.ReLU):
            pooled = gather_points(per_point, nbr).amax(dim=2)  # (B, S, C')
            return torch.relu(pooled + offset)
        y = gather_points(per_point, nbr) + offset.unsqueeze(2)  # (B, S, K, C')
        return self._run(y, rest).amax(dim=2)

    def _run(self, x: torch.Tensor, start: int) -> torch.Tensor:
        mods = list(self)
        i = start
        while i < len(mods):
            m = mods[i]
            if isinstance(m, nn.Conv1d | nn.Conv2d):
                nxt = mods[i + 1] if i + 1 < len(mods) else None
                bn = nxt if isinstance(nxt, nn.modules.batchnorm._BatchNorm) else None
                w, b, folded = _linear_bn(m, bn, self.training)
                x = nn.functional.linear(x, w, b)
                i += 2 if folded else 1
                continue
            if isinstance(m, nn.modules.batchnorm._BatchNorm):
                x = batch_norm_last(m, x)
            else:
                x = m(x)
            i += 1
        return x


def shared_mlp(channels: list[int]) -> PointwiseMLP:
    """1x1 convolutions + BatchNorm + ReLU over a channels-last (B, S, K, C) grouped tensor."""
    layers: list[nn.Module] = []
    for c_in, c_out in zip(channels[:-1], channels[1:], strict=True):
        layers += [
            nn.Conv2d(c_in, c_out, 1, bias=False),
            nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True),
        ]
    return PointwiseMLP(*layers)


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
        self,
        xyz: torch.Tensor,
        feats: torch.Tensor | None,
        fps: torch.Tensor | None = None,
        cache: dict | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``cache``: a dict shared by encoders that run on the same sampling plan; the ball
        query of a level (same centres, radius and K) is then computed once."""
        s = self.stage
        if fps is None:
            fps = farthest_point_sample(xyz, s.npoint)  # (B, S)
        centres = gather_points(xyz, fps)  # (B, S, 3)
        key = (id(fps), s.radius, s.nsample)
        nbr = None if cache is None else cache.get(key)
        if nbr is None:
            nbr = ball_query(xyz, centres, s.radius, s.nsample)  # (B, S, K)
            if cache is not None:
                cache[key] = nbr
        out = self.mlp.pool_grouped(xyz, centres, s.radius, feats, nbr)  # (B, S, C')
        return centres, out  # (B, S, 3), (B, S, C')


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

    def forward(
        self, xyz: torch.Tensor, plan: list[torch.Tensor] | None = None, cache: dict | None = None
    ) -> torch.Tensor:
        plan = plan if plan is not None else sampling_plan(xyz, self.stages)
        feats = None
        for sa, fps in zip(self.sa, plan, strict=True):
            xyz, feats = sa(xyz, feats, fps, cache)  # (B, S, 3), (B, S, C)
        return self.proj(feats) + self.pos(xyz)  # (B, T, width)
