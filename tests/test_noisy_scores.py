"""scripts/noisy_scores.py: a scores store with luck added that the observation does not show."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from scripts import noisy_scores as ns

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "noisy_scores.py"


def test_noise_scales_with_the_objects_spread_and_is_seeded():
    scores = np.linspace(0.0, 1.0, 20_000)
    np.testing.assert_array_equal(ns.add_noise(scores, 0.0, np.random.default_rng(1)), scores)
    noisy = ns.add_noise(scores, 0.88, np.random.default_rng(1))
    assert abs((noisy - scores).std() / scores.std() - 0.88) < 0.02
    # signal's share of the noisy scores' variance: 1 / (1 + 0.88^2) = 0.56
    assert abs(np.corrcoef(noisy, scores)[0, 1] ** 2 - 1 / (1 + 0.88**2)) < 0.02
    again = ns.add_noise(scores, 0.88, np.random.default_rng(1))
    np.testing.assert_array_equal(noisy, again)
    flat = ns.add_noise(np.full(5, 0.3), 2.0, np.random.default_rng(0))
    np.testing.assert_array_equal(flat, np.full(5, 0.3))  # no spread, no noise


def test_repeat_correlation():
    rng = np.random.default_rng(0)
    true = rng.normal(size=4000)
    raw = np.c_[true + rng.normal(size=4000), true + rng.normal(size=4000)]
    assert abs(ns.repeat_correlation(raw) - 0.5) < 0.05  # signal variance 1 of 2
    assert ns.repeat_correlation(raw[:, :1]) is None
    assert ns.repeat_correlation(np.c_[np.zeros(5), np.arange(5.0)]) is None


def test_a_negative_noise_is_refused_before_anything_is_written(tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, str(SCRIPT), "--scores", str(tmp_path / "s"), "--out", str(out)]
    done = subprocess.run([*cmd, "--noise", "-1"], capture_output=True, text=True)
    assert done.returncode != 0 and "--noise -1" in done.stderr and not out.exists()
