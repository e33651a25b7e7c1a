"""MVPNet (paper §III-C): mask and point encoders -> tokens -> Transformer with [CLS] -> ΔT.

Inputs: ``mask`` (B, 1, M, M) float in {0, 1}, the target's binary mask; ``points`` (B, P, 3)
float, the masked cloud in the camera frame (OpenCV), metres; ``cam_q`` (B, 4), the camera's
orientation in the world, w-x-y-z (needed when ``model.input_frame`` is not ``camera``: the cloud
is then seen, and the adjustment predicted, in a frame built with it; :mod:`pipeline.model.frames`).
Output: ``dt`` (B, 3) metres and ``dq`` (B, 4) unit quaternions w-x-y-z, the adjustment of paper
Eq. 2 in the current camera frame, whatever the input frame.

The cloud is centred on its centroid and scaled by ``POINT_SCALE_M`` before the point encoders
(their radii are shape-relative); the centroid itself (where the object is, which Δt depends on
most) enters the fusion as its own token.  Ablations (§IV-D) come from :class:`ModelConfig`:
``modalities``, ``point_encoders`` (registered in :mod:`pipeline.model.registry`) and ``fusion``.
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn

from pipeline.config import ModelConfig
from pipeline.model.frames import START_QUAT, frame_rotation, from_frame
from pipeline.model.pointnet2 import POINT_SCALE_M, fuse_pointwise_bn, sampling_plan
from pipeline.model.registry import ENCODER_SETS, ONE_TOKEN, POINT_ENCODERS
from pipeline.model.resnet import ResNet18, fuse_resnet_bn, load_backbone


class DP3Encoder(nn.Module):
    """DP3's point encoder (Ze et al. 2024): per-point LayerNorm MLP, max-pool, projection.

    forward(xyz (B, P, 3)) -> one global token (B, 1, width).
    """

    def __init__(self, width: int, channels: tuple[int, ...] = (64, 128, 256)) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c = 3
        for c_out in channels:
            layers += [nn.Linear(c, c_out), nn.LayerNorm(c_out), nn.ReLU(inplace=True)]
            c = c_out
        self.mlp = nn.Sequential(*layers)
        self.proj = nn.Sequential(nn.Linear(c, width), nn.LayerNorm(width))
        self.n_tokens = 1

    def forward(self, xyz: torch.Tensor) -> torch.Tensor:
        f = self.mlp(xyz).amax(dim=1)  # (B, C)
        return self.proj(f).unsqueeze(1)  # (B, 1, width)


def sine_embedding_2d(h: int, w: int, width: int) -> torch.Tensor:
    """DETR's 2D sinusoidal position embedding (Carion et al. 2020) -> (h*w, width)."""
    if width % 4:
        raise ValueError(f"sine_embedding_2d: width {width} must be divisible by 4")
    n = width // 4
    freq = 1.0 / (10000 ** (torch.arange(n, dtype=torch.float32) / n))  # (n,)
    ys = torch.arange(h, dtype=torch.float32)[:, None] * freq  # (h, n)
    xs = torch.arange(w, dtype=torch.float32)[:, None] * freq  # (w, n)
    ey = torch.cat([ys.sin(), ys.cos()], -1)[:, None].expand(h, w, 2 * n)  # (h, w, 2n)
    ex = torch.cat([xs.sin(), xs.cos()], -1)[None].expand(h, w, 2 * n)  # (h, w, 2n)
    return torch.cat([ey, ex], -1).reshape(h * w, width)


