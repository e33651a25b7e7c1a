"""The training loss (paper Eq. 3): L = ||t̂ − t||² + λ · 2·acos(|⟨q̂, q⟩|), and a
``model.critic`` head's (:func:`critic_loss`, docs/critic.md).

``|⟨q̂, q⟩|`` makes q and −q the same rotation.  acos has an infinite derivative at 1, so the dot
product is clamped to ``1 − DOT_EPS`` first: the gradient stays finite (at most
1/sqrt(1 − (1 − ε)²) ≈ 707 for ε = 1e-6).  The clamp's floor 2·acos(1 − ε) ≈ 2.8e-3 rad is
subtracted (a constant: gradients unchanged) so a perfect prediction has loss exactly 0.
"""

from __future__ import annotations

import math

import torch

DOT_EPS = 1e-6
_ROT_FLOOR = 2.0 * math.acos(1.0 - DOT_EPS)


def geodesic_angle(q_hat: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """q_hat, q: (B, 4) unit quaternions w-x-y-z -> (B,) angle in radians (metric, no gradient use)."""
    dot = (q_hat * q).sum(-1).abs().clamp(max=1.0)  # (B,)
    return 2.0 * torch.acos(dot)


def rotation_loss(q_hat: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Mean clamped geodesic angle (rad), 0 for q̂ = ±q, finite gradient everywhere."""
    dot = (q_hat * q).sum(-1).abs().clamp(max=1.0 - DOT_EPS)  # (B,)
    return (2.0 * torch.acos(dot) - _ROT_FLOOR).mean()


def translation_loss(t_hat: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Mean over the batch of the squared L2 error (metres²); t_hat, t: (B, 3)."""
    return (t_hat - t).square().sum(-1).mean()


def mvp_loss(
    t_hat: torch.Tensor, q_hat: torch.Tensor, t: torch.Tensor, q: torch.Tensor, lambda_rot: float
) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss (scalar tensor) and its parts as floats for logging."""
    lt = translation_loss(t_hat, t)
    lr = rotation_loss(q_hat, q)
    total = lt + lambda_rot * lr
    return total, {
        "loss": float(total.detach()),
        "loss_trans": float(lt.detach()),
        "loss_rot": float(lr.detach()),
    }


def critic_loss(s_hat: torch.Tensor, s: torch.Tensor, scale2: float) -> torch.Tensor:
    """A critic's candidate scores ``s_hat`` (B, K) against the scene's quality scores ``s``
    (B, K): the mean squared error after removing each sample's mean from both (only the order
    of a sample's views matters to the choice, and a scene's overall level is not what the head
    should spend itself on), divided by ``scale2``, the training split's mean within-sample
    variance of ``s``: 1 is a constant predictor, 0 a perfect one."""
    d = (s_hat - s_hat.mean(-1, keepdim=True)) - (s - s.mean(-1, keepdim=True))
    return d.square().mean() / scale2
