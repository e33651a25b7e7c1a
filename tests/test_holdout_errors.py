"""scripts/holdout_errors.py: recipes trained with train.holdout_objects, scored on the same
held-out samples and paired."""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pipeline.config import ModelConfig, TrainConfig
from pipeline.dataset.loader import read_arrays
from pipeline.errors import MvpError
from pipeline.training import holdout_objects, train
from tests.samples_fixture import write_synthetic_samples

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "holdout_errors.py"
SPEC = importlib.util.spec_from_file_location("holdout_errors_script", SCRIPT)
script = importlib.util.module_from_spec(SPEC)
sys.modules[SPEC.name] = script  # its dataclass looks its module up there
SPEC.loader.exec_module(script)

MODEL = ModelConfig(width=16, layers=1, heads=2, centroids=4, mask_base_width=4)
TRAIN = TrainConfig(epochs=1, batch_size=8, lr=2e-3, shuffle_buffer=16, holdout_objects=1)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two recipes on one store (1 and 2 epochs), one on a larger store whose first samples
    are the same scenes, all holding out the same object; and one trained on every object."""
    d = tmp_path_factory.mktemp("h")
    small = write_synthetic_samples(d / "s.zarr", 24, 8, n_points=32, mask_size=32)
    large = write_synthetic_samples(d / "l.zarr", 40, 8, n_points=32, mask_size=32)

    def run(name: str, store: Path, cfg: TrainConfig, seed: int = 0) -> Path:
        out = d / name
        train(store, MODEL, cfg, seed, out / "mvpnet.pt", out / "train.json", out / "live")
        return out

    other = next(
        k for k in range(1, 64) if holdout_objects(small, 1, k) != holdout_objects(small, 1, 0)
    )
    return {
        "one": (run("one", small, TRAIN), small),
        "two": (run("two", small, TRAIN.model_copy(update={"epochs": 2})), small),
        "large": (run("large", large, TRAIN), large),
        "other": (run("other", small, TRAIN, seed=other), small),
        "other2": (run("other2", small, TRAIN.model_copy(update={"epochs": 2}), seed=other), small),
        "all": (run("all", small, TRAIN.model_copy(update={"holdout_objects": 0})), small),
    }


def _spec(runs, name: str) -> str:
    folder, store = runs[name]
    return f"{name}={folder}:{store}"


def test_every_sample_of_the_held_out_object_in_both_stores_is_scored(runs):
    result = script.compare([script.parse_run(_spec(runs, n)) for n in ("one", "two", "large")])
    folder, store = runs["one"]
    held = holdout_objects(store, 1, 0)
    seeds = set()
    for split in ("train", "test"):
        a = read_arrays(store, split, ("sample_seed", "object_index"))
        seeds |= set(a["sample_seed"][np.isin(a["object_index"], held)].tolist())
    # the larger store holds the same first scenes: every sample of the small store is common
    assert result["samples"] == len(seeds) > 0
    assert result["objects"] == json.loads((folder / "train.json").read_text())["holdout_objects"]
    one, two = result["runs"]["one"], result["runs"]["two"]
    assert "minus_first_cm" not in one
    d, lo, hi = two["minus_first_cm"]
    assert d == pytest.approx(two["trans_err_cm"] - one["trans_err_cm"])
    assert lo <= d <= hi and lo < hi
    assert set(one["per_object_cm"]) == set(result["objects"])


def test_a_run_against_itself_differs_by_nothing(runs):
    r = script.parse_run(_spec(runs, "one"))
    twin = script.Run("twin", r.folder, r.store, r.metrics)
    assert script.compare([r, twin], b=200)["runs"]["twin"]["minus_first_cm"] == (0.0, 0.0, 0.0)


def test_paired_difference_resamples_objects_then_samples():
    obj = np.array([0] * 50 + [1] * 50)
    diff = np.r_[np.full(50, 1.0), np.full(50, 3.0)]
    mean, lo, hi = script.paired_difference(obj, diff, b=2000)
    assert mean == 2.0
    # two objects: a resample holds both, one of them twice, or one alone -> 1, 2 or 3 exactly
    assert (lo, hi) == (1.0, 3.0)
    same = script.paired_difference(obj, np.full(100, 0.5), b=200)
    assert same == (0.5, 0.5, 0.5)


def test_refuses_runs_that_cannot_be_paired(runs, tmp_path):
    with pytest.raises(MvpError, match="trained on every object"):
        script.parse_run(_spec(runs, "all"))
    one, other = (script.parse_run(_spec(runs, n)) for n in ("one", "other"))
    with pytest.raises(MvpError, match="held out different objects"):
        script.compare([one, other])
    with pytest.raises(MvpError, match="NAME=DIR"):
        script.parse_run("no-name")
    with pytest.raises(MvpError, match="not a readable mvp train metrics"):
        script.parse_run(f"x={tmp_path}")
    folder, _ = runs["one"]
    small_inputs = write_synthetic_samples(tmp_path / "p.zarr", 8, 4, n_points=16, mask_size=32)
    with pytest.raises(MvpError, match="made for 32 points"):
        script.sample_errors(script.parse_run(f"x={folder}:{small_inputs}"))


def test_command_line_prints_the_table_and_draws_the_curves(runs, tmp_path):
    out, fig = tmp_path / "r.json", tmp_path / "f.png"
    res = subprocess.run(
        [sys.executable, str(SCRIPT), _spec(runs, "one"), _spec(runs, "two")]
        + ["--json", str(out), "--curves", str(fig), "--b", "200"],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    assert "| two | 2 |" in res.stdout and fig.stat().st_size > 10_000
    assert set(json.loads(out.read_text())["runs"]) == {"one", "two"}
    # the curves alone need only each run's train.json and live/ (what metrics/holdout/ keeps)
    bare = tmp_path / "bare"
    for name in ("one", "two"):
        folder, _ = runs[name]
        (bare / name).mkdir(parents=True)
        (bare / name / "train.json").write_text((folder / "train.json").read_text())
        shutil.copytree(folder / "live" / "plots", bare / name / "live" / "plots")
    only = tmp_path / "only.png"
    res = subprocess.run(
        [sys.executable, str(SCRIPT), f"one={bare / 'one'}", f"two={bare / 'two'}"]
        + ["--curves-only", "--curves", str(only)],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    assert only.stat().st_size > 10_000 and "| run |" not in res.stdout
    bad = subprocess.run(
        [sys.executable, str(SCRIPT), _spec(runs, "all")], capture_output=True, text=True
    )
    assert bad.returncode != 0 and "holdout_errors: " in bad.stderr


def test_folds_are_compared_apart_and_pooled(runs):
    """Runs grouped by the objects they held out: each fold on its own, then every fold's
    samples pooled, (fold, object) the bootstrap's unit."""
    specs = [_spec(runs, n) for n in ("one", "two", "other", "other2")]
    parsed = [script.parse_run(sp) for sp in specs]
    # fold 2: the same recipes, under the same names, trained with another seed
    parsed[2:] = [replace(r, name=n) for r, n in zip(parsed[2:], ("one", "two"), strict=True)]
    res = script.compare_folds(parsed, b=200)
    f0, f1 = res["folds"]
    assert f0 == script.compare(parsed[:2], b=200) and f1 == script.compare(parsed[2:], b=200)
    pooled = res["pooled"]
    assert pooled["samples"] == f0["samples"] + f1["samples"]
    assert pooled["objects"] == sorted(
        [f"0:{o}" for o in f0["objects"]] + [f"1:{o}" for o in f1["objects"]]
    )
    both = [f0["runs"]["two"], f1["runs"]["two"]]
    weighted = sum(f["trans_err_cm"] * g["samples"] for f, g in zip(both, (f0, f1), strict=True))
    assert pooled["runs"]["two"]["trans_err_cm"] == pytest.approx(weighted / pooled["samples"])
    assert "### Pooled" in script.markdown(res, "one")
    with pytest.raises(MvpError, match="folds hold other runs"):
        script.compare_folds(parsed[:3], b=200)