class MaskEncoder(nn.Module):
    """ResNet-18 on the mask; each last-stage feature cell is a token (+ 2D sine position)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.backbone = ResNet18(in_channels=1, base_width=cfg.mask_base_width)
        if cfg.backbone_checkpoint:
            load_backbone(self.backbone, cfg.backbone_checkpoint)
        # trained in the default (channels-first) layout: oneDNN's channels-last convolution
        # backward on an AVX2 CPU gave run-to-run different weight gradients for small layers
        # and corrupted the heap (docs/architecture.md, "Training speed"); the inference copy
        # (MVPNet.for_inference) runs channels-last, forward only
        self.channels_last = False
        self.proj = nn.Linear(self.backbone.out_channels, cfg.width)
        self.width = cfg.width
        self._pos: tuple | None = None  # (shape key, sine embedding), not a parameter

    def forward(self, mask: torch.Tensor) -> torch.Tensor:
        if self.channels_last:  # as the weights (MVPNet.for_inference)
            mask = mask.contiguous(memory_format=torch.channels_last)
        f = self.backbone.features(mask)  # (B, 8w, h, w)
        B, C, h, w = f.shape
        tokens = self.proj(f.flatten(2).transpose(1, 2))  # (B, h*w, width)
        key = (h, w, tokens.dtype, tokens.device)
        if self._pos is None or self._pos[0] != key:  # a constant of the feature map's shape
            self._pos = (key, sine_embedding_2d(h, w, self.width).to(tokens))  # (h*w, width)
        return tokens + self._pos[1]  # (B, h*w, width)


class MLP(nn.Module):
    def __init__(self, c_in: int, hidden: int, c_out: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(c_in, hidden), nn.GELU(), nn.Dropout(dropout), nn.Linear(hidden, c_out)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class TransformerFusion(nn.Module):
    """[CLS] + all tokens -> pre-norm Transformer encoder -> the [CLS] output (paper §III-C2)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cls = nn.Parameter(torch.zeros(1, 1, cfg.width))
        nn.init.normal_(self.cls, std=0.02)
        layer = nn.TransformerEncoderLayer(
            cfg.width,
            cfg.heads,
            dim_feedforward=2 * cfg.width,
            dropout=cfg.dropout,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.encoder = nn.TransformerEncoder(
            layer, cfg.layers, norm=nn.LayerNorm(cfg.width), enable_nested_tensor=False
        )

    def forward(self, groups: list[torch.Tensor]) -> torch.Tensor:
        x = torch.cat(groups, dim=1)  # (B, T, width)
        cls = self.cls.expand(x.shape[0], -1, -1)  # (B, 1, width)
        y = self.encoder(torch.cat([cls, x], dim=1))  # (B, 1+T, width)
        return y[:, 0]  # (B, width)


class MLPFusion(nn.Module):
    """Ablation (§IV-D3): mean-pool each token group, concatenate, MLP."""

    def __init__(self, cfg: ModelConfig, n_groups: int) -> None:
        super().__init__()
        self.mlp = MLP(n_groups * cfg.width, 2 * cfg.width, cfg.width, cfg.dropout)

    def forward(self, groups: list[torch.Tensor]) -> torch.Tensor:
        pooled = torch.cat([g.mean(dim=1) for g in groups], dim=-1)  # (B, G*width)
        return self.mlp(pooled)  # (B, width)


#: the critic's candidate offsets are divided by this before its query MLP (views 0.35-0.6 m away)
CRITIC_SCALE_M = 0.5


class CriticHead(nn.Module):
    """``model.critic``: a score for each candidate view, from the fused feature and the
    candidate's offset from the camera and from the cloud's centroid, both in the input frame
    (docs/critic.md).  The scores are relative: training matches them to the scene's quality
    scores after removing each sample's mean (:func:`pipeline.model.loss.critic_loss`).

    forward(z (B, W), views (B, K, 3), centroid (B, 3)) -> (B, K)."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.query = MLP(6, width, width)
        self.score = MLP(2 * width, width, 1)

    def forward(self, z: torch.Tensor, views: torch.Tensor, centroid: torch.Tensor) -> torch.Tensor:
        rel = views - centroid.unsqueeze(1)  # (B, K, 3) from the object, as the robot sees it
        e = self.query(torch.cat([views, rel], dim=-1) / CRITIC_SCALE_M)  # (B, K, W)
        h = torch.cat([z.unsqueeze(1).expand(-1, e.shape[1], -1), e], dim=-1)  # (B, K, 2W)
        return self.score(h).squeeze(-1)  # (B, K)


class MVPNet(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        if cfg.point_encoders not in ENCODER_SETS:
            raise ValueError(
                f"model.point_encoders={cfg.point_encoders!r}: use one of {sorted(ENCODER_SETS)}"
            )
        self.cfg = cfg
        self.mask_encoder = MaskEncoder(cfg) if cfg.use_mask else None
        names = ENCODER_SETS[cfg.point_encoders] if cfg.use_points else ()
        self.point_encoders = nn.ModuleList(
            POINT_ENCODERS[n](cfg.width, cfg.centroids) for n in names
        )
        self.centroid_token = MLP(3, cfg.width, cfg.width) if cfg.use_points else None
        # without points, the camera's orientation in the input frame (its x and y axes there)
        # is one token; with points, the rotated cloud carries it, and a points model's answer in
        # the world then depends only on the world-axis cloud (tests/test_frames.py)
        self.pose_token = MLP(6, cfg.width, cfg.width) if cfg.pose_token else None
        # the sim-only ceiling: the object's true pose relative to the camera, in the input frame
        self.privileged_token = MLP(9, cfg.width, cfg.width) if cfg.privileged_pose else None
        n_groups = (1 if cfg.use_mask else 0) + len(names) + (1 if cfg.use_points else 0)
        n_groups += (1 if cfg.pose_token else 0) + (1 if cfg.privileged_pose else 0)
        # a learned embedding per token group, so fusion can tell mask cells from point tokens
        self.group_embedding = nn.Parameter(torch.zeros(n_groups, cfg.width))
        nn.init.normal_(self.group_embedding, std=0.02)
        if cfg.fusion == "transformer":
            self.fusion: nn.Module = TransformerFusion(cfg)
        else:
            self.fusion = MLPFusion(cfg, n_groups)
        self.head = MLP(cfg.width, cfg.width, 7, cfg.dropout)
        # start at Δt = 0, Δq = identity (camera frame) or a level look along +x (pose frames)
        q0 = START_QUAT if cfg.needs_pose else (1.0, 0.0, 0.0, 0.0)
        with torch.no_grad():
            last = self.head.net[-1]
            last.weight.mul_(0.1)
            last.bias.copy_(torch.tensor([0.0, 0.0, 0.0, *q0]))
        # built last: a model without it draws the same initial weights as before it existed
        self.critic_head = CriticHead(cfg.width) if cfg.critic else None

    def for_inference(self) -> MVPNet:
        """An eval-mode copy for CPU decisions: every BatchNorm folded into the convolution before
        it (``torch.nn.utils.fusion.fuse_conv_bn_eval``; the point encoders' by
        :func:`~pipeline.model.pointnet2.fuse_pointwise_bn`), the mask ResNet's weights channels-last,
        where torch's CPU convolutions are faster at batch 1.  Same outputs up to float rounding
        (tests/test_model.py); ``self`` is left as it is.  Not for training (no BatchNorm left)."""
        net = fuse_pointwise_bn(copy.deepcopy(self).eval())
        if net.mask_encoder is not None:
            net.mask_encoder.backbone = fuse_resnet_bn(net.mask_encoder.backbone).to(
                memory_format=torch.channels_last
            )
            net.mask_encoder.channels_last = True
        return net

    def backbone_parameters(self) -> list[nn.Parameter]:
        """The mask ResNet's parameters (``train.backbone_lr``); empty without the mask."""
        return [] if self.mask_encoder is None else list(self.mask_encoder.backbone.parameters())

    def forward(
        self,
        mask: torch.Tensor | None,
        points: torch.Tensor | None,
        cam_q: torch.Tensor | None = None,
        obj_rel: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``obj_rel`` (B, 9): the object's true pose in the camera frame
        (:func:`pipeline.geometry.object_in_camera`), read only by a ``model.privileged_pose``
        model."""
        z, R, q_r, _ = self.encode(mask, points, cam_q, obj_rel)
        return self.regress(z, R, q_r)

    def forward_critic(
        self,
        mask: torch.Tensor | None,
        points: torch.Tensor,
        cam_q: torch.Tensor | None,
        obj_rel: torch.Tensor | None,
        views: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(Δt, Δq, scores (B, K)) of a ``model.critic`` model from one encoding; ``views``
        (B, K, 3): candidate positions as Eq. 2's Δt, in the current camera frame, metres."""
        if self.critic_head is None:
            raise ValueError("MVPNet.forward_critic: this model has no critic (model.critic)")
        z, R, q_r, centroid = self.encode(mask, points, cam_q, obj_rel)
        if R is not None:
            views = views @ R.transpose(-1, -2)  # (B, K, 3) in the input frame
        dt, dq = self.regress(z, R, q_r)
        return dt, dq, self.critic_head(z, views, centroid)

    def encode(
        self,
        mask: torch.Tensor | None,
        points: torch.Tensor | None,
        cam_q: torch.Tensor | None = None,
        obj_rel: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None, torch.Tensor | None]:
        """(z (B, width) the fused feature, R and q_R the input frame's rotation or None, the
        cloud's centroid (B, 3) in the input frame or None without points)."""
        R = q_r = centroid = None
        if self.cfg.needs_pose:
            if cam_q is None:
                raise ValueError(
                    f"MVPNet(input_frame={self.cfg.input_frame!r}) needs cam_q, the camera's "
                    "world orientation (B, 4)"
                )
            R, q_r = frame_rotation(
                cam_q.to(mask if points is None else points), self.cfg.input_frame
            )
            if points is not None:
                points = points @ R.transpose(-1, -2)  # (B, P, 3) in the input frame
        groups: list[torch.Tensor] = []
        if self.mask_encoder is not None:
            groups.append(self.mask_encoder(mask))  # (B, h*w, width)
        if self.centroid_token is not None:
            centroid = points.mean(dim=1)  # (B, 3) camera frame, metres
            xyz = (points - centroid.unsqueeze(1)) / POINT_SCALE_M  # (B, P, 3) shape-relative
            # one FPS plan per distinct levels; encoders on the same plan share ball queries
            plans: dict[tuple[int, ...], list[torch.Tensor]] = {}
            cache: dict = {}
            for enc in self.point_encoders:
                stages = getattr(enc, "stages", None)
                if stages is None:  # DP3-style MLP: no sampling
                    groups.append(enc(xyz))  # (B, 1, width)
                    continue
                # the plan depends on the levels' centroid counts only (not on their radii or
                # widths): PointNeXt and PointNet++ share it, and so their ball queries
                key = tuple(st.npoint for st in stages)
                if key not in plans:
                    plans[key] = sampling_plan(xyz, stages)
                groups.append(enc(xyz, plans[key], cache))  # (B, T_i, width)
            groups.append(self.centroid_token(centroid).unsqueeze(1))  # (B, 1, width)
        if self.pose_token is not None:
            axes = R[..., :, :2].transpose(-1, -2).reshape(-1, 6)  # camera x, y in the frame
            groups.append(self.pose_token(axes).unsqueeze(1))  # (B, 1, width)
        if self.privileged_token is not None:
            if obj_rel is None:
                raise ValueError("MVPNet(privileged_pose=True) needs obj_rel (B, 9)")
            rel = obj_rel.to(self.group_embedding).reshape(-1, 3, 3)  # rows: p, R[:, 0], R[:, 1]
            if R is not None:
                rel = rel @ R.transpose(-1, -2)  # each row vector into the input frame
            groups.append(self.privileged_token(rel.reshape(-1, 9)).unsqueeze(1))
        groups = [g + e for g, e in zip(groups, self.group_embedding, strict=True)]
        return self.fusion(groups), R, q_r, centroid  # z: (B, width)

    def regress(
        self, z: torch.Tensor, R: torch.Tensor | None, q_r: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The Δt/Δq head on the fused feature, mapped back to the camera frame."""
        out = self.head(z)  # (B, 7)
        dt = out[:, :3]  # (B, 3)
        dq = nn.functional.normalize(out[:, 3:], dim=-1)  # (B, 4)
        if R is not None:  # predicted in the input frame's axes: back to the camera frame
            dt, dq = from_frame(dt, dq, R, q_r)
        return dt, dq


def build_model(cfg: ModelConfig) -> MVPNet:
    """The network of the ``model`` params section (the frozen config is the model's own)."""
    return MVPNet(cfg)


def count_parameters(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


def token_count(cfg: ModelConfig, mask_size: int) -> int:
    """Tokens entering fusion (without [CLS]): mask cells + point tokens + the centroid token
    (+ the camera-pose token of a mask-only model in a non-camera ``input_frame``, + the
    privileged pose token)."""
    cells = math.ceil(mask_size / 32) ** 2 if cfg.use_mask else 0
    cells += (1 if cfg.pose_token else 0) + (1 if cfg.privileged_pose else 0)
    if not cfg.use_points:
        return cells
    pts = sum(1 if n in ONE_TOKEN else cfg.centroids for n in ENCODER_SETS[cfg.point_encoders])
    return cells + pts + 1
