"""Evaluation (Procedure 1): SR arithmetic through the trial loop, seeding, bad input, end to end."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from pipeline import evaluation as ev
from pipeline.config import load_params
from pipeline.errors import MvpError
from pipeline.geometry import quat_to_matrix
from pipeline.grasps.physics import GraspResult
from pipeline.grasps.types import Grasps
from pipeline.inference import checkpoint_payload, params_hash
from pipeline.model.mvpnet import build_model
from pipeline.sim.layout import Layout
from pipeline.views import admissible
from tests.samples_fixture import write_synthetic_samples

WIN, LOSE = 0.071, 0.02  # scripted widths: the fake executor succeeds iff width > 0.05


# every relook a checkpoint without the critic head runs (the critic relook is absent there)
PLAIN = tuple(m for m in ev.RESULTS_METHODS if m != "critic")  # what runs when none are named


def make_checkpoint(path, params):
    torch.manual_seed(0)
    net = build_model(params.model)
    phash = params_hash(params.model, params.train)
    torch.save(
        checkpoint_payload(
            net, params.model, params.samples.n_points, params.samples.mask_size, phash
        ),
        path,
    )
    return path


def stage_inputs(tmp_path, params_path):
    """What ``mvp evaluate`` / ``mvp results`` read, for a tiny params file: (params,
    checkpoint, optima JSON with one ok label per catalog object, synthetic samples store)."""
    p = load_params(params_path)
    ck = make_checkpoint(tmp_path / "mvpnet.pt", p)
    optima = tmp_path / "optima.json"
    optima.write_text(json.dumps({o.object_id: optimum_record() for o in ev.eval_catalog(p)}))
    samples = write_synthetic_samples(tmp_path / "samples.zarr", 4, 1)
    return p, ck, optima, samples


@pytest.fixture
def setup(tmp_path, params_file):
    def make(**overrides):
        p = load_params(params_file(**overrides))
        ck = make_checkpoint(tmp_path / "mvpnet.pt", p)
        return p, ck

    return make


def scripted(widths):
    """A detector that returns identity poses (camera frame) with the given widths, best first."""

    def detect(view, rng, params):
        n = len(widths)
        return Grasps(
            np.tile(np.eye(4), (n, 1, 1)), np.array(widths, float), np.linspace(1, 0.5, n)
        )

    return detect


class ScriptedExecutor:
    """Succeeds iff width > 0.05; checks the state was reset to S0 before every candidate."""

    def __init__(self):
        self.calls = []
        self.s0 = None

    def __call__(self, model, data, T_world, width, cfg, object_body):
        if self.s0 is None:
            self.s0 = data.qpos.copy()
        assert np.allclose(data.qpos, self.s0), "candidate executed without a reset to S0"
        self.calls.append((T_world.copy(), width, object_body))
        data.qpos[0] += 0.05  # disturb the object: the next candidate must see S0 again
        ok = width > 0.05
        return GraspResult(ok, "success" if ok else "no_contact", 0, 0.1 if ok else 0.0)


def constant_quality(view, rng, cfg):
    return np.full(cfg.repeats, 0.5)


LABEL_P_OBJ = [0.0, -0.42, 0.18]  # an admissible optimum in the object frame (toy catalog)


def optimum_record() -> dict:
    """An object's optima.json record: the Eq. 1 optimum, three yaw bins (``label_yaw``), the
    outer ones elsewhere so that label_yaw looks from its own pose on some trials, and two
    ranked views (``label_admissible``), the optimum first."""
    bins = [(-30.0, [-0.05, -0.42, 0.18]), (0.0, LABEL_P_OBJ), (30.0, [0.05, -0.42, 0.18])]
    return {
        "status": "ok",
        "position": LABEL_P_OBJ,
        "yaw_bins": [{"yaw_deg": y, "status": "ok", "position": q} for y, q in bins],
        "ranked": {
            "views": [0, 1],
            "positions": [LABEL_P_OBJ, [0.0, -0.38, 0.24]],
            "scores": [0.9, 0.8],
        },
    }


WORLD_OFFSET = (0.05, -0.40, 0.20)


def full_job(p, ck):
    """A job where every method applies: an Eq. 1 optimum with yaw bins for every object and a
    training offset (``label``, ``label_yaw`` and ``world_mean`` otherwise stay absent)."""
    cat = ev.eval_catalog(p)
    optima = {o.object_id: optimum_record() for o in cat}
    return ev.prepare_job(p, ck, optima, world_offset=WORLD_OFFSET)


def fresh(r):
    """The views of a trial that were rendered, detected and executed (not shared)."""
    return [m for m, v in r.views.items() if v.shared_with is None]


def test_sr_arithmetic_through_the_trial_loop(setup):
    p, ck = setup(evaluate__trials=2, evaluate__oracle_views=2, evaluate__declutter_rounds=0)
    job = full_job(p, ck)
    dets = {
        "antipodal": scripted([WIN, LOSE, WIN, WIN, LOSE, WIN]),  # top-5: c1 = 1, c5 = 3
        "tsdf": scripted([LOSE, WIN]),  # only two candidates: c1 = 0, c5 = 1 (of 5)
    }
    results = []
    for g in ("similar", "novel"):
        for i in range(2):
            exe = ScriptedExecutor()
            r = ev.run_trial(job, g, i, dets, exe, constant_quality)
            assert set(r.views) == set(PLAIN)
            # methods that land on the same pose share its grasps; every other view executes
            assert len(exe.calls) == len(fresh(r)) * (5 + 2)
            for v in r.views.values():
                if v.shared_with is not None:
                    np.testing.assert_array_equal(v.cam_pose, r.views[v.shared_with].cam_pose)
            # grasp poses reach physics in the world frame: identity in the camera = the camera
            T0 = exe.calls[0][0]
            np.testing.assert_allclose(T0[:3, 3], r.views["initial"].cam_pose[:3], atol=1e-9)
            assert {c[2] for c in exe.calls} == {"obj_0"}
            results.append(r)
    m = ev.aggregate(results, [], p)
    for g in ("similar", "novel"):
        for meth in PLAIN:
            assert m["antipodal"][g][meth]["sr1"] == 100.0
            assert m["antipodal"][g][meth]["sr5"] == pytest.approx(60.0)
            assert m["tsdf"][g][meth]["sr1"] == 0.0
            assert m["tsdf"][g][meth]["sr5"] == pytest.approx(20.0)
        assert m["ci"]["antipodal"][g]["oracle"]["sr5"]["diff"] == pytest.approx(0.0)
        assert m["antipodal"][g]["initial"]["travel_m"] == 0.0
        assert m["antipodal"][g]["random"]["travel_m"] > 0.0
    assert m["reasons"]["tsdf"]["similar"]["initial"] == {"no_contact": 2, "success": 2}


def test_same_seed_same_trials_in_any_order(setup):
    p, ck = setup(evaluate__oracle_views=2)
    job = full_job(p, ck)
    j1, pl1, _ = ev.draw_scene(job, "similar", 0)
    j2, pl2, _ = ev.draw_scene(job, "similar", 0)
    assert j1 == j2 and np.array_equal(pl1[0].pos, pl2[0].pos)
    assert np.array_equal(pl1[0].quat, pl2[0].quat) and pl1[0].scale == pl2[0].scale
    others = [ev.draw_scene(job, "similar", i)[1][0] for i in range(1, 4)]
    assert any(not np.array_equal(o.pos, pl1[0].pos) for o in others)

    dets = {"antipodal": scripted([WIN, LOSE]), "tsdf": scripted([LOSE])}

    def poses(group, trial):
        r = ev.run_trial(job, group, trial, dets, ScriptedExecutor(), constant_quality)
        return np.stack([r.views[m].cam_pose for m in PLAIN])

    alone = poses("similar", 1)
    poses("novel", 0)  # another trial first: no state may leak between trials
    np.testing.assert_array_equal(poses("similar", 1), alone)
    assert not np.allclose(poses("similar", 0), alone)


def test_relooks_use_the_estimated_centre_not_the_true_pose(setup, monkeypatch):
    """Random, heuristic and oracle cameras look at the centre estimated from the initial cloud
    (what the robot sees), which is also the centre of MVPNet's admissible region."""
    p, ck = setup(evaluate__oracle_views=2)
    job = full_job(p, ck)
    seen = []
    estimate = ev.estimated_centre

    def spy(view, params):
        seen.append((view.cam_pose.copy(), estimate(view, params)))
        return seen[-1][1]

    monkeypatch.setattr(ev.relook, "estimated_centre", spy)
    dets = {"antipodal": scripted([WIN]), "tsdf": scripted([LOSE])}
    r = ev.run_trial(job, "similar", 0, dets, ScriptedExecutor(), constant_quality)
    assert len(seen) == 1
    cam0, c = seen[0]
    np.testing.assert_array_equal(cam0, r.views["initial"].cam_pose)
    truth = ev.draw_scene(job, "similar", 0)[1][0].pos
    assert np.linalg.norm(c - truth) > 1e-4  # estimated from the seen surface, not the pose
    for m in ("random", "heuristic", "oracle", "label", "world_mean"):
        pose = r.views[m].cam_pose
        axis = quat_to_matrix(pose[3:])[:, 2]
        off = c - pose[:3]
        assert np.linalg.norm(off - axis * (off @ axis)) < 1e-9, m  # c on the optical axis


