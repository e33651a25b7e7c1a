"""Labels re-ranked where the world forbids the optimum (docs/admissible_labels.md): optima.json's
``ranked`` views, ``samples.label: eq1_admissible`` / ``eq1_nearest`` and the
``label_admissible`` / ``label_nearest`` relooks."""

from __future__ import annotations

import numpy as np
import pytest
import zarr

from pipeline.config import ComputeConfig, ConfigError, OptimumConfig, load_params
from pipeline.dataset.samples import (
    admissible_optimum,
    at_wall,
    generate_samples,
    label_optimum,
    split_indices,
    wall_sample,
)
from pipeline.errors import MvpError
from pipeline.geometry import best_position, yaw_quat
from pipeline.optimum import bin_optimum, find_optimum
from pipeline.sim.catalog import build_catalog
from pipeline.sim.layout import Layout
from pipeline.views import admissible

FRONT = [0.05, -0.42, 0.12]  # admissible at the tiny profile's poses (tests/test_yaw_labels.py)
FAR = [0.0, -1.5, 0.3]  # 1.5 m away: beyond views.distance_m at every pose


def test_ranked_views_are_the_best_positive_ones_best_first():
    rng = np.random.default_rng(0)
    pos = rng.uniform(-0.3, 0.3, (40, 3))
    scores = rng.uniform(0, 1, 40)
    scores[[3, 7]] = 0.0  # never ranked: no grasp
    rec = find_optimum(pos, scores, np.ones(40, bool), OptimumConfig(top_m=4, ranked=10))
    r = rec["ranked"]
    want = np.argsort(-scores, kind="stable")[:10]
    assert r["views"] == want.tolist() and r["views"][0] == rec["best_view"]
    np.testing.assert_array_equal(r["positions"], pos[want])
    assert r["scores"] == sorted(r["scores"], reverse=True) and min(r["scores"]) > 0
    few = find_optimum(pos, scores, np.ones(40, bool), OptimumConfig(ranked=64))
    assert len(few["ranked"]["views"]) == 38  # every positive view, no more
    failed = find_optimum(pos, np.zeros(40), np.ones(40, bool), OptimumConfig())
    assert failed["status"] == "failed" and failed["ranked"]["views"] == []
    # a yaw bin's ranked views index the object's full view list, as its best view does
    idx = np.arange(40, 80)
    cam = np.concatenate([np.zeros((80, 3)), np.tile([1.0, 0, 0, 0], (80, 1))], axis=1)
    cam[idx, :3] = pos
    obj = np.tile([0.0, 0, 0, 1, 0, 0, 0], (80, 1))
    b = bin_optimum(cam, obj, np.r_[np.zeros(40), scores], np.ones(80, bool), idx, 0.0,
                    OptimumConfig(top_m=4, ranked=10))  # fmt: skip
    assert b["ranked"]["views"] == (want + 40).tolist() and b["best_view"] == int(want[0]) + 40


def _pose(params, yaw_deg=10.0):
    lay = Layout.from_config(params.scene)
    centre = np.array([0.0, 0.0, params.scene.table_height_m + 0.03])
    return np.array([*centre, *yaw_quat(np.radians(yaw_deg))]), lay


def test_admissible_optimum_is_the_optimum_where_it_can_be_and_the_next_best_elsewhere(
    params_file,
):
    params = load_params(params_file())
    pose, lay = _pose(params)
    ranked = {"views": [0, 1, 2], "positions": [FAR, [0.0, -1.4, 0.2], FRONT], "scores": [3, 2, 1]}
    front_first = {"status": "ok", "position": FRONT, "ranked": ranked}
    np.testing.assert_array_equal(admissible_optimum(front_first, pose, params.views, lay), FRONT)
    # the optimum 1.5 m out: the best admissible ranked view, skipping the second one (1.4 m)
    far = {"status": "fallback", "position": FAR, "ranked": ranked}
    p = admissible_optimum(far, pose, params.views, lay)
    np.testing.assert_array_equal(p, FRONT)
    t = best_position(pose[:3], pose[3:], p)
    assert admissible(t[None], pose[:3], params.views, lay)[0]
    none = {"status": "ok", "position": FAR, "ranked": {**ranked, "positions": [FAR, FAR]}}
    assert admissible_optimum(none, pose, params.views, lay) is None
    assert admissible_optimum({"status": "failed"}, pose, params.views, lay) is None
    with pytest.raises(MvpError, match=r"ranked views .*dvc repro optimum"):
        admissible_optimum({"status": "ok", "position": FAR}, pose, params.views, lay)
    with pytest.raises(MvpError, match="admissible_optimum"):
        label_optimum(far, pose, pose, "eq1_admissible")


