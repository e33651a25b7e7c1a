"""scripts/seed_results.py: the `make results` protocol over training seeds (make results-seeds),
with ``mvp train`` / ``mvp results`` stood in for by tests.test_ablations' fake runner."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest
import yaml

from pipeline.errors import MvpError
from tests.conftest import REPO
from tests.test_ablations import fake_runner, paired_metrics

_spec = importlib.util.spec_from_file_location("seed_results", REPO / "scripts" / "seed_results.py")
sr = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(sr)
REAL_RUN = sr.abl._run


def _reference(shift: int = 1) -> dict:
    """A `make results` run: paired_metrics' trials with a label and an oracle row added."""
    run = paired_metrics(shift)
    for groups in run["per_trial"].values():
        for t in groups.values():
            init = np.array(t["c5"]["initial"])
            for name, gain in (("label", 2), ("oracle", 3)):
                c5 = np.minimum(5, init + (np.arange(len(init)) % 2 == 0) * gain)
                t["c5"][name], t["c1"][name] = c5.tolist(), [int(c > 2) for c in c5]
    return run


@pytest.fixture
def workspace(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "params.yaml").write_text("seed: 0\nmodel: {width: 128}\ntrain: {seed: null}\n")
    (tmp_path / "metrics").mkdir()
    (tmp_path / "metrics/results.json").write_text(json.dumps(_reference()))
    (tmp_path / "metrics/train.json").write_text(json.dumps({"test": {"trans_err_cm": 5.0}}))
    return tmp_path


def test_each_seed_is_trained_evaluated_reported_and_resumed(workspace, monkeypatch, capsys):
    calls: list[list[str]] = []
    monkeypatch.setattr(sr.abl, "_run", fake_runner(calls, shift=2))
    assert sr.main(["--seeds", "1", "2", "--set", "train.epochs=1"]) == 0
    assert [c[1] for c in calls] == ["train", "results", "train", "results"]
    for seed in (1, 2):
        p = yaml.safe_load(
            (workspace / f"models/ablations/seed{seed}/full/params.yaml").read_text()
        )
        assert p["train"] == {"seed": seed, "epochs": 1} and p["model"]["width"] == 128
        assert (workspace / f"metrics/ablations/seed{seed}/full.json").is_file()
    assert "--cgn-trials" in calls[1] and calls[1][calls[1].index("--methods") + 1] == (
        "initial,optimized"
    )
    md = (workspace / "reports/seeds.md").read_text()
    assert "| reference | 5.00 |" in md and "| seed 1 | 9.00 |" in md
    summary = json.loads((workspace / "metrics/seeds.json").read_text())
    assert summary["runs"] == ["reference", "seed 1", "seed 2"]
    row = summary["detectors"]["antipodal"]["similar"]
    # the reference gains up to 1 grasp on every third trial, each seed up to 2
    each = np.array(row["each"])
    for shift, got in ((1, each[0]), (2, each[1]), (2, each[2])):
        t = paired_metrics(shift)["per_trial"]["antipodal"]["similar"]["c5"]
        want = 20.0 * np.mean(np.subtract(t["optimized"], t["initial"]))
        assert got == pytest.approx(want, abs=1e-3)
    assert row["gain"]["diff"] == pytest.approx(each.mean(), abs=1e-3)
    assert row["gain"]["low"] < row["gain"]["diff"] < row["gain"]["high"]
    assert row["share_label"]["low"] < row["share_label"]["diff"] < row["share_label"]["high"]
    assert set(summary["detectors"]) == {"antipodal", "tsdf"} and row["trials"] == 120
    calls.clear()
    assert sr.main(["--seeds", "1", "2", "--set", "train.epochs=1"]) == 0
    assert calls == []  # every seed is there: nothing reruns
    assert "seed mean − initial" in capsys.readouterr().out


def test_bad_input_is_refused_before_anything_runs(workspace, monkeypatch):
    calls: list[list[str]] = []
    monkeypatch.setattr(sr.abl, "_run", fake_runner(calls, shift=2))
    with pytest.raises(MvpError, match="train.seed in params.yaml"):
        sr.main(["--seeds", "0", "1"])  # 0 is the reference network's own seed
    with pytest.raises(MvpError, match="distinct seeds"):
        sr.main(["--seeds", "1", "1"])
    with pytest.raises(MvpError, match="give the seeds with --seeds"):
        sr.main(["--seeds", "1", "--set", "train.seed=3"])
    with pytest.raises(MvpError, match="run `make results` first"):
        sr.main(["--seeds", "1", "--reference", "metrics/none.json"])
    assert calls == [] and not (workspace / "models").exists()
    monkeypatch.setattr(sr.abl, "_run", REAL_RUN)  # prints the commands, runs nothing
    assert sr.main(["--seeds", "1", "--dry-run"]) == 0
    assert not (workspace / "models").exists() and not (workspace / "reports").exists()


def test_a_seed_on_other_trials_writes_no_report(workspace, monkeypatch):
    ref = _reference()
    ref["per_trial"]["antipodal"]["similar"]["c5"]["initial"][0] += 1  # another scene
    (workspace / "metrics/results.json").write_text(json.dumps(ref))
    monkeypatch.setattr(sr.abl, "_run", fake_runner([], shift=2))
    with pytest.raises(MvpError, match="not the same trials"):
        sr.main(["--seeds", "1"])
    assert not (workspace / "reports/seeds.md").exists()
    assert not (workspace / "metrics/seeds.json").exists()
