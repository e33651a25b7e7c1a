"""PointNeXt (Qian et al. 2022): set abstraction + inverted-residual MLP blocks (paper §III-C1).

A stem lifts every point to ``C0`` features; each stage downsamples with a set abstraction
(:class:`pipeline.model.pointnet2.SetAbstraction`, relative xyz normalised by the radius) and then
refines with ``InvResMLP`` blocks: local aggregation over a ball (group, one MLP layer, max-pool),
an inverted bottleneck (C -> 4C -> C) and a residual connection.  The last stage's centroids are
the tokens.  Coordinates arrive centred and scaled (see ``POINT_SCALE_M``).
"""

from __future__ import annotations

import torch
from torch import nn

from pipeline.model.pointnet2 import (
    CentroidEmbedding,
    PointwiseMLP,
    SAStage,
    SetAbstraction,
    ball_query,
    sampling_plan,
    shared_mlp,
)


class InvResMLP(nn.Module):
    """PointNeXt's block: local aggregation + pointwise inverted bottleneck, residual."""

    def __init__(self, channels: int, radius: float, nsample: int, expansion: int = 4) -> None:
        super().__init__()
        self.radius, self.nsample = radius, nsample
        self.aggregate = shared_mlp([3 + channels, channels])
        self.pointwise = PointwiseMLP(
            nn.Conv1d(channels, expansion * channels, 1, bias=False),
            nn.BatchNorm1d(expansion * channels),
            nn.ReLU(inplace=True),
            nn.Conv1d(expansion * channels, channels, 1, bias=False),
            nn.BatchNorm1d(channels),
        )
        self.act = nn.ReLU(inplace=True)

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        nbr = ball_query(xyz, xyz, self.radius, self.nsample)  # (B, S, K)
        y = self.aggregate.pool_grouped(xyz, xyz, self.radius, feats, nbr)  # (B, S, C)
        y = self.pointwise(y)  # (B, S, C)
        return self.act(y + feats)  # (B, S, C)


def default_stages(centroids: int) -> tuple[SAStage, SAStage]:
    """Two stages, as in PointNet++ here, so both encoders' tokens sit on comparable centroids."""
    return (
        SAStage(npoint=4 * centroids, radius=0.2, nsample=16, channels=(64,)),
        SAStage(npoint=centroids, radius=0.4, nsample=16, channels=(128,)),
    )


class PointNeXtEncoder(nn.Module):
    """PointNeXt encoder: stem -> [SA -> InvResMLP x blocks] per stage -> tokens.

    forward(xyz (B, P, 3) centred and scaled) -> tokens (B, centroids, width).
    """

    def __init__(
        self,
        width: int,
        centroids: int,
        stages: tuple[SAStage, ...] | None = None,
        stem_width: int = 32,
        blocks: int = 1,
    ) -> None:
        super().__init__()
        stages = stages or default_stages(centroids)
        self.stem = PointwiseMLP(
            nn.Conv1d(3, stem_width, 1, bias=False),
            nn.BatchNorm1d(stem_width),
            nn.ReLU(inplace=True),
        )
        self.sa = nn.ModuleList()
        self.blocks = nn.ModuleList()
        c = stem_width
        for st in stages:
            self.sa.append(SetAbstraction(st, c))
            c = self.sa[-1].out_channels
            self.blocks.append(
                nn.ModuleList(InvResMLP(c, 2 * st.radius, st.nsample) for _ in range(blocks))
            )
        self.proj = nn.Linear(c, width)
        self.pos = CentroidEmbedding(width)
        self.stages = tuple(stages)
        self.n_tokens = stages[-1].npoint

    def forward(
        self, xyz: torch.Tensor, plan: list[torch.Tensor] | None = None, cache: dict | None = None
    ) -> torch.Tensor:
        plan = plan if plan is not None else sampling_plan(xyz, self.stages)
        feats = self.stem(xyz)  # (B, P, C0)
        for sa, blocks, fps in zip(self.sa, self.blocks, plan, strict=True):
            xyz, feats = sa(xyz, feats, fps, cache)  # (B, S, 3), (B, S, C)
            for block in blocks:
                feats = block(xyz, feats)  # (B, S, C)
        return self.proj(feats) + self.pos(xyz)  # (B, T, width)
