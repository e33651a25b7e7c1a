"""scripts/training_budget.py: 2, 5 and 8 epochs and the 11k store for 3, over training seeds,
from the committed runs."""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from pathlib import Path

import pytest

from pipeline.errors import MvpError

SPEC = importlib.util.spec_from_file_location(
    "training_budget", Path(__file__).resolve().parents[1] / "scripts" / "training_budget.py"
)
training_budget = importlib.util.module_from_spec(SPEC)
sys.modules["training_budget"] = training_budget
SPEC.loader.exec_module(training_budget)


@pytest.fixture(scope="module")
def figures():
    return training_budget.load(boot=4000)


def _committed():
    return [p for by in training_budget.RUNS.values() for p in by.values()] + list(
        training_budget.SHARES.values()
    )


def test_every_listed_run_is_committed():
    for rel in _committed():
        assert (training_budget.ROOT / rel).is_file(), rel


#: what each design's params say: train.epochs, samples.count
RECIPES = {"2 epochs": (2, 6000), "8 epochs": (8, 6000), "11k samples, 3 epochs": (3, 11000)}


def test_the_runs_are_the_recipes_they_are_listed_as():
    """Each run's params (beside its results) say its epochs, its store's size and its seed."""
    import yaml

    assert set(RECIPES) == set(training_budget.RUNS) - {training_budget.BASE}
    for design, (epochs, count) in RECIPES.items():
        for seed, rel in training_budget.RUNS[design].items():
            params = yaml.safe_load(
                (training_budget.ROOT / rel.replace("results.json", "params.yaml")).read_text()
            )
            assert params["train"]["epochs"] == epochs, rel
            assert params["samples"]["count"] == count, rel
            assert (params["train"]["seed"] or 0) == seed, rel  # null: the global seed, 0


def test_the_committed_runs_give_the_docs_figures(figures):
    """docs/results.md, "2, 5 and 8 epochs, and 152 samples per object, ..."."""
    text = training_budget.table(figures)
    assert "| 8 epochs | similar | 0, 1, 2, 3 |" in text
    assert "+0.9 / +0.5 / +2.9 / +1.4 | +1.4 [-0.5, +3.3] |" in text  # 8 epochs, similar
    assert "-2.4 / -0.0 / -1.7 / -2.0 | -1.5 [-3.3, +0.3] |" in text  # 8 epochs, novel
    assert "-2.1 / -3.4 / -0.0 / -1.7 | -1.8 [-4.0, +0.3] |" in text  # 2 epochs, similar
    assert "-0.5 / +0.0 / -0.5 / -4.4 | -1.3 [-3.7, +0.8] |" in text  # 2 epochs, novel
    assert "-5.0 / -0.5 / -0.3 / -2.1 | -2.0 [-4.1, +0.1] |" in text  # 11k for 3, similar
    assert "-2.9 / +0.1 / -1.4 / -3.5 | -1.9 [-3.8, -0.1] |" in text  # 11k for 3, novel
    assert "| 8 epochs | similar | 82 [70, 97] | 81 [67, 97] |" in text
    assert "| 5 epochs (the default) | similar | 71 [57, 87] | 70 [55, 88] |" in text
    assert "| 8 epochs | similar | 23 / 40 of 65 | 0.043 |" in text  # broad: most objects gain
    assert "| 8 epochs | novel | 13 / 5 of 18 | 0.096 |" in text


def _run(objects: list[str], c5: list[int | None]) -> dict:
    t = {"trial": list(range(len(c5))), "object": objects, "c5": {"optimized": c5}}
    return {"per_trial": {"antipodal": {"similar": t}}}


def test_by_object_counts_objects_and_pairs_the_seeds():
    objs = ["a", "a", "b", "b", "c", "c"]
    a = [_run(objs, [3, 3, 2, 2, 4, 4]), _run(objs, [1, 1, 1, 1, 1, 1])]
    # seed 0: a loses 2, b gains 1, c level; seed 1: a gains 1 -> a's pooled mean is below zero
    b = [_run(objs, [1, 3, 3, 2, 4, 4]), _run(objs, [2, 1, 1, 1, 1, 1])]
    below, above, n, p = training_budget.by_object(a, b, "similar")
    assert (below, above, n) == (1, 1, 3)
    assert p == pytest.approx(1.0)  # one below, one above, c level: nothing to say
    b[1] = _run(objs[:5] + ["x"], [2, 1, 1, 1, 1, 1])
    with pytest.raises(MvpError, match="trial 5 of similar: object x"):
        training_budget.by_object(a, b, "similar")


def test_by_object_uses_the_trials_every_run_ran():
    objs = ["a"] * 4
    a = [_run(objs, [2, 2, 2, 2]), _run(objs[:2], [2, 2])]
    b = [_run(objs, [2, 2, 0, 0]), _run(objs[:2], [2, 2])]  # the loss is on trials 2-3 only
    assert training_budget.by_object(a, b, "similar")[0] == 0


def test_a_missing_run_is_named(tmp_path):
    for rel in _committed():
        dst = tmp_path / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(training_budget.ROOT / rel, dst)
    (tmp_path / training_budget.RUNS["8 epochs"][3]).unlink()
    with pytest.raises(MvpError, match="epochs8_s3/results.json: missing"):
        training_budget.load(tmp_path, boot=50)


def test_a_seed_without_its_reference_run_is_refused(tmp_path, monkeypatch):
    runs = {e: dict(by) for e, by in training_budget.RUNS.items()}
    runs["8 epochs"][7] = runs["8 epochs"][0]
    monkeypatch.setattr(training_budget, "RUNS", runs)
    with pytest.raises(MvpError, match=r"8 epochs: seeds \[0, 1, 2, 3, 7\]"):
        training_budget.load(boot=50)


def test_the_figure_is_written_whole(tmp_path, figures):
    out = tmp_path / "figs" / "budget.png"
    training_budget.plot(figures, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in out.parent.iterdir()] == ["budget.png"]  # no temporary left


def test_the_shares_use_the_trials_every_run_shares(figures):
    """The 5-epoch seed 0 run has 2000 trials a group, the others 1000: the first 1000 count."""
    seed0 = json.loads(
        (training_budget.ROOT / training_budget.RUNS[training_budget.BASE][0]).read_text()
    )
    assert len(seed0["per_trial"]["antipodal"]["similar"]["trial"]) == 2000
    for by in figures["diff"].values():
        for *_, n in by.values():
            assert n == 1000
