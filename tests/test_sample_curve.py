"""scripts/sample_curve.py: the committed sample-count runs, their table and their figure."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from pipeline.errors import MvpError

SPEC = importlib.util.spec_from_file_location(
    "sample_curve", Path(__file__).resolve().parents[1] / "scripts" / "sample_curve.py"
)
sample_curve = importlib.util.module_from_spec(SPEC)
sys.modules["sample_curve"] = sample_curve  # its dataclass looks its module up
SPEC.loader.exec_module(sample_curve)

SIX_K = next(r for r in sample_curve.RUNS if r.train == "metrics/bestview6k/train_s0.json")
TEN_K = next(r for r in sample_curve.RUNS if r.train == "metrics/bestview10k/train.json")


def test_the_committed_runs_give_the_readme_figures():
    f = sample_curve.load(SIX_K)
    assert f["n_train"] == 5400 and f["test_cm"] == pytest.approx(7.61, abs=0.01)
    # docs/results.md's "6000 samples, two training seeds": − initial +11.8 [+8.4, +15.2] / +4.2
    text = sample_curve.table([(SIX_K, f)])
    assert "+11.8 [+8.4, +15.2]" in text and "+4.2 [+0.6, +7.8]" in text


def test_every_listed_run_is_committed():
    for run in sample_curve.RUNS:
        for rel in (run.train, run.results):
            assert (sample_curve.ROOT / rel).is_file(), rel


def test_the_figure_is_written_whole(tmp_path):
    out = tmp_path / "figs" / "samples.png"
    rows = [(r, sample_curve.load(r)) for r in (SIX_K, TEN_K)]
    sample_curve.plot(rows, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in out.parent.iterdir()] == ["samples.png"]  # no temporary left


def test_a_missing_run_names_its_file(tmp_path):
    run = sample_curve.Run(
        "gone", "metrics/none/train.json", "metrics/none/results.json", 8, "epyc"
    )
    with pytest.raises(MvpError, match="none/train.json"):
        sample_curve.load(run, root=tmp_path)
