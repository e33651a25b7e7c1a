"""Several trained MVPNets of one config answering as one network (docs/ensemble.md).

The members are networks of the same ``model`` config trained apart, e.g. on other
``train.seed`` values over the same samples.  Each sees the same inputs and answers in the
camera frame, so their answers average there: Δt is the members' mean, Δq the normalised mean
of their unit quaternions put on the first member's hemisphere (q and -q are one rotation).
For rotations a few degrees apart that mean is the chordal L2 mean to within a fraction of a
degree; the relook uses Δq only where it keeps a prediction unclamped, and aims at the
estimated centre otherwise.

A checkpoint of an ensemble (``mvp ensemble``) stores each member's weights and the one config
they share; :func:`pipeline.inference.load_model` reads it as it reads one network's.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


class Ensemble(nn.Module):
    """``forward(mask, points, cam_q, obj_rel) -> (Δt (B, 3), Δq (B, 4))`` of the members' mean.

    ``critic_head`` is None: an ensemble regresses the view only (a member's critic scores
    would need a rule of their own to combine)."""

    def __init__(self, members: Sequence[nn.Module]) -> None:
        super().__init__()
        members = list(members)
        if len(members) < 2:
            raise ValueError(f"Ensemble: needs at least 2 members, got {len(members)}")
        first = members[0].cfg
        for i, m in enumerate(members[1:], start=1):
            if m.cfg != first:
                raise ValueError(f"Ensemble: member {i} has another model config than member 0")
        self.members = nn.ModuleList(members)
        self.cfg = first
        self.critic_head = None

    def forward(
        self,
        mask: torch.Tensor | None,
        points: torch.Tensor | None,
        cam_q: torch.Tensor | None = None,
        obj_rel: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        outs = [m(mask, points, cam_q, obj_rel) for m in self.members]
        dt = torch.stack([o[0] for o in outs]).mean(dim=0)  # (B, 3)
        q = torch.stack([o[1] for o in outs])  # (K, B, 4), each unit
        dots = (q * q[:1]).sum(dim=-1, keepdim=True)  # (K, B, 1) against member 0's
        q = torch.where(dots < 0, -q, q)
        return dt, nn.functional.normalize(q.mean(dim=0), dim=-1)

    def for_inference(self) -> Ensemble:
        """Each member's inference copy (:meth:`MVPNet.for_inference`) in a new ensemble."""
        return Ensemble([m.for_inference() for m in self.members]).eval()