def test_nearest_pick_is_the_admissible_view_nearest_the_optimum_not_the_best(params_file):
    params = load_params(params_file())
    pose, lay = _pose(params)
    near = [0.0, -0.55, 0.2]  # admissible, 0.96 m from FAR's Eq. 1 position; FRONT 1.10 m
    ranked = {"views": [0, 1, 2], "positions": [FAR, FRONT, near], "scores": [3, 2, 1]}
    far = {"status": "ok", "position": FAR, "ranked": ranked}
    np.testing.assert_array_equal(admissible_optimum(far, pose, params.views, lay), FRONT)
    p = admissible_optimum(far, pose, params.views, lay, "nearest")
    np.testing.assert_array_equal(p, near)
    t = best_position(pose[:3], pose[3:], p)
    assert admissible(t[None], pose[:3], params.views, lay)[0]
    # the optimum itself wherever it is admissible (distance 0), whatever is ranked first
    ranked_near = {"views": [0, 1], "positions": [near, FAR], "scores": [2, 1]}
    front = {"status": "ok", "position": FRONT, "ranked": ranked_near}
    np.testing.assert_array_equal(
        admissible_optimum(front, pose, params.views, lay, "nearest"), FRONT
    )
    with pytest.raises(MvpError, match="pick must be best or nearest"):
        admissible_optimum(far, pose, params.views, lay, "closest")
    with pytest.raises(MvpError, match="admissible_optimum"):
        label_optimum(far, pose, pose, "eq1_nearest")


@pytest.mark.parametrize("label", ["eq1_admissible", "eq1_nearest"])
def test_admissible_samples_take_the_admissible_view_where_eq1_cannot(tmp_path, params_file, label):
    """Every object's optimum is 1.5 m out: eq1 rejects every draw and fails, eq1_admissible
    and eq1_nearest label every sample with the ranked view that is admissible."""
    ranked = {"views": [0, 1], "positions": [FAR, FRONT], "scores": [2.0, 1.0]}
    params = load_params(params_file(samples__count=12, samples__label=label))
    optima = {
        o.object_id: {"status": "fallback", "position": FAR, "ranked": ranked}
        for o in build_catalog(params.objects)
    }
    out = tmp_path / "s.zarr"
    sync = ComputeConfig(scheduler="synchronous")
    summary = generate_samples(params, optima, out, tmp_path / "s.json", sync)
    assert summary["count"] == 12  # (a draw where FRONT too is blocked is still redrawn)
    root = zarr.open_group(str(out), mode="r")
    lay = Layout.from_config(params.scene)
    for split in ("train", "test"):
        g = root[split]
        for pose, p in zip(g["obj_pose"][:], g["p_cam_obj"][:], strict=True):
            np.testing.assert_allclose(p, FRONT, atol=1e-6)
            t = best_position(pose[:3].astype(float), pose[3:].astype(float), p.astype(float))
            assert admissible(t[None], pose[:3].astype(float), params.views, lay)[0]
    eq1 = load_params(params_file(samples__count=12, samples__label="eq1"))
    with pytest.raises(MvpError, match="optimum_inadmissible"):
        generate_samples(eq1, optima, tmp_path / "e.zarr", tmp_path / "e.json", sync)
    assert not (tmp_path / "e.zarr").exists()  # nothing half-written


