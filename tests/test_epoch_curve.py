"""scripts/epoch_curve.py: the committed training-recipe runs, their table and their figure."""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from pathlib import Path

import pytest

from pipeline.errors import MvpError

SPEC = importlib.util.spec_from_file_location(
    "epoch_curve", Path(__file__).resolve().parents[1] / "scripts" / "epoch_curve.py"
)
epoch_curve = importlib.util.module_from_spec(SPEC)
sys.modules["epoch_curve"] = epoch_curve  # its dataclass looks its module up
SPEC.loader.exec_module(epoch_curve)

DEFAULT = epoch_curve.RECIPES[0]
SMALL = next(r for r in epoch_curve.RECIPES if r.train == "metrics/small8/train.json")


def test_every_listed_run_is_committed():
    for r in epoch_curve.RECIPES:
        for rel in (r.curve, r.train, r.results):
            assert rel is None or (epoch_curve.ROOT / rel).is_file(), rel


def test_the_committed_runs_give_the_docs_figures():
    rows = [(r, epoch_curve.load(r)) for r in epoch_curve.RECIPES]
    by = {r.train: f for r, f in rows}
    assert by["metrics/train.json"]["curve"] == pytest.approx(
        [14.39, 12.72, 11.18, 9.68, 8.82], abs=0.01
    )
    assert by["metrics/bestview6k/train_s0.json"]["curve"][-3:] == pytest.approx(
        [8.16, 7.58, 7.61], abs=0.01
    )
    text = epoch_curve.table(rows)
    # docs/results.md, "A higher learning rate, and smaller inputs for eight epochs"
    assert "+10.1 [+6.8, +13.4]" in text and "+3.4 [-0.2, +7.0]" in text  # − initial
    assert "-1.5 [-4.4, +1.5]" in text and "-1.6 [-5.1, +1.8]" in text  # − the default
    assert "| +0.3 % |" in text  # the smaller inputs' last epoch: flat
    assert "| -8.3 % |" in text  # ... on their first training seed only
    assert "(itself)" in text  # the default is not paired with itself


def test_last_change_is_relative_to_the_epoch_before():
    assert epoch_curve.last_change([10.0, 8.0, 7.6]) == pytest.approx(-0.05)


def test_the_figure_is_written_whole(tmp_path):
    out = tmp_path / "figs" / "epochs.png"
    rows = [(r, epoch_curve.load(r)) for r in (DEFAULT, SMALL)]
    epoch_curve.plot(rows, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in out.parent.iterdir()] == ["epochs.png"]  # no temporary left


def test_a_missing_run_names_its_file(tmp_path):
    r = epoch_curve.Recipe("gone", "metrics/none/curve.tsv", "metrics/none/train.json", None)
    with pytest.raises(MvpError, match="none/curve.tsv"):
        epoch_curve.load(r, root=tmp_path)


def test_a_curve_that_does_not_end_at_its_metrics_is_refused(tmp_path):
    for rel in (SMALL.curve, SMALL.train):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(epoch_curve.ROOT / rel, tmp_path / rel)
    tr = json.loads((tmp_path / SMALL.train).read_text())
    tr["test"]["trans_err_cm"] += 0.5
    (tmp_path / SMALL.train).write_text(json.dumps(tr))
    r = epoch_curve.Recipe("edited", SMALL.curve, SMALL.train, None)
    with pytest.raises(MvpError, match="ends at"):
        epoch_curve.load(r, root=tmp_path)


def test_a_curve_with_a_missing_epoch_is_refused(tmp_path):
    p = tmp_path / "c.tsv"
    p.write_text("step\ttrans_err_cm\n0\t10.0\n2\t9.0\n")
    with pytest.raises(MvpError, match="not 0, 1, 2"):
        epoch_curve.read_curve(p)
