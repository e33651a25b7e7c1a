"""The seed-mean comparison (scripts/seed_compare.py): several
retrained networks per design on the same trials, the seeds' spread in the interval."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import MvpError
from pipeline.metrics import paired_runs, paired_runs_share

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


def _with_ref(run: dict, ref: np.ndarray, name: str = "label") -> dict:
    """``run`` with a network-free reference method (the label's, the oracle's) added."""
    t = run["per_trial"]["antipodal"]["similar"]
    t["c1"][name], t["c5"][name] = [int(x > 0) for x in ref], [int(x) for x in ref]
    return run


def test_one_seed_share_is_the_paired_share(initial):
    b = _design(initial, [0], 9)
    ref = _with_ref(_run(initial, initial), np.clip(initial + 1, 0, 5))
    sh, gains, n = seed_compare.seed_mean_share(
        ref, b, "antipodal", "similar", "label", "optimized"
    )
    want, _ = paired_runs_share(ref, b[0], "antipodal", "similar", "label", "optimized")
    assert n == N and sh.diff == pytest.approx(want.diff)
    assert gains[0] == pytest.approx(want.diff * np.mean(np.clip(initial + 1, 0, 5) - initial) / 5)
    assert sh.low < sh.diff < sh.high


def test_seed_spread_widens_the_share_interval(initial):
    ref = _with_ref(_run(initial, initial), np.clip(initial + 2, 0, 5))
    same = _design(initial, [1, 1, 1], 10)
    spread = [_run(initial, np.clip(initial + k, 0, 5)) for k in (0, 1, 2)]
    s_same, *_ = seed_compare.seed_mean_share(
        ref, same, "antipodal", "similar", "label", "optimized"
    )
    s_spread, g, _ = seed_compare.seed_mean_share(
        ref, spread, "antipodal", "similar", "label", "optimized"
    )
    assert np.ptp(g) > 20
    assert (s_spread.high - s_spread.low) > 2 * (s_same.high - s_same.low)


def test_share_without_a_reference_gain_or_on_other_trials(initial):
    b = _design(initial, [0, 1], 11)
    flat = _with_ref(_run(initial, initial), initial)  # the reference gains nothing
    sh, gains, n = seed_compare.seed_mean_share(
        flat, b, "antipodal", "similar", "label", "optimized"
    )
    assert sh is None and n == N and len(gains) == 2
    other = _with_ref(_run(np.clip(initial + 1, 0, 5), initial), initial + 1)
    with pytest.raises(MvpError, match="not the same trials"):
        seed_compare.seed_mean_share(other, b, "antipodal", "similar", "label", "optimized")
    with pytest.raises(MvpError, match="not in run A"):
        seed_compare.seed_mean_share(b[0], b, "antipodal", "similar", "label", "optimized")


def test_script_prints_shares_from_a_reference_file(initial, tmp_path, capsys):
    paths = []
    for i, run in enumerate(_design(initial, [0, 1], 12)):
        paths.append(tmp_path / f"r{i}.json")
        paths[-1].write_text(json.dumps(run))
    ref = tmp_path / "label.json"
    ref.write_text(json.dumps(_with_ref(_run(initial, initial), np.clip(initial + 2, 0, 5))))
    seed_compare.main(["--b", *map(str, paths), "--share", f"label={ref}"])
    out = capsys.readouterr().out
    assert "share of label's gain" in out and "| antipodal | similar |" in out
    with pytest.raises(MvpError, match="give --a"):
        seed_compare.main(["--b", str(paths[0])])
    with pytest.raises(MvpError, match="cannot read"):
        seed_compare.main(["--b", str(paths[0]), "--share", f"label={tmp_path / 'none.json'}"])


def test_script_gives_no_share_for_the_initial_view(initial, tmp_path, capsys):
    ref = tmp_path / "label.json"
    ref.write_text(json.dumps(_with_ref(_run(initial, initial), np.clip(initial + 2, 0, 5))))
    b = tmp_path / "b.json"
    b.write_text(json.dumps(_design(initial, [1], 13)[0]))
    seed_compare.main(
        ["--a", str(ref), "--method-a", "initial", "--b", str(b), "--share", f"label={ref}"]
    )
    out = capsys.readouterr().out
    assert "B's seed mean (1 run(s)) optimized: share of label's gain" in out
    assert "A's seed mean" not in out


def test_paired_seeds_hold_the_per_seed_difference(initial):
    """Seeds that move both designs alike (B = A's runs plus one grasp on some trials) widen
    the unpaired interval over zero; paired by seed it holds only the per-seed differences."""
    rng = np.random.default_rng(11)
    seed_shift = (-1, 0, 1)  # the training seed moves A's and B's k-th runs together
    a = [_run(initial, np.clip(initial + k, 0, 5)) for k in seed_shift]
    lift = rng.random(N) < 0.3
    b = [_run(initial, np.clip(initial + k + lift, 0, 5)) for k in seed_shift]
    args = ("antipodal", "similar", "optimized", "optimized")
    free, sa, sb, _ = seed_mean_diff(a, b, *args)
    tied, sa2, sb2, _ = seed_mean_diff(a, b, *args, paired=True)
    assert tied.diff == pytest.approx(free.diff)
    assert np.array_equal(sa, sa2) and np.array_equal(sb, sb2)
    assert free.low < 0 < tied.low < tied.diff < tied.high
    assert (tied.high - tied.low) < 0.5 * (free.high - free.low)
    with pytest.raises(MvpError, match="paired-seeds: A has 3 runs and B 2"):
        seed_mean_diff(a, b[:2], *args, paired=True)


def test_script_says_the_seeds_are_paired(initial, tmp_path, capsys):
    paths = []
    for i, run in enumerate(_design(initial, [0, 1], 12) + _design(initial, [0, 1], 13)):
        paths.append(tmp_path / f"r{i}.json")
        paths[-1].write_text(json.dumps(run))
    seed_compare.main(["--a", *map(str, paths[:2]), "--b", *map(str, paths[2:]), "--paired-seeds"])
    assert "paired by seed" in capsys.readouterr().out
    seed_compare.main(["--a", *map(str, paths[:2]), "--b", *map(str, paths[2:])])
    assert "paired by seed" not in capsys.readouterr().out