def test_wall_share_draws_that_share_of_samples_at_wall_poses(tmp_path, params_file):
    """samples.wall_share: the samples wall_sample() names are drawn where Eq. 1 carries the
    optimum out of the region, the others where it does not; at 0 it names none."""
    edge = [0.37, -0.26, 0.12]  # azimuth 55 deg of the tiny profile's +-60: out at some yaws
    ranked = {"views": [0, 1], "positions": [edge, FRONT], "scores": [2.0, 1.0]}
    kw = dict(
        samples__count=24, samples__test_fraction=0.5, samples__label="eq1_nearest",
        samples__max_draws=80,
    )  # fmt: skip
    wall_params = params_file(samples__wall_share=0.5, **kw)
    params = load_params(wall_params)
    optima = {
        o.object_id: {"status": "ok", "position": edge, "ranked": ranked}
        for o in build_catalog(params.objects)
    }
    want = np.array([wall_sample(params, i) for i in range(24)])
    assert 0 < want.sum() < 24  # both kinds, from the stream's own draws
    assert want.tolist() == [wall_sample(params, i) for i in range(24)]  # keyed, not stateful
    sync = ComputeConfig(scheduler="synchronous")
    summary = generate_samples(params, optima, tmp_path / "w.zarr", tmp_path / "w.json", sync)
    assert summary["count"] == 24
    root = zarr.open_group(str(tmp_path / "w.zarr"), mode="r")
    lay = Layout.from_config(params.scene)
    rec = next(iter(optima.values()))  # every object's record is the same
    got = np.zeros(24, dtype=bool)
    for split, idx in split_indices(params).items():
        for i, pose in zip(idx, root[split]["obj_pose"][:], strict=True):
            got[i] = at_wall(rec, pose.astype(float), params.views, lay)
    np.testing.assert_array_equal(got, want)
    # share 0: the poses fall as drawn, 17 of 24 at the walls here, so the pattern above is
    # the share's doing
    free = load_params(params_file(**kw))
    assert not any(wall_sample(free, i) for i in range(24))
    generate_samples(free, optima, tmp_path / "f.zarr", tmp_path / "f.json", sync)
    g = zarr.open_group(str(tmp_path / "f.zarr"), mode="r")
    free_wall = np.zeros(24, dtype=bool)
    for split, idx in split_indices(free).items():
        for i, pose in zip(idx, g[split]["obj_pose"][:], strict=True):
            free_wall[i] = at_wall(rec, pose.astype(float), free.views, lay)
    assert free_wall.sum() == 17 and (free_wall != want).any()
    # scripts/wall_errors.py splits a network's test error at those poses
    _wall_errors_split_the_test_error(tmp_path, wall_params, params, want, optima)
    few = load_params(params_file(**{**kw, "samples__max_draws": 1, "samples__wall_share": 0.5}))
    with pytest.raises(MvpError, match=r"most for samples.wall_share .*raise samples.max_draws"):
        generate_samples(few, optima, tmp_path / "x.zarr", tmp_path / "x.json", sync)
    assert not (tmp_path / "x.zarr").exists()  # nothing half-written
    with pytest.raises(ConfigError, match="samples.wall_share.*eq1_admissible or eq1_nearest"):
        load_params(params_file(samples__wall_share=0.5))