def test_estimated_centre_without_points_is_on_the_optical_axis(setup):
    p, _ = setup()
    view = ev.View(
        cam_pose=np.array([0.1, -0.4, 0.6, 1.0, 0.0, 0.0, 0.0]),
        depth=np.zeros((2, 2), np.float32),
        mask=np.zeros((2, 2), bool),
        obj_points=np.zeros((0, 3), np.float32),
        scene_points=np.zeros((0, 3), np.float32),
        table=(np.array([0.0, 0.0, 1.0]), -0.4),
        intrinsics=(2.0, 2.0, 0.5, 0.5),
    )
    d = float(np.mean(p.views.distance_m))
    np.testing.assert_allclose(ev.estimated_centre(view, p), [0.1, -0.4, 0.6 + d])
    # two points 2 cm apart across the ray: centroid at 0.5 m, lateral std 1 cm / sqrt(2)
    # over the two eigen-directions (1 cm and 0) -> moved back 0.93 x 0.5 cm along the ray
    pts = np.array([[-0.01, 0.0, 0.5], [0.01, 0.0, 0.5]], np.float32)
    view = dataclasses.replace(view, obj_points=pts)
    np.testing.assert_allclose(ev.estimated_centre(view, p), [0.1, -0.4, 1.1 + 0.93 * 0.005])


