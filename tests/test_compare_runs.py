"""Pairing two runs afterwards: per-trial counts in the metrics, ``metrics.paired_runs`` (which
scripts/compare_runs.py and scripts/ablations.py print) and the script itself."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from pipeline import evaluation as ev
from pipeline.errors import MvpError
from pipeline.evaluation.aggregate import finite
from pipeline.metrics import TrialCounts, paired_runs, paired_runs_share, paired_share
from tests.test_evaluation import setup  # noqa: F401 (fixture)
from tests.test_evaluation_results import _trial

SPEC = importlib.util.spec_from_file_location(
    "compare_runs", Path(__file__).resolve().parents[1] / "scripts" / "compare_runs.py"
)
compare_runs = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(compare_runs)


def _runs(p, shift: int):
    """Two runs on the same 300 trials: B's optimized gains ``shift`` grasps on odd trials."""
    rng = np.random.default_rng(11)
    a, b = [], []
    for t in range(300):
        base = int(rng.integers(0, 4))
        opt = min(5, base + int(rng.integers(0, 2)))
        a.append(_trial("similar", t, {"initial": base, "optimized": opt}, obj=f"o{t % 3}"))
        up = min(5, opt + shift * (t % 2))
        b.append(_trial("similar", t, {"initial": base, "optimized": up}, obj=f"o{t % 3}"))
    return ev.aggregate(a, [], p), ev.aggregate(b, [], p), a, b


def test_per_trial_counts_pair_two_runs(setup):  # noqa: F811
    p, _ = setup(evaluate__detectors=["antipodal"])
    ma, mb, a, b = _runs(p, 1)
    pt = ma["per_trial"]["antipodal"]["similar"]
    assert pt["trial"] == list(range(300)) and pt["object"][:3] == ["o0", "o1", "o2"]
    assert pt["c5"]["optimized"] == [sum(r.views["optimized"].outcomes["antipodal"]) for r in a]
    # through JSON, as the script reads them
    ma, mb = json.loads(json.dumps(finite(ma))), json.loads(json.dumps(finite(mb)))
    d, n = paired_runs(ma, mb, "antipodal", "similar", "optimized", "optimized", 5, 2000)
    c5 = [np.array([sum(r.views["optimized"].outcomes["antipodal"]) for r in rs]) for rs in (a, b)]
    want = 100 * float(np.mean(c5[1] - c5[0])) / 5
    assert n == 300 and d["sr5"].diff == pytest.approx(want)
    assert 0 < d["sr5"].low <= want <= d["sr5"].high
    d0, _ = paired_runs(ma, ma, "antipodal", "similar", "optimized", "optimized", 5, 500)
    assert (d0["sr5"].diff, d0["sr5"].low, d0["sr5"].high) == (0.0, 0.0, 0.0)


def test_runs_on_other_trials_are_refused(setup):  # noqa: F811
    p, _ = setup(evaluate__detectors=["antipodal"])
    ma, mb, _, _ = _runs(p, 0)
    mb["per_trial"]["antipodal"]["similar"]["c5"]["initial"][7] += 1  # another scene
    with pytest.raises(MvpError, match="not the same trials"):
        paired_runs(ma, mb, "antipodal", "similar", "optimized", "optimized", 5, 100)
    with pytest.raises(MvpError, match="not in run"):
        paired_runs(ma, ma, "antipodal", "similar", "optimized", "label", 5, 100)


def _script_argv(setup, tmp_path) -> list[str]:  # noqa: F811
    """compare_runs' argv on two runs written as a.json / b.json (B gains on odd trials)."""
    p, _ = setup(evaluate__detectors=["antipodal"])
    ma, mb, _, _ = _runs(p, 1)
    for name, m in (("a.json", ma), ("b.json", mb)):
        (tmp_path / name).write_text(json.dumps(finite(m)))
    return ["compare_runs", str(tmp_path / "a.json"), str(tmp_path / "b.json")]


def test_the_script_prints_the_paired_table(setup, tmp_path, monkeypatch, capsys):  # noqa: F811
    monkeypatch.setattr("sys.argv", _script_argv(setup, tmp_path))
    compare_runs.main()
    rows = [r for r in capsys.readouterr().out.splitlines() if r.startswith("| antipodal")]
    d, n = paired_runs(
        json.loads((tmp_path / "a.json").read_text()),
        json.loads((tmp_path / "b.json").read_text()),
        "antipodal",
        "similar",
        "optimized",
        "optimized",
        5,
        4000,
    )
    assert rows == [
        f"| antipodal | similar | {d['sr5'].diff:+.1f} [{d['sr5'].low:+.1f}, {d['sr5'].high:+.1f}] "
        f"| {d['sr1'].diff:+.1f} [{d['sr1'].low:+.1f}, {d['sr1'].high:+.1f}] | {n} |"
    ]