def _wall_errors_split_the_test_error(tmp_path, params_path, params, want, optima):
    import importlib.util
    import json
    from pathlib import Path

    import torch

    from pipeline.dataset.loader import SamplesDataset, make_loader
    from pipeline.inference import checkpoint_payload, load_model, params_hash
    from pipeline.model.mvpnet import build_model
    from pipeline.training import evaluate_split

    spec = importlib.util.spec_from_file_location(
        "wall_errors", Path(__file__).resolve().parents[1] / "scripts" / "wall_errors.py"
    )
    we = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(we)
    torch.manual_seed(0)
    net = build_model(params.model).eval()
    ck = tmp_path / "m.pt"
    payload = checkpoint_payload(
        net, params.model, params.samples.n_points, params.samples.mask_size,
        params_hash(params.model, params.train),
    )  # fmt: skip
    torch.save(payload, ck)
    (tmp_path / "optima.json").write_text(json.dumps(optima))
    out = tmp_path / "rows.json"
    argv = ["--params", str(params_path), "--optima", str(tmp_path / "optima.json")]
    store = tmp_path / "w.zarr"
    torch.manual_seed(1)
    net2 = build_model(params.model).eval()
    ck2 = tmp_path / "m2.pt"
    torch.save({**payload, "state_dict": net2.state_dict()}, ck2)
    runs = ["--run", f"w={ck}@{store}", "--run", f"w2={ck2}@{store}", "--paired", "w,w2"]
    assert we.main([*argv, *runs, "--json", str(out)]) == 0
    got = json.loads(out.read_text())
    row, row2 = got["rows"]
    for p in got["paired"]:  # w2 - w over the same samples, at each kind of pose
        key = p["poses"]
        assert p["n"] == row[f"n_{key}"] and p["low"] <= p["diff_cm"] <= p["high"]
        assert p["diff_cm"] == pytest.approx(row2[f"{key}_cm"] - row[f"{key}_cm"], abs=1e-9)
    assert sorted(p["poses"] for p in got["paired"]) == ["elsewhere", "wall"]
    test_idx = split_indices(params)["test"]
    assert row["n"] == len(test_idx) == row["n_wall"] + row["n_elsewhere"]
    assert row["n_wall"] == int(want[test_idx].sum())  # the poses the share put at the walls
    assert 0 < row["n_wall"] < row["n"]
    whole = (row["n_wall"] * row["wall_cm"] + row["n_elsewhere"] * row["elsewhere_cm"]) / row["n"]
    assert row["all_cm"] == pytest.approx(whole, rel=1e-9)
    lm = load_model(ck, trace=False)
    loader = make_loader(SamplesDataset(store, "test", shuffle=False), 8)
    want_cm = evaluate_split(lm.net, loader, 0.1, "cpu")["trans_err_cm"]
    assert row["all_cm"] == pytest.approx(want_cm, rel=1e-6)  # metrics/train.json's measure
    for key in ("wall", "elsewhere"):  # counts of predictions leaving the region
        assert 0 <= row[f"{key}_leaves_wall_reasons"] <= row[f"{key}_leaves"] <= row[f"n_{key}"]
    # a network that always looks from 5 m away leaves the region at every test sample
    far = build_model(params.model).eval()
    with torch.no_grad():
        far.head.net[-1].weight.zero_()
        far.head.net[-1].bias[:3] = torch.tensor([0.0, 0.0, 5.0])
    torch.save({**payload, "state_dict": far.state_dict()}, tmp_path / "far.pt")
    assert we.main([*argv, "--run", f"far={tmp_path / 'far.pt'}@{store}", "--json", str(out)]) == 0
    (rf,) = json.loads(out.read_text())["rows"]
    assert (rf["wall_leaves"], rf["elsewhere_leaves"]) == (rf["n_wall"], rf["n_elsewhere"])
    from pipeline.inference import routed_payload

    torch.save(routed_payload(ck, tmp_path / "far.pt"), tmp_path / "routed.pt")  # refused
    assert we.main([*argv, "--run", f"r={tmp_path / 'routed.pt'}@{store}"]) == 2
    assert we.main([*argv, "--run", f"w={tmp_path / 'none.pt'}@{store}"]) == 2
    assert we.main([*argv, "--run", "no-at-sign"]) == 2
    assert we.main([*argv, "--run", f"w={ck}@{store}", "--paired", "w,x"]) == 2


def test_label_jumps_measures_each_pick_from_the_clamped_optimum(params_file, tmp_path):
    import importlib.util
    from pathlib import Path

    from pipeline.evaluation.relook import clamp_to_region

    spec = importlib.util.spec_from_file_location(
        "label_jumps", Path(__file__).resolve().parents[1] / "scripts" / "label_jumps.py"
    )
    lj = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(lj)
    params = load_params(params_file())
    pose, lay = _pose(params)
    near = [0.0, -0.55, 0.2]
    ranked = {"views": [0, 1, 2], "positions": [FAR, FRONT, near], "scores": [3, 2, 1]}
    optima = {
        "far": {"status": "ok", "position": FAR, "ranked": ranked},
        "front": {"status": "ok", "position": FRONT, "ranked": ranked},  # admissible: no row
    }
    d = lj.jumps(params, optima, ["far", "front"], np.stack([pose, pose]), [0, 1])
    assert d.shape == (1, 2)
    t0 = best_position(pose[:3], pose[3:], np.asarray(FAR, float))
    clamped, moved = clamp_to_region(t0, pose[:3], params.views, lay, np.random.default_rng(0))
    assert moved
    for k, p in enumerate((FRONT, near)):
        t = best_position(pose[:3], pose[3:], np.asarray(p, float))
        assert d[0, k] == pytest.approx(np.linalg.norm(t - clamped))
    assert d[0, 1] < d[0, 0]  # the nearest pick moves less
    assert lj.main(["--samples", str(tmp_path / "none.zarr")]) == 2