def test_clamp_and_heuristic_stay_admissible(setup):
    p, _ = setup()
    lay = Layout.from_config(p.scene)
    centre = np.array([0.0, lay.setback, lay.table_z + 0.03])
    rng = np.random.default_rng(0)
    inside = centre + np.array([0.0, -0.45, 0.1])
    pos, moved = ev.clamp_to_region(inside, centre, p.views, lay, rng)
    assert not moved and np.array_equal(pos, inside)
    for far in ([0.5, -0.2, 0.1], [0.0, -0.1, 0.9], [0.0, -2.0, 0.0], [np.nan, 0.0, 0.0]):
        pos, moved = ev.clamp_to_region(centre + np.array(far), centre, p.views, lay, rng)
        assert moved and admissible(pos[None], centre, p.views, lay)[0]
    h = ev.heuristic_position(centre, p.views, lay)
    assert admissible(h[None], centre, p.views, lay)[0]
    assert abs(h[0] - centre[0]) < 1e-9  # frontal: azimuth 0


def test_bad_checkpoint_or_detector_fails_before_any_trial(setup, tmp_path, monkeypatch):
    p, ck = setup()
    ran = []
    monkeypatch.setattr(ev.run, "_task", lambda job, args: ran.append(args))
    compute = p.compute
    with pytest.raises(MvpError, match="no checkpoint"):
        ev.evaluate(p, tmp_path / "missing.pt", {}, compute)
    other = p.model_copy(update={"model": p.model.model_copy(update={"width": 16})})
    make_checkpoint(tmp_path / "other.pt", other)
    with pytest.raises(MvpError, match=r"another model config.*model\.width"):
        ev.evaluate(p, tmp_path / "other.pt", {}, compute)
    bad = p.model_copy(
        update={"evaluate": p.evaluate.model_copy(update={"detectors": ("graspnet",)})}
    )
    with pytest.raises(MvpError, match="evaluate.detectors"):
        ev.evaluate(bad, ck, {}, compute)
    assert ran == []


