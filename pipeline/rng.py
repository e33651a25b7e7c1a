"""Seeding: the one home of the pipeline's random-stream keys.

Every random draw in the pipeline comes from a generator keyed by *what* it is for, never by
*when* it runs: ``item_rng(seed, stage, *item)`` hashes (stage, item...) with SHA-256 (Python's
``hash()`` is salted per process), so an item draws the same numbers whatever the worker count,
the scheduler or the order the items run in (``tests/test_pipeline_dvc.py`` checks the outputs
do not depend on ``compute.workers``).  Library functions take the generator as an argument;
nothing here or elsewhere seeds a global generator.

:class:`Stream` names the top-level keys.  They are strings on purpose: the hash of a key is what
the stored artifacts were drawn from, so renaming a member is free but changing its *value*
changes every byte of that stage's output.
"""

from __future__ import annotations

import hashlib
from enum import StrEnum
from typing import Any

import numpy as np

#: bits of :func:`stable_int` for item keys (fits a non-negative int64, as numpy seeds want)
ITEM_BITS = 63
#: bits of the score stage's view keys (``view_rng``); kept so ``data/scores`` stays byte-identical
SCORE_BITS = 32


class Stream(StrEnum):
    """The stage keys of :func:`item_rng` (the value is what is hashed; see the module note)."""

    RENDER = "render"  # candidate views of one object: render_object(obj_id)
    SCORE = "score"  # the quality function's draws for one view: view_rng(object_id, k)
    SAMPLES = "samples"  # one training sample's scene, camera and noise: (index, attempt)
    SAMPLES_APPEARANCE = "samples-appearance"  # its lights and colours: (index, attempt)
    SAMPLES_SCENE = "samples-scene"  # samples.label: scene's candidate views: (index, attempt[, k])
    SAMPLES_WALL = "samples-wall"  # samples.wall_share: is this sample a wall pose? (index)
    SPLIT = "split"  # the train/val shard permutation (an item of SAMPLES)
    HOLDOUT = "train-holdout"  # train.holdout_objects: which objects training leaves out
    EVALUATE = "evaluate"  # one evaluation trial / declutter round / bootstrap


def stable_int(*parts: Any, bits: int = ITEM_BITS) -> int:
    """A process-independent ``bits``-bit integer for ``parts`` (strings/ints, joined by "/").

    The SHA-256 digest's first ``ceil(bits / 8)`` bytes, read little-endian, shifted right to
    ``bits`` bits.  ``bits=63`` (the default) is the item key; ``bits=32`` is the score stage's
    older key (the first 4 bytes as they are): both reproduce the keys the stored artifacts were
    drawn from (``tests/test_rng.py`` pins their values).
    """
    if not 1 <= bits <= 256:
        raise ValueError(f"bits={bits}: choose 1..256 (SHA-256 has 256 bits)")
    n_bytes = -(-bits // 8)
    digest = hashlib.sha256("/".join(str(p) for p in parts).encode()).digest()
    return int.from_bytes(digest[:n_bytes], "little") >> (8 * n_bytes - bits)


def item_rng(seed: int, stage: str, *item: Any) -> np.random.Generator:
    """Generator keyed by (seed, stage, item): independent of workers and scheduling order.

    ``stage`` is a :class:`Stream` member (or, for a benchmark's own draws, its own name);
    ``item`` the ids that make the draw unique within the stage (object id, sample index, ...).
    """
    return np.random.default_rng([seed, stable_int(stage, *item)])


def view_rng(seed: int, object_id: str, k: int) -> np.random.Generator:
    """The score stage's generator for view ``k`` of an object: keyed by (seed, "score", object
    id, k) with 32-bit parts (an older layout than :func:`item_rng`'s, kept byte-identical)."""
    return np.random.default_rng(
        [seed, stable_int(Stream.SCORE, bits=SCORE_BITS), stable_int(object_id, bits=SCORE_BITS), k]
    )
