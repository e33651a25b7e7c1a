"""Point encoders: the one registry (no torch at import, so ``pipeline.config`` can read it).

Two tables, both keyed by name:

* :data:`POINT_ENCODERS`: encoder name -> factory ``(width, centroids) -> nn.Module`` mapping the
  normalised cloud (B, P, 3) to tokens (B, T, width): T = ``centroids`` for set-abstraction
  encoders, 1 for the encoders in :data:`ONE_TOKEN` (a global max-pool);
* :data:`POINT_ENCODER_SETS`: the values of ``model.point_encoders`` -> the encoders combined
  (paper Tables IV-VI) and, for the ablation study, the row it is in ``scripts/ablations.py``.

Everything else is derived: :data:`ENCODER_SETS`, the ``Literal`` that validates
``model.point_encoders`` in :class:`pipeline.config.ModelConfig`, and the encoder rows of the
ablation tables (``tests/test_model.py`` checks they agree and that every entry builds).  Adding a
point encoder = one factory here + one set naming it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from torch import nn


def _pointnet2(width: int, centroids: int) -> nn.Module:
    from pipeline.model.pointnet2 import PointNet2Encoder

    return PointNet2Encoder(width, centroids)


def _pointnext(width: int, centroids: int) -> nn.Module:
    from pipeline.model.pointnext import PointNeXtEncoder

    return PointNeXtEncoder(width, centroids)


def _dp3_mlp(width: int, centroids: int) -> nn.Module:
    from pipeline.model.mvpnet import DP3Encoder

    return DP3Encoder(width)


# name -> factory(width, centroids); every entry is built by tests/test_model.py
POINT_ENCODERS: dict[str, Callable[[int, int], nn.Module]] = {
    "pointnet2": _pointnet2,
    "pointnext": _pointnext,
    "dp3_mlp": _dp3_mlp,
}
#: encoders that emit one global token instead of one per centroid
ONE_TOKEN: frozenset[str] = frozenset({"dp3_mlp"})


@dataclass(frozen=True)
class Ablation:
    """Where a point-encoder set is a row of the ablation tables (``scripts/ablations.py``)."""

    axis: str  # "point_encoders" (Tables IV-V) or "architecture" (Tables VI-VII)
    variant: str  # the DVC experiment's id
    label: str  # the table's row label


@dataclass(frozen=True)
class EncoderSet:
    encoders: tuple[str, ...]  # names in POINT_ENCODERS, in token order
    ablation: Ablation | None = None  # None: the full model (every table's first row)


# model.point_encoders -> the encoders it combines; the first is the default (the paper's model)
POINT_ENCODER_SETS: dict[str, EncoderSet] = {
    "pointnext_pointnet2": EncoderSet(("pointnext", "pointnet2")),
    "pointnext": EncoderSet(
        ("pointnext",), Ablation("architecture", "no_pointnet2", "w/o PointNet++")
    ),
    "pointnet2": EncoderSet(
        ("pointnet2",), Ablation("architecture", "no_pointnext", "w/o PointNeXt")
    ),
    "pointnet2_mlp": EncoderSet(
        ("pointnet2", "dp3_mlp"),
        Ablation("point_encoders", "pointnet2_mlp", "PointNet++ + LayerNorm MLP"),
    ),
    "pointnext_mlp": EncoderSet(
        ("pointnext", "dp3_mlp"),
        Ablation("point_encoders", "pointnext_mlp", "PointNeXt + LayerNorm MLP"),
    ),
}
DEFAULT_POINT_ENCODERS = next(iter(POINT_ENCODER_SETS))

# model.point_encoders -> encoder names (paper Tables IV-VI)
ENCODER_SETS: dict[str, tuple[str, ...]] = {k: s.encoders for k, s in POINT_ENCODER_SETS.items()}

_unknown = {e for s in ENCODER_SETS.values() for e in s} - set(POINT_ENCODERS)
if _unknown:  # a typo here would otherwise surface only when such a model is built
    raise RuntimeError(f"POINT_ENCODER_SETS names unregistered encoders {sorted(_unknown)}")
