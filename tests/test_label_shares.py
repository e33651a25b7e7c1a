"""scripts/label_shares.py: each label design's share of the oracle's gain, and its networks'."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from pipeline.errors import MvpError

SPEC = importlib.util.spec_from_file_location(
    "label_shares", Path(__file__).resolve().parents[1] / "scripts" / "label_shares.py"
)
label_shares = importlib.util.module_from_spec(SPEC)
sys.modules["label_shares"] = label_shares  # its dataclass looks its module up
SPEC.loader.exec_module(label_shares)


def _one(design: str, method: str, results: str | None = None):
    return next(
        s
        for s in label_shares.SHARES
        if s.design == design and s.method == method and results in (None, s.results)
    )


def test_the_committed_runs_give_the_docs_figures():
    # docs/admissible_labels.md: the labels' novel shares 64 / 94 / 81 %
    for design, method, novel in (
        ("eq1", "label", 64),
        ("eq1_admissible", "label_admissible", 94),
        ("eq1_nearest", "label_nearest", 81),
    ):
        f = label_shares.load(_one(design, method))
        assert f["novel"].diff == pytest.approx(novel, abs=0.5)
        assert f["novel"].low < f["novel"].diff < f["novel"].high
    net = _one("eq1_nearest", "optimized", "metrics/nearest/results_s1.json")
    f = label_shares.load(net)
    assert f["similar"].diff == pytest.approx(52, abs=0.5)  # seed 1: 52 / 8 %
    assert "| eq1_nearest | 6k, seed 1 | metrics/nearest/results_s1.json | 52 [" in (
        label_shares.table([(net, f)])
    )


def test_every_listed_run_is_committed_and_every_design_has_its_label():
    for s in label_shares.SHARES:
        assert (label_shares.ROOT / s.results).is_file(), s.results
    labels = {s.design for s in label_shares.SHARES if s.method != "optimized"}
    assert labels == set(label_shares.DESIGNS)


def test_the_figure_is_written_whole(tmp_path):
    out = tmp_path / "figs" / "shares.png"
    rows = [(s, label_shares.load(s)) for s in label_shares.SHARES[:4]]
    label_shares.plot(rows, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in out.parent.iterdir()] == ["shares.png"]  # no temporary left


def test_a_missing_run_names_its_file(tmp_path):
    s = label_shares.Share("eq1", "gone", "metrics/none/results.json", "optimized")
    with pytest.raises(MvpError, match="results.json: missing"):
        label_shares.load(s, root=tmp_path)
