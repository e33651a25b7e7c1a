"""pipeline.rng reproduces the keys every stored artifact was drawn from (before it was one module,
render.py held the 63-bit hash and scoring.py a 32-bit one): a changed key changes every byte."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from pipeline.rng import Stream, item_rng, stable_int, view_rng


def _old_render_stable_int(*parts) -> int:  # pipeline/render.py before pipeline.rng
    h = hashlib.sha256("/".join(str(p) for p in parts).encode()).digest()
    return int.from_bytes(h[:8], "little") >> 1


def _old_scoring_stable_int(text: str) -> int:  # pipeline/scoring.py before pipeline.rng
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little")


KEYS = [("render", "obj_000"), ("samples", 17, 3), ("samples-appearance", 0, 0), ("evaluate",)]
KEYS += [("samples", "split"), ("evaluate", "similar", 4, "detect", "antipodal", "initial")]


@pytest.mark.parametrize("parts", KEYS)
def test_item_keys_are_the_old_63_bit_hash(parts):
    assert stable_int(*parts) == _old_render_stable_int(*parts) < 2**63


@pytest.mark.parametrize("text", ["score", "obj_000", "ycb/003_cracker_box", ""])
def test_score_keys_are_the_old_32_bit_hash(text):
    assert stable_int(text, bits=32) == _old_scoring_stable_int(text) < 2**32


def test_pinned_values():
    # literal values, so a change to the hashing itself (not only to both sides) fails too
    assert stable_int("render", "obj_000") == 8455857138765924811
    assert stable_int("score", bits=32) == 2562160037


def test_stream_members_hash_as_their_old_strings():
    old = {"render", "score", "samples", "samples-appearance", "split", "evaluate"}
    new = {
        "samples-scene",  # session 27: samples.label: scene's candidate views
        "samples-wall",  # session 35: samples.wall_share's choice of the wall-pose samples
        "train-holdout",  # session 46: train.holdout_objects' choice of the held-out objects
    }
    assert {s.value for s in Stream} == old | new
    for s in Stream:
        assert str(s) == s.value and stable_int(s, 1) == _old_render_stable_int(s.value, 1)


def test_generators_match_the_old_keying():
    a = item_rng(0, Stream.RENDER, "obj_000").random(4)
    b = np.random.default_rng([0, _old_render_stable_int("render", "obj_000")]).random(4)
    assert np.array_equal(a, b)
    old = [0, _old_scoring_stable_int("score"), _old_scoring_stable_int("obj_000"), 7]
    assert np.array_equal(view_rng(0, "obj_000", 7).random(4), np.random.default_rng(old).random(4))


def test_bits_out_of_range_is_refused():
    with pytest.raises(ValueError, match="bits=0"):
        stable_int("x", bits=0)