def test_the_script_refuses_runs_without_per_trial_counts(setup, tmp_path, monkeypatch):  # noqa: F811
    """A run from before per-trial counts pairs nothing: one clear error, not an empty table."""
    p, _ = setup(evaluate__detectors=["antipodal"])
    ma, _, _, _ = _runs(p, 1)
    old = {k: v for k, v in finite(ma).items() if k != "per_trial"}
    (tmp_path / "old.json").write_text(json.dumps(old))
    (tmp_path / "new.json").write_text(json.dumps(finite(ma)))
    argv = ["compare_runs", str(tmp_path / "old.json"), str(tmp_path / "new.json")]
    monkeypatch.setattr("sys.argv", argv)
    with pytest.raises(MvpError, match="old.json without any"):
        compare_runs.main()


def test_share_of_a_committed_reference(setup):  # noqa: F811
    """B's optimized against A's optimized as the reference: the share paired_share gives on the
    same arrays; a run against itself realises exactly 100 % of its own gain."""
    p, _ = setup(evaluate__detectors=["antipodal"])
    ma, mb, a, b = _runs(p, 1)
    ma, mb = json.loads(json.dumps(finite(ma))), json.loads(json.dumps(finite(mb)))
    sh, n = paired_runs_share(ma, mb, "antipodal", "similar", "optimized", "optimized", 5, 2000)
    c5 = {
        (k, m): np.array([sum(r.views[m].outcomes["antipodal"]) for r in rs])
        for k, rs in (("a", a), ("b", b))
        for m in ("initial", "optimized")
    }
    gain_b = np.mean(c5["b", "optimized"] - c5["a", "initial"])
    gain_a = np.mean(c5["a", "optimized"] - c5["a", "initial"])
    assert n == 300 and sh.diff == pytest.approx(100 * gain_b / gain_a)
    c1 = np.zeros(300, dtype=np.int64)
    want = paired_share(
        *(TrialCounts(c1, c5[k], 5) for k in (("a", "initial"), ("b", "optimized"))),
        TrialCounts(c1, c5["a", "optimized"], 5),
        np.random.default_rng([1, 300]),
        2000,
    )
    assert (sh.diff, sh.low, sh.high) == pytest.approx((want.diff, want.low, want.high))
    assert sh.low < sh.diff < sh.high and sh.diff > 100  # B gains more than A
    same, _ = paired_runs_share(ma, ma, "antipodal", "similar", "optimized", "optimized", 5, 500)
    assert (same.diff, same.low, same.high) == pytest.approx((100.0, 100.0, 100.0))
    with pytest.raises(MvpError, match="'oracle' not in run A"):
        paired_runs_share(ma, mb, "antipodal", "similar", "oracle", "optimized", 5, 100)


def test_the_script_prints_the_share_table(setup, tmp_path, monkeypatch, capsys):  # noqa: F811
    argv = [*_script_argv(setup, tmp_path), "--share", "optimized", "--share", "label"]
    monkeypatch.setattr("sys.argv", argv)
    compare_runs.main()
    out = capsys.readouterr().out
    sh, n = paired_runs_share(
        *(json.loads((tmp_path / f).read_text()) for f in ("a.json", "b.json")),
        "antipodal",
        "similar",
        "optimized",
        "optimized",
        5,
        4000,
    )
    assert f"| antipodal | similar | {sh.diff:.0f} [{sh.low:.0f}, {sh.high:.0f}] | {n} |" in out
    assert "| antipodal | similar | — (A did not run label) | 0 |" in out


_SHARE_SPEC = importlib.util.spec_from_file_location(
    "share_by_trials", Path(__file__).resolve().parents[1] / "scripts" / "share_by_trials.py"
)
share_by_trials = importlib.util.module_from_spec(_SHARE_SPEC)
_SHARE_SPEC.loader.exec_module(share_by_trials)


def _oracle_trials(n: int) -> list:
    rng = np.random.default_rng(5)
    out = []
    for t in range(n):
        base = int(rng.integers(0, 4))
        opt = min(5, base + int(rng.integers(0, 2)))
        orc = min(5, base + int(rng.integers(0, 3)))
        out.append(_trial("similar", t, {"initial": base, "optimized": opt, "oracle": orc}))
    return out


