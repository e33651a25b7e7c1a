"""scripts/view_gaps.py: a paired difference placed by how far apart two relooks looked, read from
the decision record ``mvp results`` writes (``per_trial_view``)."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline import evaluation as ev
from pipeline.errors import MvpError
from pipeline.evaluation.aggregate import finite
from pipeline.evaluation.relook import aimed_pose
from tests.test_evaluation import setup  # noqa: F401 (fixture)
from tests.test_evaluation_results import _trial

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "view_gaps.py"
SPEC = importlib.util.spec_from_file_location("view_gaps", SCRIPT)
view_gaps = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(view_gaps)

ORIGIN = np.array([0.0, 0.0, 0.0])


def _run(p, n=200):
    """Similar trials: the label looks from 40 cm; MVPNet looks 2 cm from it (the same grasps) or,
    on every fourth trial, 30 cm away and clamped, where it loses two of five grasps."""
    label = aimed_pose(np.array([0.4, 0.0, 0.2]), ORIGIN)
    results = []
    for t in range(n):
        far = t % 4 == 0
        pos = np.array([0.4, 0.3 if far else 0.02, 0.2])
        c5 = {"initial": 1, "label": 3, "optimized": 1 if far else 3}
        r = _trial("similar", t, c5, obj=f"o{t % 3}")
        poses = {"initial": label, "label": label, "optimized": aimed_pose(pos, ORIGIN + 0.05)}
        views = {m: dataclasses.replace(v, cam_pose=poses[m]) for m, v in r.views.items()}
        results.append(
            dataclasses.replace(
                r,
                views=views,
                obj_pose=np.array([0, 0, 0, 1.0, 0, 0, 0]),
                clamp_reason="elevation" if far else None,
                label_error_m=float(np.linalg.norm(pos - label[:3])),
            )
        )
    return json.loads(json.dumps(finite(ev.aggregate(results, [], p))))


def test_the_difference_is_placed_in_the_far_trials(setup):  # noqa: F811
    p, _ = setup(evaluate__detectors=["antipodal"])
    run = _run(p)
    res = view_gaps.gaps(run, "antipodal", "optimized", "label", [0.05, 0.2], n_boot=500)
    g = res["similar"]
    assert g["all"]["trials"] == 200 and g["all"]["diff"] == pytest.approx(-10.0)  # 1/4 x -40
    near, mid, far = g["by_gap"]
    assert (near["trials"], mid["trials"], far["trials"]) == (150, 0, 50)
    assert near["diff"] == 0.0 and far["diff"] == pytest.approx(-40.0)
    assert far["low"] == far["high"] == pytest.approx(-40.0)  # every far trial loses the same
    assert sum(r["part"] for r in g["by_gap"]) == pytest.approx(g["all"]["diff"])
    assert far["median_gap_m"] == pytest.approx(0.3, abs=1e-4)
    clamped, admissible = g["by_clamp"]
    assert (clamped["trials"], clamped["diff"]) == (50, pytest.approx(-40.0))
    assert (admissible["trials"], admissible["diff"]) == (150, 0.0)
    # the far trials are spread over the three objects, so within objects they still lose
    # against the same objects' near trials
    assert g["all"]["within"]["diff"] == pytest.approx(0.0, abs=1e-9)
    assert far["within"]["diff"] < -20.0 and near["within"]["diff"] > 0.0
    # the far views lie 37° further round from frontal than the label and 4.8° lower: the
    # direction split puts the loss in the azimuth band, none of it in elevation
    lower, level, higher, frontal, same_az, further = g["by_direction"]
    assert (lower["trials"], level["trials"], higher["trials"]) == (0, 200, 0)
    assert (frontal["trials"], same_az["trials"], further["trials"]) == (0, 150, 50)
    assert further["diff"] == pytest.approx(-40.0) and same_az["diff"] == 0.0
    assert g["mean_d_frontal_deg"] == pytest.approx(0.25 * 36.87 + 0.75 * 2.86, abs=0.01)
    assert -1.3 < g["mean_d_elev_deg"] < -1.1
    # the label is aimed at the object's origin; MVPNet 5 cm beside it
    assert g["aim_deg"]["label"]["median"] == pytest.approx(0.0, abs=0.01)
    assert 5.0 < g["aim_deg"]["optimized"]["median"] < 15.0


def test_within_objects_removes_what_the_objects_explain(setup):  # noqa: F811
    p, _ = setup(evaluate__detectors=["antipodal"])
    run = _run(p, 48)
    pv, c5 = run["per_trial_view"]["similar"], run["per_trial"]["antipodal"]["similar"]["c5"]
    # make the far trials one object's, so the whole difference is that object's
    pv["object"] = ["far" if t % 4 == 0 else "near" for t in pv["trial"]]
    run["per_trial"]["antipodal"]["similar"]["object"] = pv["object"]
    g = view_gaps.gaps(run, "antipodal", "optimized", "label", [0.05], n_boot=200)["similar"]
    near, far = g["by_gap"]
    assert far["diff"] == pytest.approx(-40.0) and far["within"]["diff"] == pytest.approx(0.0)
    assert near["within"]["diff"] == pytest.approx(0.0) and c5["optimized"][0] == 1


def test_the_script_writes_its_table_and_refuses_what_it_cannot_read(setup, tmp_path):  # noqa: F811
    p, _ = setup(evaluate__detectors=["antipodal"])
    run = _run(p, 40)
    path = tmp_path / "run.json"
    path.write_text(json.dumps(run))
    out = tmp_path / "gaps.json"
    fig = tmp_path / "gaps.png"
    cmd = [sys.executable, str(SCRIPT), str(path), "--json", str(out), "--figure", str(fig)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=True)
    assert "| similar | 40 | all | -10.0" in done.stdout
    saved = json.loads(out.read_text())
    assert saved["command"].startswith("python scripts/view_gaps.py")
    assert saved["groups"]["similar"]["all"]["trials"] == 40 and fig.stat().st_size > 0
    # a run written before the decision record, a method that did not run, bad bins
    old = {k: v for k, v in run.items() if k != "per_trial_view"}
    with pytest.raises(MvpError, match="per_trial_view"):
        view_gaps.gaps(old, "antipodal", "optimized", "label", [0.1])
    with pytest.raises(MvpError, match="'oracle' did not run"):
        view_gaps.gaps(run, "antipodal", "oracle", "label", [0.1])
    with pytest.raises(MvpError, match="detector 'tsdf'"):
        view_gaps.gaps(run, "tsdf", "optimized", "label", [0.1])
    bad = subprocess.run([*cmd[:3], "--bins", "0.2,0.1"], capture_output=True, text=True)
    assert bad.returncode != 0 and "--bins" in bad.stderr
    # another model's run on the same trials, against the first run's label: one more series
    other = json.loads(json.dumps(run))
    for block in (
        other["per_trial_view"]["similar"]["pose"],
        other["per_trial"]["antipodal"]["similar"]["c5"],
    ):
        block.pop("label")
    other["per_trial"]["antipodal"]["similar"]["c5"]["optimized"] = [3] * 40  # level with label
    (tmp_path / "other.json").write_text(json.dumps(other))
    two = [*cmd, "--name", "first", "--also", f"second={tmp_path / 'other.json'}"]
    done = subprocess.run(two, capture_output=True, text=True, check=True)
    assert "first: optimized − label" in done.stdout and "second: optimized − label" in done.stdout
    saved = json.loads(out.read_text())
    assert saved["groups"]["similar"]["all"]["diff"] == pytest.approx(-10.0)
    assert saved["also"]["second"]["similar"]["all"]["diff"] == 0.0
    bad = subprocess.run([*cmd[:3], "--also", "nameless.json"], capture_output=True, text=True)
    assert bad.returncode != 0 and "NAME=RUN.json" in bad.stderr


def test_b_can_come_from_another_run_on_the_same_trials(setup):  # noqa: F811
    p, _ = setup(evaluate__detectors=["antipodal"])
    run = _run(p, 40)
    # another run of the same trials that ran only initial and label: B's label read from it
    other = json.loads(json.dumps(run))
    for block in (
        other["per_trial_view"]["similar"]["pose"],
        other["per_trial"]["antipodal"]["similar"]["c5"],
    ):
        block.pop("optimized")
    alone = view_gaps.gaps(run, "antipodal", "optimized", "label", [0.05], n_boot=200)
    split = view_gaps.gaps(run, "antipodal", "optimized", "label", [0.05], n_boot=200, run_b=other)
    assert split == alone
    # the same method of two runs (two models): zero difference, zero distance
    same = view_gaps.gaps(run, "antipodal", "optimized", "optimized", [0.05], n_boot=200, run_b=run)
    assert same["similar"]["all"]["diff"] == 0.0 and same["similar"]["by_gap"][1]["trials"] == 0
    other["per_trial"]["antipodal"]["similar"]["c5"]["initial"][7] += 1  # another scene
    with pytest.raises(MvpError, match="trial 7: the two runs disagree"):
        view_gaps.gaps(run, "antipodal", "optimized", "label", [0.05], run_b=other)
