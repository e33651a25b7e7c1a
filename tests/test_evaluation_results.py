"""The evaluation at power: deciding intervals, the relook registry, label / world_mean on a toy
world, novel meshes from any folder, and ``mvp results`` end to end on the tiny profile."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import zarr
from typer.testing import CliRunner

from pipeline import evaluation as ev
from pipeline import metrics
from pipeline.errors import MvpError
from pipeline.geometry import best_position, quat_to_matrix
from pipeline.sim.layout import Layout
from pipeline.views import admissible
from tests.conftest import box_obj
from tests.samples_fixture import write_synthetic_samples
from tests.test_evaluation import (
    LABEL_P_OBJ,
    LOSE,
    WIN,
    ScriptedExecutor,
    constant_quality,
    full_job,
    optimum_record,
    scripted,
    setup,  # noqa: F401 (fixture)
    stage_inputs,
)


# ---- intervals on scripted outcomes ----------------------------------------------------------
def _counts(c5: np.ndarray) -> metrics.TrialCounts:
    return metrics.TrialCounts((c5 > 0).astype(int), c5.astype(int))


def test_share_recovers_a_known_ratio_and_is_paired():
    rng = np.random.default_rng(4)
    n = 400
    base = rng.integers(0, 4, n)  # 0..3 of 5
    ref_gain = rng.integers(1, 3, n)  # the reference gains 1-2 grasps on every trial
    ref = base + ref_gain
    meth = base + np.where(rng.random(n) < 0.5, ref_gain, 0)  # the whole gain on ~half of trials
    s = metrics.paired_share(
        _counts(base), _counts(meth), _counts(ref), np.random.default_rng(0), 2000
    )
    true = 100 * (meth - base).mean() / (ref - base).mean()
    assert s.diff == pytest.approx(true)
    assert s.low <= 50.0 <= s.high and s.low < s.diff < s.high
    assert s.high - s.low < 20  # 400 trials: a usable interval
    # method = reference: 100 % on every resample (the same indices for both means)
    same = metrics.paired_share(_counts(base), _counts(ref), _counts(ref), np.random.default_rng(0))
    assert (same.diff, same.low, same.high) == (100.0, 100.0, 100.0)
    # no gain to share -> None; a gain indistinguishable from zero -> an unbounded interval
    assert metrics.paired_share(_counts(base), _counts(meth), _counts(base), rng) is None
    tiny = base.copy()
    tiny[0] += 1  # the reference gains on one trial of 400
    s0 = metrics.paired_share(_counts(base), _counts(meth), _counts(tiny), rng, 500)
    assert s0.high == np.inf
    with pytest.raises(MvpError, match="same"):
        metrics.paired_share(_counts(base), _counts(meth[:-1]), _counts(ref), rng)


def _trial(group, t, outcomes: dict[str, int], obj="o0") -> ev.TrialResult:
    """A scripted trial: method -> c5 (the first c5 candidates succeed)."""
    views = {
        m: ev.ViewResult(
            cam_pose=np.zeros(7),
            travel_m=0.0,
            decision_s=0.0,
            quality=float("nan"),
            mask_pixels=100,
            outcomes={"antipodal": [k < c5 for k in range(5)]},
            reasons={"antipodal": ["success" if k < c5 else "dropped" for k in range(5)]},
        )
        for m, c5 in outcomes.items()
    }
    return ev.TrialResult(group, t, obj, np.zeros(7), views, [], False, True, None, {})


def test_label_error_is_summarised_per_group():
    from pipeline.evaluation.aggregate import label_errors
    from pipeline.evaluation.report import label_error_groups

    errs = {"similar": [0.1, 0.6, 0.2, None], "novel": [None, 0.3]}
    results = [
        ev.TrialResult(g, t, "o0", np.zeros(7), {}, [], False, e is not None, e, {})
        for g, es in errs.items()
        for t, e in enumerate(es)
    ]
    le = label_errors(results)
    assert le["n"] == 4 and le["mean"] == pytest.approx(0.3)  # no optimum: left out
    assert le["groups"]["similar"] == pytest.approx({"mean": 0.3, "median": 0.2, "n": 3})
    assert le["groups"]["novel"] == pytest.approx({"mean": 0.3, "median": 0.3, "n": 1})
    assert label_error_groups(le) == " (similar 20.0, novel 30.0 cm median)"
    # metrics written before the per-group summary, or a group without an optimum
    assert label_error_groups({"mean": 0.3, "n": 4}) == ""
    none = label_errors([r for r in results if r.group == "similar"])
    assert none["groups"]["novel"] == {"mean": None, "median": None, "n": 0}
    assert label_error_groups(none) == " (similar 20.0 cm median)"


def test_per_trial_views_record_where_each_method_looked():
    import dataclasses

    from pipeline.evaluation.aggregate import per_trial_views

    def trial(g, t, poses, clamp, err):
        r = _trial(g, t, {m: 1 for m in poses}, obj=f"o{t}")
        views = {
            m: dataclasses.replace(v, cam_pose=np.asarray(poses[m])) for m, v in r.views.items()
        }
        pose = np.arange(7.0) / 10 + t
        return dataclasses.replace(
            r, views=views, obj_pose=pose, clamp_reason=clamp, label_error_m=err
        )

    a, b = [0.1234567, 0, 0, 1, 0, 0, 0], [0.2, 0.3, 0.4, 0, 1, 0, 0]
    results = [
        trial("similar", 3, {"initial": a, "optimized": b, "label": a}, "elevation", 0.0612345),
        trial("similar", 5, {"initial": b, "optimized": a}, None, None),  # no label here
        trial("novel", 0, {"initial": a, "optimized": a, "label": b}, None, 0.0),
    ]
    pv = per_trial_views(results, ["initial", "optimized", "label"])
    s = pv["similar"]
    assert s["trial"] == [3, 5] and s["object"] == ["o3", "o5"]
    assert s["clamp"] == ["elevation", None] and s["label_error_m"] == [0.06123, None]
    assert s["pose"]["initial"] == [[0.12346, 0, 0, 1, 0, 0, 0], b]
    assert s["pose"]["optimized"] == [b, [0.12346, 0, 0, 1, 0, 0, 0]]
    assert s["pose"]["label"][1] is None  # the method did not run on that trial
    assert s["obj_pose"][1] == pytest.approx(list(np.arange(7.0) / 10 + 5))
    assert pv["novel"]["pose"]["label"] == [b]
    json.dumps(pv)  # plain JSON
    assert set(per_trial_views(results[2:], ["initial"])) == {"novel"}  # an empty group: absent


def test_deciding_intervals_recover_known_differences(setup):  # noqa: F811
    p, _ = setup(evaluate__detectors=["antipodal"], evaluate__bootstrap=2000)
    rng = np.random.default_rng(7)
    results = []
    for t in range(400):
        base = int(rng.integers(0, 3))
        up = int(rng.random() < 0.5)  # optimized gains one grasp on ~half the trials
        results.append(
            _trial(
                "similar",
                t,
                {
                    "initial": base,
                    "optimized": base + up,
                    "random": base,
                    "heuristic": base + up,  # = optimized on every trial
                    "oracle": base + 2 * up,  # twice optimized's gain
                    "label": base + 1,
                    "world_mean": base + (1 - up),
                },
                obj=f"o{t % 4}",
            )
        )
    m = ev.aggregate(results, [], p)
    ci = m["ci"]["antipodal"]["similar"]
    c5 = {
        k: np.array([sum(r.views[k].outcomes["antipodal"]) for r in results])
        for k in ("initial", "optimized")
    }
    gain = 100 * float(np.mean(c5["optimized"] - c5["initial"])) / 5  # the scripted difference
    for key, true in (
        ("optimized", gain),
        ("optimized-random", gain),
        ("optimized-heuristic", 0.0),
        ("optimized-label", gain - 20.0),
    ):
        d = ci[key]["sr5"]
        assert d["diff"] == pytest.approx(true), key
        assert d["low"] <= true <= d["high"], key
    assert ci["optimized-heuristic"]["sr5"] == {"diff": 0.0, "low": 0.0, "high": 0.0}
    assert ci["optimized-random"]["sr5"]["high"] - ci["optimized-random"]["sr5"]["low"] < 6.0
    assert ci["optimized-world_mean"]["sr5"]["low"] > -25 and "optimized-oracle" not in ci
    assert ci["share_oracle"]["share"] == pytest.approx(50.0)
    assert ci["share_oracle"]["low"] == ci["share_oracle"]["high"] == pytest.approx(50.0)
    assert ci["share_label"]["low"] <= ci["share_label"]["share"] <= ci["share_label"]["high"]
    assert set(m["per_object"]["antipodal"]["similar"]) == {"o0", "o1", "o2", "o3"}
    report = ev.report_markdown(m, p)
    assert "optimized − heuristic" in report and "Share of a reference" in report


def test_absent_methods_are_left_out_not_invented(setup):  # noqa: F811
    p, _ = setup(evaluate__detectors=["antipodal"])
    rs = [_trial("novel", t, {"initial": 1, "optimized": 2, "oracle": 3}) for t in range(5)]
    rs += [_trial("novel", 5, {"initial": 0, "optimized": 0, "oracle": 0, "label": 5})]
    m = ev.aggregate(rs, [], p)
    assert m["coverage"]["novel"]["label"] == 1 and m["coverage"]["novel"]["initial"] == 6
    assert m["antipodal"]["novel"]["label"]["sr5"] == 100.0  # over its one trial
    assert "world_mean" not in m["antipodal"]["novel"]
    assert "optimized-world_mean" not in m["ci"]["antipodal"]["novel"]
    assert "label in 1/6 novel trials" in ev.report_markdown(m, p)


def test_figure_notes_tell_a_method_not_run_from_an_object_without_optima(setup):  # noqa: F811
    p, _ = setup(evaluate__detectors=["antipodal"])
    rs = [_trial("novel", t, {"initial": 1, "optimized": 2}) for t in range(4)]
    m = ev.aggregate(rs, [], p)
    m["timing"]["methods"] = ["initial", "optimized"]  # e.g. `mvp results --methods`
    assert "the `label` method was not run" in ev.report_markdown(m, p)
    m["timing"]["methods"] = list(ev.METHODS)  # label ran and found no optimum for them
    report = ev.report_markdown(m, p)
    assert "no optima for these objects" in report and "was not run" not in report


# ---- the registry ------------------------------------------------------------------------------
def test_registry_names_the_methods_and_a_new_baseline_is_one_function(setup, monkeypatch):  # noqa: F811
    assert tuple(ev.RELOOKS) == ev.METHODS
    assert {"initial", "optimized", "label", "world_mean", "oracle"} <= set(ev.METHODS)
    with pytest.raises(MvpError, match="twice"):
        ev.register_relook("random")(lambda ctx: ev.Decision(None))
    p, ck = setup(evaluate__oracle_views=2)
    job = full_job(p, ck)

    def straight_up(ctx):  # a new baseline: above the estimated centre, clamped, aimed
        pos, moved = ev.clamp_to_region(
            ctx.centre + [0.0, -0.1, 0.5],
            ctx.centre,
            ctx.params.views,
            ctx.layout,
            ctx.stream("up"),
        )
        return ev.Decision(ev.aimed_pose(pos, ctx.centre), clamped=moved)

    monkeypatch.setitem(ev.RELOOKS, "straight_up", straight_up)
    dets = {"antipodal": scripted([WIN])}
    r = ev.run_trial(
        job, "similar", 0, dets, ScriptedExecutor(), constant_quality, ("initial", "straight_up")
    )
    assert set(r.views) == {"initial", "straight_up"}
    assert r.views["straight_up"].outcomes["antipodal"] == [True]
    c = ev.draw_scene(job, "similar", 0)[1][0].pos
    assert r.views["straight_up"].cam_pose[2] > c[2]  # above the object, moved into the region
    assert not np.array_equal(r.views["straight_up"].cam_pose, r.views["initial"].cam_pose)


def test_evaluate_methods_narrow_the_stage_and_change_no_other_draw(setup):  # noqa: F811
    """``evaluate.methods`` runs only the relooks it lists, and each keeps the pose and outcomes
    it has when every method runs (named streams: a method left out moves no other draw)."""
    p, ck = setup(evaluate__oracle_views=2)
    assert p.evaluate.methods is None  # the tiny profile runs every method
    chosen = ("initial", "random", "oracle", "label", "label_world")
    narrow = p.model_copy(update={"evaluate": p.evaluate.model_copy(update={"methods": chosen})})
    assert full_job(narrow, ck).methods == chosen
    dets = {"antipodal": scripted([WIN, LOSE]), "tsdf": scripted([LOSE, WIN])}
    for group, trial in (("similar", 0), ("novel", 1)):
        jobs = (full_job(p, ck), full_job(narrow, ck))
        full, part = (
            ev.run_trial(j, group, trial, dets, ScriptedExecutor(), constant_quality) for j in jobs
        )
        assert tuple(part.views) == chosen and set(chosen) < set(full.views)
        for m in chosen:
            np.testing.assert_array_equal(part.views[m].cam_pose, full.views[m].cam_pose)
            assert part.views[m].outcomes == full.views[m].outcomes
    # `mvp results` runs every method unless its own --methods narrows them
    optima = {o.object_id: optimum_record() for o in ev.eval_catalog(narrow)}
    assert ev.prepare_job(narrow, ck, optima, results_mode=True).methods is None
    typo = narrow.evaluate.model_copy(update={"methods": ("initial", "optimised")})
    with pytest.raises(MvpError, match=r"evaluate\.methods .*optimised.* not registered"):
        full_job(narrow.model_copy(update={"evaluate": typo}), ck)
    # `mvp results --methods` reaches prepare_job without the params' validator
    with pytest.raises(MvpError, match=r"methods .*\['random'\] listed twice"):
        ev.prepare_job(
            narrow, ck, optima, results_mode=True, methods=("initial", "random", "label", "random")
        )


# ---- label and world_mean on a toy world ------------------------------------------------------
def _ctx(p, centre, label_pos=None, offset=None, label_world_pos=None, net=lambda: None):
    lay = Layout.from_config(p.scene)
    view = ev.View(
        cam_pose=np.concatenate([centre + [0.0, -0.45, 0.1], [1.0, 0, 0, 0]]),
        depth=np.zeros((2, 2), np.float32),
        mask=np.zeros((2, 2), bool),
        obj_points=np.zeros((0, 3), np.float32),
        scene_points=np.zeros((0, 3), np.float32),
        table=(np.array([0.0, 0.0, 1.0]), 0.0),
        intrinsics=(2.0, 2.0, 0.5, 0.5),
    )
    return ev.RelookContext(
        params=p,
        layout=lay,
        view0=view,
        centre=centre,
        stream=lambda *n: np.random.default_rng(0),
        world=None,
        score=lambda v, i: 0.0,
        net=net,
        label_pos=None if label_pos is None else np.asarray(label_pos, float),
        label_world_pos=None if label_world_pos is None else np.asarray(label_world_pos, float),
        world_offset=None if offset is None else np.asarray(offset, float),
    )


def _looks_at(pose, c):
    axis = quat_to_matrix(pose[3:])[:, 2]
    off = c - pose[:3]
    return np.linalg.norm(off - axis * (off @ axis)) < 1e-9 and off @ axis > 0


def test_label_and_world_mean_on_a_toy_world(setup):  # noqa: F811
    p, _ = setup()
    lay = Layout.from_config(p.scene)
    truth = np.array([0.0, lay.setback, lay.table_z + 0.03])
    est = truth + [0.004, 0.003, -0.002]  # what the robot knows
    label = truth + [0.1, -0.42, 0.15]  # the label view, carried with the true pose
    d = ev.RELOOKS["label"](_ctx(p, est, label_pos=label))
    np.testing.assert_allclose(d.pose[:3], label)  # admissible: kept where the label is
    assert not d.clamped and _looks_at(d.pose, est)  # aimed at the estimate, not the truth
    far = truth + [0.0, -2.0, 0.1]
    d = ev.RELOOKS["label"](_ctx(p, est, label_pos=far))
    assert d.clamped and admissible(d.pose[:3][None], est, p.views, lay)[0]
    assert ev.clamp_reason(far, est, p.views, lay) == "distance"
    assert ev.RELOOKS["label"](_ctx(p, est)).pose is None  # no optimum: absent

    off = np.array([0.05, -0.4, 0.2])
    d = ev.RELOOKS["world_mean"](_ctx(p, est, offset=off))
    np.testing.assert_allclose(d.pose[:3], est + off)  # from the estimate, no true pose
    assert _looks_at(d.pose, est)
    assert ev.RELOOKS["world_mean"](_ctx(p, est)).pose is None


def test_label_probes_move_the_label_by_their_radius_or_halfway_to_the_mean(setup):  # noqa: F811
    p, _ = setup()
    lay = Layout.from_config(p.scene)
    truth = np.array([0.0, lay.setback, lay.table_z + 0.03])
    est = truth + [0.004, 0.003, -0.002]
    label = truth + [0.02, -0.45, 0.2]
    assert ev.PROBES == {"label_jitter10", "label_jitter20", "label_mean_half"}
    assert not ev.PROBES & set(ev.RESULTS_METHODS)  # `mvp results` runs them only when named
    assert ev.RESULTS_METHODS == tuple(m for m in ev.METHODS if m not in ev.PROBES)
    for name, r in (("label_jitter10", 0.10), ("label_jitter20", 0.20)):
        moved = []
        for seed in range(12):
            ctx = _ctx(p, est, label_pos=label)
            ctx.stream = lambda *n, _s=seed: np.random.default_rng([_s, len(n)])
            d = ev.RELOOKS[name](ctx)
            assert _looks_at(d.pose, est) and admissible(d.pose[:3][None], est, p.views, lay)[0]
            if not d.clamped:
                assert np.linalg.norm(d.pose[:3] - label) == pytest.approx(r)
                moved.append(d.pose[:3] - label)
        assert len(moved) >= 3  # most stay admissible, in directions that differ
        assert np.linalg.matrix_rank(np.array(moved) / r, tol=1e-3) == 3
        assert ev.RELOOKS[name](_ctx(p, est)).pose is None  # no optimum: absent
    off = np.array([0.06, -0.4, 0.16])
    d = ev.RELOOKS["label_mean_half"](_ctx(p, est, label_pos=label, offset=off))
    np.testing.assert_allclose(d.pose[:3], (label + est + off) / 2)
    assert not d.clamped and _looks_at(d.pose, est)
    assert ev.RELOOKS["label_mean_half"](_ctx(p, est, label_pos=label)).pose is None
    assert ev.RELOOKS["label_mean_half"](_ctx(p, est, offset=off)).pose is None


def test_label_world_relook_and_a_decision_time_without_the_model_loading(setup):  # noqa: F811
    p, _ = setup()
    lay = Layout.from_config(p.scene)
    truth = np.array([0.0, lay.setback, lay.table_z + 0.03])
    est = truth + [0.004, 0.003, -0.002]
    fixed = truth + [-0.08, -0.42, 0.15]  # the canonical optimum's world offset, not turned
    d = ev.RELOOKS["label_world"](
        _ctx(p, est, label_pos=truth + [0.1, -0.42, 0.15], label_world_pos=fixed)
    )
    np.testing.assert_allclose(d.pose[:3], fixed)  # its own position, not label's
    assert not d.clamped and _looks_at(d.pose, est)
    assert ev.RELOOKS["label_world"](_ctx(p, est)).pose is None  # no optimum: absent

    def slow_load():  # the first decision of a worker process loads the network
        time.sleep(0.3)

    ctx = _ctx(p, est, net=slow_load)  # an empty mask: nothing to predict from, stay
    pose, clamped, predicted, _, seconds = ctx.prediction()
    assert not predicted and not clamped and seconds < 0.1  # the loading is not decision time
    assert ctx.prediction()[4] == seconds  # computed once per trial


def test_world_mean_offset_is_the_training_sets_mean(tmp_path):
    path = write_synthetic_samples(tmp_path / "s.zarr", 6, 2)
    g = zarr.open_group(str(path), mode="r")["train"]
    poses, p_obj = g["obj_pose"][:], g["p_cam_obj"][:]
    want = np.mean(
        [best_position(q[:3], q[3:], o) - q[:3] for q, o in zip(poses, p_obj, strict=True)], axis=0
    )
    np.testing.assert_allclose(ev.world_mean_offset(path), want)
    with pytest.raises(MvpError, match="dvc repro samples"):
        ev.world_mean_offset(tmp_path / "missing.zarr")


# ---- novel meshes from any folder -------------------------------------------------------------
def test_novel_mesh_dir_evaluates_a_folder_the_model_never_saw(setup, tmp_path):  # noqa: F811
    lab = tmp_path / "lab_objects"
    lab.mkdir()
    (lab / "mug.obj").write_text(box_obj((3.0, 3.0, 4.0)))
    (lab / "notes.txt").write_text("not a mesh")
    p, ck = setup(evaluate__novel_mesh_dir=str(lab), evaluate__oracle_views=2)
    main = ev.world._catalog(p.objects.model_dump_json(), ".")  # the catalog the model saw
    optima = {o.object_id: {"status": "ok", "position": LABEL_P_OBJ} for o in main}
    job = ev.prepare_job(p, ck, optima, world_offset=(0.05, -0.4, 0.2))
    cat = job.catalog()
    assert [cat[i].name for i in job.groups["novel"]] == ["mug"]
    assert all(cat[i].group == "similar" for i in job.groups["similar"])
    dets = {"antipodal": scripted([WIN])}
    r = ev.run_trial(job, "novel", 0, dets, ScriptedExecutor(), constant_quality)
    assert r.object_id == cat[job.groups["novel"][0]].object_id
    assert "label" not in r.views and "optimized" in r.views and r.label_obj is None

    for name, text, msg in (
        ("empty.obj", "", "file is empty"),
        ("flat.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "zero volume|cm across"),
    ):
        bad = tmp_path / f"bad_{name}"
        bad.mkdir()
        (bad / name).write_text(text)
        p2, _ = setup(evaluate__novel_mesh_dir=str(bad))
        with pytest.raises(MvpError, match=rf"evaluate\.novel_mesh_dir: mesh .*{name}.*({msg})"):
            ev.prepare_job(p2, ck, {})
    p3, _ = setup(evaluate__novel_mesh_dir=str(tmp_path / "nowhere"))
    with pytest.raises(MvpError, match="evaluate.novel_mesh_dir: .* is not a folder"):
        ev.prepare_job(p3, ck, {})
    (tmp_path / "no_meshes").mkdir()
    p4, _ = setup(evaluate__novel_mesh_dir=str(tmp_path / "no_meshes"))
    with pytest.raises(MvpError, match="holds no .obj or .stl"):
        ev.prepare_job(p4, ck, {})


# ---- mvp results on the tiny profile ----------------------------------------------------------
def test_results_command_on_the_tiny_profile(tmp_path, params_file):
    from stages.cli import app

    params = params_file(
        results__trials=2,
        results__oracle_views=2,
        results__bootstrap=200,
        results__cgn_methods=["initial", "optimized", "label"],
        evaluate__trials=80,
    )
    p, ck, optima, samples = stage_inputs(tmp_path, params)
    out = tmp_path / "out"
    args = ["results", "--checkpoint", str(ck), "--optima", str(optima), "--samples", str(samples)]
    args += ["--params", str(params), "--metrics", str(out / "results.json")]
    args += ["--report", str(out / "results.md"), "--plots", str(out / "plots")]
    from tests.test_contact_graspnet import REQUIRED, C

    cgn = REQUIRED or C.available()  # its second pass: 1 trial per group on 3 methods
    res = CliRunner().invoke(app, [*args, "--cgn-trials", "1" if cgn else "0"])
    assert res.exit_code == 0, res.output
    m = json.loads((out / "results.json").read_text())
    assert m["timing"]["trials"] == 4 and m["declutter"]["rounds"] == 0  # results.trials x 2
    if cgn:
        t = m["timing"]["contact_graspnet"]
        assert t["trials"] == 2 and t["methods"] == ["initial", "optimized", "label"]
        for g in ("similar", "novel"):
            assert set(m["contact_graspnet"][g]) == {"initial", "optimized", "label"}
            assert set(m["ci"]["contact_graspnet"][g]) >= {"optimized", "label", "optimized-label"}
        assert "`contact_graspnet` ran as a second pass" in (out / "results.md").read_text()
    assert m["timing"]["results_mode"] is True and m["timing"].get("mean_quality_views", 0) >= 0
    for det in ("antipodal", "tsdf"):
        for g in ("similar", "novel"):
            # every method but the critic relook, absent for a checkpoint without the head, and
            # the probes, which run only when named
            assert set(m[det][g]) == set(ev.METHODS) - {"critic"} - ev.PROBES
            ci = m["ci"][det][g]
            for k in ("optimized", "optimized-random", "optimized-heuristic", "optimized-label"):
                assert ci[k]["sr5"]["low"] <= ci[k]["sr5"]["diff"] <= ci[k]["sr5"]["high"]
            assert "optimized-world_mean" in ci and "share_oracle" in ci
            assert "label_admissible-label" in ci and "share_label_admissible" in ci
            assert "label_nearest-label" in ci and "label_admissible-label_nearest" in ci
        assert m["correlation"][det]["n_views"] == 0  # no per-view quality in results mode
    report = (out / "results.md").read_text()
    assert report.startswith("# Results") and "The comparisons that decide" in report
    assert "Table VIII" not in report and "2 paired trials per group" in report
    assert sorted(x.name for x in (out / "plots").iterdir() if x.name.startswith("fig_")) == sorted(
        ev.report.FIGURES
    )
    # bad input: one clear line, nothing written
    out2 = tmp_path / "out2"
    bad = [*args[:5], "--samples", str(tmp_path / "nope.zarr"), *args[7:]]
    bad = [a.replace(str(out), str(out2)) for a in bad]
    res = CliRunner().invoke(app, bad)
    assert res.exit_code == 2 and "dvc repro samples" in res.output
    assert not out2.exists()


def test_results_first_trial_continues_a_shorter_run(tmp_path, params_file):
    """--first-trial N runs trials N.. : the very outcomes of those trials in one longer run, so
    a run that stopped (or a second machine) extends it; scripts/share_by_trials.py joins them."""
    from stages.cli import app

    params = params_file(results__oracle_views=2, results__bootstrap=100, evaluate__trials=80)
    p, ck, optima, samples = stage_inputs(tmp_path, params)
    base = ["results", "--checkpoint", str(ck), "--optima", str(optima), "--samples", str(samples)]
    base += ["--params", str(params), "--cgn-trials", "0", "--methods", "initial,optimized"]

    def run(name: str, *extra: str) -> dict:
        out = tmp_path / name
        res = CliRunner().invoke(
            app,
            [*base, "--metrics", str(out / "m.json"), "--report", str(out / "r.md")]
            + ["--plots", str(out / "plots"), *extra],
        )
        assert res.exit_code == 0, res.output
        return json.loads((out / "m.json").read_text())

    whole = run("whole", "--trials", "3")
    tail = run("tail", "--trials", "1", "--first-trial", "2")
    assert tail["timing"]["first_trial"] == 2 and whole["timing"]["first_trial"] == 0
    for g in ("similar", "novel"):
        w, t = whole["per_trial"]["antipodal"][g], tail["per_trial"]["antipodal"][g]
        assert w["trial"] == [0, 1, 2] and t["trial"] == [2]
        assert t["object"] == w["object"][2:]
        for k in ("c1", "c5"):
            assert {m: v[2:] for m, v in w[k].items()} == t[k]
    res = CliRunner().invoke(app, [*base, "--first-trial", "-1"])
    assert res.exit_code == 2 and "--first-trial" in res.output


@pytest.mark.slow
def test_make_results_on_the_tiny_profile(tmp_path, params_file):
    """The Makefile target itself (the README's command), its paths overridden into tmp_path."""
    import os
    import subprocess

    from tests.conftest import REPO

    params = params_file(results__trials=1, results__oracle_views=1, results__bootstrap=100)
    p, ck, optima, samples = stage_inputs(tmp_path, params)
    out = tmp_path / "out"
    args = (
        f"--checkpoint {ck} --optima {optima} --samples {samples} --params {params} "
        f"--metrics {out}/results.json --report {out}/results.md --plots {out}/plots "
        "--cgn-trials 0"  # the Contact-GraspNet pass is tested above (test_results_command)
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    res = subprocess.run(
        [
            "make",
            "-C",
            str(REPO),
            "--no-print-directory",
            "-o",
            ".venv/.installed",
            "-o",
            ".venv/.installed-cgn",
            "results",
            f"RESULTS_ARGS={args}",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    m = json.loads((out / "results.json").read_text())
    assert m["timing"]["trials"] == 2 and "optimized-label" in m["ci"]["antipodal"]["similar"]
    assert (out / "results.md").read_text().startswith("# Results")


def test_merge_detector_adds_a_second_pass_only_where_it_ran(setup):  # noqa: F811
    """results.cgn_trials: the second pass's outcomes join the main run's views on the same
    poses; a method it did not run (here one sharing its view object with optimized, as
    `dataclasses.replace` leaves it) gets none; a pass from other poses is refused."""
    from dataclasses import replace

    from pipeline.evaluation.run import merge_detector

    p, _ = setup(evaluate__detectors=["antipodal", "contact_graspnet"], evaluate__bootstrap=200)
    main = [_trial("similar", t, {"initial": 1, "optimized": 2, "random": 0}) for t in range(30)]
    for r in main:  # optimized_aimed looked from the same pose: the same dicts
        r.views["optimized_aimed"] = replace(r.views["optimized"])
    extra = []
    for t in range(20):
        x = _trial("similar", t, {"initial": 0, "optimized": 3})
        for v in x.views.values():
            v.outcomes["contact_graspnet"] = v.outcomes.pop("antipodal")
            v.reasons["contact_graspnet"] = v.reasons.pop("antipodal")
        extra.append(x)
    merge_detector(main, extra, "contact_graspnet")
    assert "contact_graspnet" in main[0].views["optimized"].outcomes
    assert "contact_graspnet" not in main[0].views["optimized_aimed"].outcomes
    assert "contact_graspnet" not in main[0].views["random"].outcomes
    assert "contact_graspnet" not in main[25].views["optimized"].outcomes
    m = ev.aggregate(main, [], p)
    assert set(m["contact_graspnet"]["similar"]) == {"initial", "optimized"}
    assert m["contact_graspnet"]["similar"]["optimized"]["sr5"] == pytest.approx(60.0)
    assert m["ci"]["contact_graspnet"]["similar"]["optimized"]["sr5"]["diff"] == pytest.approx(60)
    assert m["coverage"]["similar"]["initial"] == 30  # the main detector's trials
    assert set(m["antipodal"]["similar"]) == {"initial", "optimized", "optimized_aimed", "random"}
    ev.report_markdown(m, p)
    moved = [_trial("similar", 0, {"initial": 0})]
    moved[0].views["initial"].cam_pose = np.ones(7)
    moved[0].views["initial"].outcomes["contact_graspnet"] = [False] * 5
    with pytest.raises(MvpError, match="not paired"):
        merge_detector(main, moved, "contact_graspnet")