def test_share_by_trials_prefixes_are_the_shorter_runs(setup, tmp_path):  # noqa: F811
    """Each prefix's share and gains are what mvp results reports on that many trials."""
    p, _ = setup(evaluate__detectors=["antipodal"])
    trials = _oracle_trials(240)
    full = json.loads(json.dumps(finite(ev.aggregate(trials, [], p))))
    both = share_by_trials.by_trials(full, [60, 240], bootstrap=500)
    share_by_trials.plot(both, tmp_path / "fig.png", "optimized", "oracle", 80.0)
    assert (tmp_path / "fig.png").stat().st_size > 10_000
    res = both["similar"]
    for row in res["rows"]:
        n = row["trials"]
        short = ev.aggregate(trials[:n], [], p)["ci"]["antipodal"]["similar"]
        assert row["paired"] == n
        assert row["share"][0] == pytest.approx(short["share_oracle"]["share"])
        assert row["optimized_gain"][0] == pytest.approx(short["optimized"]["sr5"]["diff"])
        assert row["oracle_gain"][0] == pytest.approx(short["oracle"]["sr5"]["diff"])
        assert row["share"][1] < row["share"][0] < row["share"][2]
    w = [r["share"][2] - r["share"][1] for r in res["rows"]]
    assert w[1] < w[0]  # four times the trials: a narrower interval
    assert res["needed_for_half_width"] == int(np.ceil(240 * (w[1] / 2 / 10.0) ** 2))
    with pytest.raises(MvpError, match="has 240 trials"):
        share_by_trials.by_trials(full, [241])


def test_share_by_trials_skips_trials_a_method_did_not_run(setup):  # noqa: F811
    p, _ = setup(evaluate__detectors=["antipodal"])
    trials = _oracle_trials(120)
    for t in (3, 50):  # the oracle did not apply there
        del trials[t].views["oracle"]
    run = json.loads(json.dumps(finite(ev.aggregate(trials, [], p))))
    (row,) = share_by_trials.by_trials(run, [120], bootstrap=200)["similar"]["rows"]
    want = ev.aggregate(trials, [], p)["ci"]["antipodal"]["similar"]["share_oracle"]
    assert row["paired"] == 118 == want["trials"]
    assert row["share"][0] == pytest.approx(want["share"])


def test_share_by_trials_joins_a_run_and_its_continuation(setup):  # noqa: F811
    """Trials 0..149 and a --first-trial 150 run read as the 240-trial run; overlaps refused."""
    p, _ = setup(evaluate__detectors=["antipodal"])
    trials = _oracle_trials(240)

    def run(ts):
        return json.loads(json.dumps(finite(ev.aggregate(ts, [], p))))

    whole = share_by_trials.by_trials(run(trials), [100, 240], bootstrap=300)
    # the continuation first: order of the files does not matter
    parts = share_by_trials.join([run(trials[150:]), run(trials[:150])])
    assert share_by_trials.by_trials(parts, [100, 240], bootstrap=300) == whole
    with pytest.raises(MvpError, match="share trials"):
        share_by_trials.join([run(trials[:150]), run(trials[100:])])
    with pytest.raises(MvpError, match="trials are not 0..n-1"):
        share_by_trials.by_trials(run(trials[150:]), [10])
    fewer = [_trial("similar", t, {"initial": 1, "optimized": 2}) for t in range(150, 160)]
    with pytest.raises(MvpError, match="same --methods"):
        share_by_trials.join([run(trials[:150]), run(fewer)])


def test_share_by_trials_writes_joined_counts_that_compare_runs_pairs(setup, tmp_path):  # noqa: F811
    """--joined: the pieces' counts as one run's, which compare_runs pairs with another run."""
    import subprocess
    import sys

    p, _ = setup(evaluate__detectors=["antipodal"])
    trials = _oracle_trials(200)
    paths = []
    for k, part in enumerate((trials[:120], trials[120:])):
        paths.append(tmp_path / f"part{k}.json")
        paths[-1].write_text(json.dumps(finite(ev.aggregate(part, [], p))))
    script = Path(__file__).resolve().parents[1] / "scripts" / "share_by_trials.py"
    out = tmp_path / "joined.json"
    res = subprocess.run(
        [sys.executable, str(script), *map(str, paths), "--joined", str(out)],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    joined = json.loads(out.read_text())
    assert "--joined" in joined["command"]
    whole = finite(ev.aggregate(trials, [], p))
    d, n = paired_runs(joined, whole, "antipodal", "similar", "optimized", "optimized", 5, 200)
    assert n == 200 and (d["sr5"].diff, d["sr5"].low, d["sr5"].high) == (0.0, 0.0, 0.0)
    sh, _ = paired_runs_share(joined, whole, "antipodal", "similar", "oracle", "optimized", 5, 300)
    want = ev.aggregate(trials, [], p)["ci"]["antipodal"]["similar"]["share_oracle"]["share"]
    assert sh.diff == pytest.approx(want)
    res = subprocess.run(
        [sys.executable, str(script), str(paths[0])], capture_output=True, text=True
    )
    assert res.returncode == 1 and "give --n" in res.stderr
