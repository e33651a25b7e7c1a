"""A compact ResNet-18 (He et al. 2016) for the binary target mask (paper §III-C1).

The standard architecture: 7x7/2 stem, 3x3/2 max-pool, four stages of two BasicBlocks
([2, 2, 2, 2]) with widths ``w, 2w, 4w, 8w``, strides 1, 2, 2, 2.  ``base_width=64`` with three input
channels and a 1000-class head reproduces torchvision's ``resnet18`` exactly (11,689,512
parameters, same state-dict keys), so an ImageNet checkpoint loads with :func:`load_backbone`.
MVPNet uses one input channel (the mask) and no head: the last stage's feature cells are its tokens.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from pipeline.errors import MvpError

STAGE_BLOCKS = (2, 2, 2, 2)
STAGE_STRIDES = (1, 2, 2, 2)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with a residual connection (1x1 projection when the shape changes)."""

    def __init__(self, c_in: int, c_out: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.relu = nn.ReLU(inplace=True)
        self.downsample: nn.Module | None = None
        if stride != 1 or c_in != c_out:
            self.downsample = nn.Sequential(
                nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False), nn.BatchNorm2d(c_out)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)  # (B, C_out, H', W')
        y = self.relu(self.bn1(self.conv1(x)))  # (B, C_out, H', W')
        y = self.bn2(self.conv2(y))  # (B, C_out, H', W')
        return self.relu(y + identity)  # (B, C_out, H', W')


class ResNet18(nn.Module):
    """ResNet-18 feature extractor.

    Args:
        in_channels: 1 for the binary mask (3 for an RGB ImageNet model).
        base_width: stem / first-stage width (standard 64); stages are ``w, 2w, 4w, 8w``.
        num_classes: a linear head after global average pooling; ``None`` = feature map only.
    """

    def __init__(self, in_channels: int = 1, base_width: int = 64, num_classes: int | None = None):
        super().__init__()
        w = base_width
        self.out_channels = 8 * w
        self.conv1 = nn.Conv2d(in_channels, w, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(w)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        c_in = w
        for i, (n, stride) in enumerate(zip(STAGE_BLOCKS, STAGE_STRIDES, strict=True)):
            c_out = w * 2**i
            blocks = [
                BasicBlock(c_in if j == 0 else c_out, c_out, stride if j == 0 else 1)
                for j in range(n)
            ]
            self.add_module(f"layer{i + 1}", nn.Sequential(*blocks))
            c_in = c_out
        self.fc = nn.Linear(self.out_channels, num_classes) if num_classes else None
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, C_in, H, W) -> last-stage feature map (B, 8w, H/32, W/32) (ceil)."""
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))  # (B, w, H/4, W/4)
        x = self.layer1(x)  # (B, w, H/4, W/4)
        x = self.layer2(x)  # (B, 2w, H/8, W/8)
        x = self.layer3(x)  # (B, 4w, H/16, W/16)
        return self.layer4(x)  # (B, 8w, H/32, W/32)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f = self.features(x)  # (B, 8w, h, w)
        if self.fc is None:
            return f
        return self.fc(torch.flatten(f.mean(dim=(2, 3)), 1))  # (B, num_classes)


def fuse_resnet_bn(net: ResNet18) -> ResNet18:
    """Fold every BatchNorm of an eval-mode ``net`` into the convolution before it, in place
    (the BatchNorms become ``nn.Identity``).  For inference only."""
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    if net.training:
        raise ValueError("fuse_resnet_bn: call .eval() first (training needs the BatchNorms)")
    net.conv1, net.bn1 = fuse_conv_bn_eval(net.conv1, net.bn1), nn.Identity()
    for block in net.modules():
        if isinstance(block, BasicBlock):
            block.conv1, block.bn1 = fuse_conv_bn_eval(block.conv1, block.bn1), nn.Identity()
            block.conv2, block.bn2 = fuse_conv_bn_eval(block.conv2, block.bn2), nn.Identity()
            if block.downsample is not None:
                conv, bn = block.downsample
                block.downsample = nn.Sequential(fuse_conv_bn_eval(conv, bn), nn.Identity())
    return net


def load_backbone(net: ResNet18, checkpoint: Path | str) -> None:
    """Load a user state dict (e.g. torchvision's ImageNet ``resnet18``) into ``net`` in place.

    A 3-channel stem is summed over its input channels for the 1-channel mask (the usual
    grey-scale adaptation); the classifier ``fc.*`` is ignored when ``net`` has no head.
    """
    path = Path(checkpoint)
    if not path.is_file():
        raise MvpError(
            f"model.backbone_checkpoint: {path} does not exist; give a ResNet-18 state dict "
            "(.pt/.pth) or null to train the mask backbone from scratch"
        )
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for a corrupt/foreign file
        first = str(err).strip().splitlines()[0][:120] if str(err).strip() else type(err).__name__
        raise MvpError(
            f"model.backbone_checkpoint: {path} is not a torch state dict ({first})"
        ) from None
    if isinstance(state, dict) and "state_dict" in state:
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise MvpError(f"model.backbone_checkpoint: {path} holds no state dict")
    own = net.state_dict()
    state = {k.removeprefix("module."): v for k, v in state.items()}
    if net.fc is None:
        state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    stem = state.get("conv1.weight")
    if stem is not None and stem.shape[1] != own["conv1.weight"].shape[1]:
        if own["conv1.weight"].shape[1] != 1:
            raise MvpError(
                f"model.backbone_checkpoint: {path}: stem has {stem.shape[1]} input channels"
            )
        state["conv1.weight"] = stem.sum(dim=1, keepdim=True)
    missing = sorted(set(own) - set(state))
    wrong = sorted(k for k in own if k in state and state[k].shape != own[k].shape)
    if missing or wrong:
        bad = (missing + wrong)[:3]
        raise MvpError(
            f"model.backbone_checkpoint: {path} does not fit a ResNet-18 of base width "
            f"{net.conv1.out_channels} (missing or mis-shaped: {', '.join(bad)}); set "
            "model.mask_base_width to the checkpoint's width (64 for torchvision)"
        )
    net.load_state_dict({k: state[k] for k in own})
