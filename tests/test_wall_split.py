"""scripts/wall_split.py: the relooks' gains split at the wall poses (Eq. 1 carries the optimum out
of the admissible region) and elsewhere, from runs joined trial by trial."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.config import load_params
from pipeline.dataset.samples import at_wall
from pipeline.errors import MvpError
from pipeline.evaluation.run import eval_catalog
from pipeline.evaluation.world import GROUPS, Job, draw_scene
from pipeline.geometry import best_position
from pipeline.sim.layout import Layout

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "wall_split.py"
SPEC = importlib.util.spec_from_file_location("wall_split", SCRIPT)
wall_split = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(wall_split)

EDGE = [0.37, -0.26, 0.12]  # azimuth 55 deg of the tiny profile's +-60: out at some yaws
N = 40


def _world(params_file):
    path = params_file()
    params = load_params(path)
    cat = eval_catalog(params, ".")
    groups = {g: tuple(i for i, o in enumerate(cat) if o.group == g) for g in GROUPS}
    optima = {o.object_id: {"status": "ok", "position": EDGE} for o in cat}
    job = Job(params, "", ".", optima, groups, objects=tuple(cat))
    lay = Layout.from_config(params.scene)
    draws = {}
    for g in GROUPS:
        for t in range(N):
            j, pl, _ = draw_scene(job, g, t)
            pose = np.concatenate([pl[0].pos, pl[0].quat])
            draws[g, t] = (
                cat[j].object_id,
                pose,
                at_wall(optima[cat[j].object_id], pose, params.views, lay),
            )
    return path, params, optima, draws


def _run(draws, methods, trials, outcome, view=None):
    """A run's per_trial counts: method m's c5 on trial t is outcome(m, wall); SR-1 is c5 > 0.
    ``view`` (m, pose, wall) -> camera pose adds a per_trial_view."""
    per, ptv = {}, {}
    for g in GROUPS:
        objs = [draws[g, t][0] for t in trials]
        c5 = {m: [outcome(m, draws[g, t][2]) for t in trials] for m in methods}
        per[g] = {
            "trial": list(trials),
            "object": objs,
            "c5": c5,
            "c1": {m: [int(c > 0) for c in v] for m, v in c5.items()},
        }
        if view is not None:
            ptv[g] = {
                "trial": list(trials),
                "object": objs,
                "obj_pose": [draws[g, t][1].tolist() for t in trials],
                "pose": {
                    m: [view(m, draws[g, t][1], draws[g, t][2]) for t in trials] for m in methods
                },
            }
    run = {"per_trial": {"antipodal": per}}
    if view is not None:
        run["per_trial_view"] = ptv
    return run


def _label_outcome(m, wall):  # the label gains nothing at the walls, all of it elsewhere
    return {"initial": 1, "label": 1 if wall else 5, "oracle": 4}[m]


def test_gains_and_shares_split_at_the_wall_poses(params_file, tmp_path):
    path, params, optima, draws = _world(params_file)
    for g in GROUPS:
        walls = sum(draws[g, t][2] for t in range(N))
        assert 0 < walls < N, g  # both kinds among the draws

    def label_view(m, pose, wall):  # the relook's view: moved where Eq. 1 leaves the region
        t = best_position(pose[:3], pose[3:], np.asarray(EDGE))
        return [*(t + (0.05 if wall else 0.0)), 1.0, 0, 0, 0]

    a = _run(draws, ["initial", "label", "oracle"], range(N), _label_outcome, label_view)
    b = _run(
        draws,
        ["initial", "optimized"],
        range(5, N),  # MVPNet: 3 of 5 everywhere
        lambda m, w: {"initial": 1, "optimized": 3}[m],
    )
    joined = wall_split.join_runs([("a", a), ("b", b)], [], "antipodal", "similar")
    assert joined["trial"].tolist() == list(range(5, N))  # the trials both runs hold
    wall, moved = wall_split.wall_mask([("a", a)], joined, "similar", params, optima)
    np.testing.assert_array_equal(wall, [draws["similar", t][2] for t in range(5, N)])
    assert moved == {"wall": int(wall.sum()), "elsewhere": 0}
    res = wall_split.split_table(
        joined, wall, ["optimized", "label"], ["oracle", "label"], 500, [("optimized", "label")]
    )
    w, e, every = res["wall"], res["elsewhere"], res["all"]
    assert (w["trials"], e["trials"], every["trials"]) == (wall.sum(), (~wall).sum(), N - 5)
    assert w["gain"]["label"] == [0.0, 0.0, 0.0] and e["gain"]["label"][0] == pytest.approx(80)
    assert w["gain"]["optimized"][0] == pytest.approx(40) == e["gain"]["optimized"][0]
    assert e["share"]["optimized/label"] == pytest.approx([50.0, 50.0, 50.0])
    assert w["share"]["optimized/label"] is None  # the label gains nothing there: no share
    assert w["share"]["optimized/oracle"] == pytest.approx([200 / 3] * 3)
    assert w["diff"]["optimized-label"] == pytest.approx([40.0] * 3)  # 3 of 5 against 1 of 5
    assert e["diff"]["optimized-label"] == pytest.approx([-40.0] * 3)
    wall_split.add_hybrid(joined, wall, "gated", "optimized", "label")  # MVPNet at the walls only
    gated = wall_split.split_table(joined, wall, ["gated"], [], 500)
    assert gated["wall"]["gain"]["gated"][0] == pytest.approx(40)
    assert gated["elsewhere"]["gain"]["gated"][0] == pytest.approx(80)
    with pytest.raises(MvpError, match="a run already has a method of that name"):
        wall_split.add_hybrid(joined, wall, "label", "optimized", "label")
    share_all = every["share"]["optimized/label"][0]
    assert share_all == pytest.approx(100 * 40 / (80 * (~wall).mean()))


def test_aliases_pieces_and_the_command_line(params_file, tmp_path, capsys):
    path, params, optima, draws = _world(params_file)
    two = ["initial", "optimized"]

    def mvp(m, wall):  # 2 of 5 everywhere against the initial view's 1
        return {"initial": 1, "optimized": 2}[m]

    def net2(m, wall):  # another network: nothing at the walls, 4 of 5 elsewhere
        return {"initial": 1, "optimized": 1 if wall else 4}[m]

    first, rest = _run(draws, two, range(20), mvp), _run(draws, two, range(20, N), mvp)
    other = _run(draws, two, range(N), net2)
    files = {}
    for name, run in (("first", first), ("rest", rest), ("other", other)):
        files[name] = tmp_path / f"{name}.json"
        files[name].write_text(json.dumps(run))
    (tmp_path / "optima.json").write_text(json.dumps(optima))
    out = tmp_path / "split.json"
    fig = tmp_path / "split.png"
    opts = f"--as net2={files['other']} --methods optimized --share= --pairs net2-optimized"
    opts += " --hybrid best=optimized:net2"
    opts += f" --params {path} --optima {tmp_path / 'optima.json'} --json {out} --figure {fig}"
    argv = [f"{files['first']}+{files['rest']}", *opts.split(), "--bootstrap", "200"]
    assert wall_split.main(argv) == 0
    res = json.loads(out.read_text())
    assert res["methods"] == ["optimized", "net2", "best"]
    for g in GROUPS:
        s = res["groups"][g]["splits"]
        assert s["all"]["trials"] == N  # the two pieces read as one run of N trials
        assert s["wall"]["gain"]["net2"][0] == 0.0
        assert s["elsewhere"]["gain"]["net2"][0] == pytest.approx(60.0)
        assert s["wall"]["gain"]["optimized"][0] == pytest.approx(20.0)
        assert s["wall"]["diff"]["net2-optimized"][0] == pytest.approx(-20.0)
        assert s["all"]["gain"]["best"][0] > max(
            s["all"]["gain"][m][0] for m in ("net2", "optimized")
        )
        assert res["groups"][g]["label_moved"] is None  # no run has a label view
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = capsys.readouterr().out
    assert "| similar | wall |" in table and "net2 − initial" in table
    # overlapping pieces, a missing file, a bad --as and other trials are refused, by name
    overlap = [f"{files['first']}+{files['first']}", "--params", str(path)]
    assert wall_split.main([*overlap, "--optima", str(tmp_path / "optima.json")]) == 2
    assert "share trials" in capsys.readouterr().err
    assert wall_split.main([str(tmp_path / "none.json"), "--params", str(path)]) == 2
    assert "none.json: no such run" in capsys.readouterr().err
    assert wall_split.main([str(files["first"]), "--as", "net2", "--params", str(path)]) == 2
    assert "write it NAME=RUN.json" in capsys.readouterr().err
    assert (
        wall_split.main([str(files["first"]), "--hybrid", "x=optimized", "--params", str(path)])
        == 2
    )
    assert "NAME=WALL_METHOD:ELSEWHERE_METHOD" in capsys.readouterr().err
    tampered = json.loads(files["other"].read_text())
    tampered["per_trial"]["antipodal"]["similar"]["c5"]["initial"][3] = 5
    with pytest.raises(MvpError, match="similar trial 3: a and b differ"):
        wall_split.join_runs([("a", other), ("b", tampered)], [], "antipodal", "similar")
    with pytest.raises(MvpError, match="--as x.json: that run has no optimized outcomes"):
        label_only = _run(draws, ["initial", "label"], range(N), _label_outcome)
        wall_split.join_runs([("a", other)], [("x", "x.json", label_only)], "antipodal", "similar")
    swapped = json.loads(files["first"].read_text())
    swapped["per_trial"]["antipodal"]["similar"]["object"][0] = "nobody"
    joined = wall_split.join_runs([("s", swapped)], [], "antipodal", "similar")
    with pytest.raises(MvpError, match="pass the params the runs were made with"):
        wall_split.wall_mask([("s", swapped)], joined, "similar", params, optima)
    with pytest.raises(MvpError, match="method 'label' is in none of the runs"):
        wall_split.split_table(joined, np.zeros(20, bool), ["label"], [], 100)


def test_routed_counts_split_a_routed_runs_choices():
    """--as a routed checkpoint's run: how often its wall network answered, at each kind of pose;
    a run without the record, or missing a joined trial, adds nothing."""
    joined = {"trial": np.array([0, 1, 2, 3])}
    wall = np.array([True, True, False, False])
    rec = {"trial": [3, 2, 1, 0], "routed": [True, False, None, True]}  # stored in another order
    routed = ("r", "r.json", {"per_trial_view": {"similar": rec}})
    plain = ("p", "p.json", {"per_trial_view": {"similar": {"trial": [0, 1, 2, 3]}}})
    short = ("s", "s.json", {"per_trial_view": {"similar": {"trial": [0, 1], "routed": [1, 1]}}})
    got = wall_split.routed_counts([routed, plain, short], joined, wall, "similar")
    assert got == {"r": {"wall": 1, "elsewhere": 1}}


def test_pieces_of_a_routed_run_keep_their_routes():
    a = {"per_trial_view": {"similar": {"trial": [0, 1], "routed": [True, False], "clamp": [1, 2]}}}
    b = {"per_trial_view": {"similar": {"trial": [2], "routed": [True]}, "novel": {"trial": [2]}}}
    got = wall_split.join_routes([a, b])
    assert got == {"similar": {"trial": [0, 1, 2], "routed": [True, False, True]}}
    assert wall_split.join_routes([{}, b]) == {}


def test_by_route_takes_the_routed_runs_outcomes_where_it_handed_over():
    joined = {"trial": np.array([0, 1, 2]), "c1": {"r": [1, 0, 1], "optimized": [0, 1, 0]},
              "c5": {"r": [5, 0, 4], "optimized": [1, 3, 2]}}  # fmt: skip
    run = {"per_trial_view": {"similar": {"trial": [0, 1, 2], "routed": [True, False, True]}}}
    flags = wall_split.route_flags([("r", "r.json", run)], joined, "similar")
    wall_split.add_by_route(joined, flags, "composed", "r", "optimized")
    assert joined["c5"]["composed"] == [5, 3, 4] and joined["c1"]["composed"] == [1, 1, 1]
    with pytest.raises(MvpError, match="no --as run with a route"):
        wall_split.add_by_route(joined, {}, "x", "r", "optimized")
    with pytest.raises(MvpError, match="already has a method"):
        wall_split.add_by_route(joined, flags, "composed", "r", "optimized")