def test_stage_end_to_end_on_a_tiny_profile(setup, tmp_path, params_file):
    from stages.cli import app

    params = params_file(
        evaluate__trials=1,
        evaluate__oracle_views=2,
        evaluate__correlation_views=10,
        evaluate__declutter_rounds=1,
    )
    p, ck, optima, samples = stage_inputs(tmp_path, params)
    out = tmp_path / "out"
    args = [
        "evaluate",
        "--checkpoint",
        str(ck),
        "--optima",
        str(optima),
        "--samples",
        str(samples),
        "--params",
        str(params),
        "--metrics",
        str(out / "evaluate.json"),
        "--report",
        str(out / "evaluate.md"),
        "--plots",
        str(out / "plots"),
    ]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    m = json.loads((out / "evaluate.json").read_text())
    for det in ("antipodal", "tsdf"):
        for g in ("similar", "novel"):
            for meth in PLAIN:
                row = m[det][g][meth]
                assert set(row) == {"sr1", "sr5", "travel_m", "decision_s"}
                assert 0.0 <= row["sr5"] <= 100.0 and row["sr1"] in (0.0, 100.0)
        assert m["correlation"][det]["n_views"] == len(PLAIN) * 2  # one trial per group
    assert m["antipodal"]["similar"]["oracle"]["decision_s"] > 0
    assert m["declutter"]["initial"]["objects"] == 3
    assert m["timing"]["mean_trial_s"] > 0
    report = (out / "evaluate.md").read_text()
    assert "| antipodal | **Optimized (MVPNet)** |" in report and "Table VIII" in report
    pngs = sorted(x.name for x in (out / "plots").iterdir())
    assert [x for x in pngs if not x.startswith("fig_")] == ["novel_000.png", "similar_000.png"]
    assert set(ev.report.FIGURES) <= set(pngs)
    assert not list(out.glob(".*tmp*"))

    bad = CliRunner().invoke(app, [*args[:2], str(tmp_path / "nope.pt"), *args[3:]])
    assert bad.exit_code == 2 and "no checkpoint" in bad.output


@pytest.mark.slow  # a local cluster and 12 physics views: ~20 s
def test_trials_on_two_workers_equal_the_synchronous_run(tmp_path, params_file):
    """The Job reaches the workers once (map_items' shared): each trial and declutter round
    must come out as it does in this process, poses and outcomes alike."""
    params = params_file(evaluate__trials=2, evaluate__declutter_rounds=1)
    p, ck, optima, _ = stage_inputs(tmp_path, params)
    labels = json.loads(optima.read_text())
    methods = ("initial", "optimized", "heuristic")
    runs = {}
    for scheduler in ("synchronous", "local"):
        compute = p.compute.model_copy(update={"scheduler": scheduler, "workers": 2})
        metrics, results = ev.evaluate(p, ck, labels, compute, results_mode=True, methods=methods)
        runs[scheduler] = metrics, results
    (ma, a), (mb, b) = runs["synchronous"], runs["local"]
    assert ma["declutter"] == mb["declutter"] and ma["declutter"]["initial"]["objects"] == 3
    assert len(a) == len(b) == 4  # 2 trials x 2 groups
    for ra, rb in zip(a, b, strict=True):
        assert (ra.group, ra.trial) == (rb.group, rb.trial)
        assert set(ra.views) == set(rb.views) == set(methods)
        for m in methods:
            va, vb = ra.views[m], rb.views[m]
            np.testing.assert_array_equal(va.cam_pose, vb.cam_pose)
            assert va.outcomes == vb.outcomes and va.reasons == vb.reasons
