"""The seed-mean comparison (scripts/seed_compare.py): several
retrained networks per design on the same trials, the seeds' spread in the interval."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import MvpError
from pipeline.metrics import paired_runs

SPEC = importlib.util.spec_from_file_location(
    "seed_compare", Path(__file__).resolve().parents[1] / "scripts" / "seed_compare.py"
)
seed_compare = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(seed_compare)
seed_mean_diff = seed_compare.seed_mean_diff

N = 400


def _run(initial: np.ndarray, opt: np.ndarray) -> dict:
    """A metrics dict with per_trial counts for one detector and group (c1 = c5 > 0)."""
    t = {
        "trial": list(range(N)),
        "object": [f"o{i % 4}" for i in range(N)],
        "c1": {"initial": [int(x > 0) for x in initial], "optimized": [int(x > 0) for x in opt]},
        "c5": {"initial": [int(x) for x in initial], "optimized": [int(x) for x in opt]},
    }
    return {"per_trial": {"antipodal": {"similar": t}}}


def _design(initial: np.ndarray, shifts: list[int], seed: int) -> list[dict]:
    """One run per 'training seed': optimized = initial + noise + the seed's shift, in 0..5."""
    rng = np.random.default_rng(seed)
    return [_run(initial, np.clip(initial + rng.integers(0, 2, N) + s, 0, 5)) for s in shifts]


@pytest.fixture
def initial() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 4, N)


def test_one_seed_each_is_the_paired_difference(initial):
    a, b = _design(initial, [0], 1), _design(initial, [1], 2)
    d, sa, sb, n = seed_mean_diff(a, b, "antipodal", "similar", "optimized", "optimized")
    ref, _ = paired_runs(a[0], b[0], "antipodal", "similar", "optimized", "optimized")
    assert n == N and d.diff == pytest.approx(ref["sr5"].diff)
    assert sb[0] - sa[0] == pytest.approx(d.diff)
    assert d.low < d.diff < d.high


def test_seed_spread_widens_the_interval(initial):
    a = _design(initial, [0, 0, 0], 3)
    same = _design(initial, [0, 0, 0], 4)
    spread = [_run(initial, np.clip(initial + k, 0, 5)) for k in (-1, 0, 1)]  # mean shift ~0
    d_same, *_ = seed_mean_diff(a, same, "antipodal", "similar", "optimized", "optimized")
    d_spread, _, sb, _ = seed_mean_diff(a, spread, "antipodal", "similar", "optimized", "optimized")
    assert np.ptp(sb) > 20  # the three 'seeds' differ by whole grasps
    assert (d_spread.high - d_spread.low) > 2 * (d_same.high - d_same.low)
    assert d_spread.low < d_spread.diff < d_spread.high


def test_other_trials_are_refused(initial):
    a, b = _design(initial, [0], 5), _design(initial, [0, 1], 6)
    b[1]["per_trial"]["antipodal"]["similar"]["c5"]["initial"][3] += 1  # another scene
    with pytest.raises(MvpError, match="not the same trials"):
        seed_mean_diff(a, b, "antipodal", "similar", "optimized", "optimized")
    with pytest.raises(MvpError, match="at least one run"):
        seed_mean_diff(a, [], "antipodal", "similar", "optimized", "optimized")


def test_script_prints_each_run_and_the_difference(initial, tmp_path, capsys):
    paths = []
    for i, run in enumerate(_design(initial, [0, 0], 7) + _design(initial, [1], 8)):
        paths.append(tmp_path / f"r{i}.json")
        paths[-1].write_text(json.dumps(run))
    seed_compare.main(["--a", str(paths[0]), str(paths[1]), "--b", str(paths[2])])
    out = capsys.readouterr().out
    assert "| antipodal | similar |" in out and f"| {N} |" in out
    assert "B has one run" in out and "A has one run" not in out
