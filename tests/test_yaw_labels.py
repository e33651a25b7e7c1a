"""Labels that respect the walls at the sample's yaw (docs/yaw_labels.md): candidate views at
several ``render.yaws_deg``, an optimum per yaw bin, ``samples.label: yaw`` and ``label_yaw``."""

from __future__ import annotations

import json

import numpy as np
import pytest
import zarr
from typer.testing import CliRunner

from pipeline import evaluation as ev
from pipeline.config import ComputeConfig, ConfigError, load_params
from pipeline.dataset.samples import generate_samples, label_optimum, optimum_at_yaw
from pipeline.errors import MvpError
from pipeline.geometry import quat_mul, quat_to_matrix, relative_yaw, yaw_quat, yawed
from pipeline.optimum import positions_in_object
from pipeline.render import yaw_order
from pipeline.scoring import load_object, view_observation
from pipeline.sim.catalog import build_catalog
from stages.cli import app
from tests.test_evaluation import setup, stage_inputs  # noqa: F401 (fixture)

runner = CliRunner()
YAWS = [20.0, 0.0, -20.0]  # the canonical yaw in the middle: it is still stored first


def _cli(*args):
    res = runner.invoke(app, [str(a) for a in args])
    assert res.exit_code == 0, res.output
    return res


def test_yawed_and_relative_yaw_invert_each_other():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        pose = np.concatenate([rng.normal(size=3), q])
        yaw = float(rng.uniform(-3.0, 3.0))
        turned = yawed(pose, yaw)
        np.testing.assert_array_equal(turned[:3], pose[:3])
        assert turned[3] >= 0
        assert relative_yaw(turned[3:], pose[3:]) == pytest.approx(yaw, abs=1e-9)
        # the same rotation as yaw_quat(yaw) ⊗ q
        np.testing.assert_allclose(
            quat_to_matrix(turned[3:]), quat_to_matrix(quat_mul(yaw_quat(yaw), q)), atol=1e-12
        )
    assert yaw_order(YAWS) == [0.0, 20.0, -20.0]


def test_yaws_are_validated(tmp_path, params_file):
    for bad in ([0.0, 0.0], [200.0], []):
        path = params_file(render__yaws_deg=bad)
        with pytest.raises(ConfigError, match="render.yaws_deg"):
            load_params(path)


@pytest.fixture
def yaw_runs(tmp_path, mesh_dir, params_file):
    """render + score + optimum of one object at a single yaw and at YAWS (6 views each)."""
    for p in sorted(mesh_dir.iterdir())[1:]:
        p.unlink()
    out = {}
    for name, yaws in (("flat", [0.0]), ("yaw", YAWS)):
        params = params_file(render__n_views=6, render__yaws_deg=yaws)
        params = params.rename(tmp_path / f"{name}.yaml")
        d = tmp_path / name
        _cli("render", "--out", d / "views", "--params", params)
        _cli("score", "--views", d / "views", "--scores", d / "scores", "--params", params)
        _cli(
            "optimum",
            *("--views", d / "views", "--scores", d / "scores", "--optima", d / "optima.json"),
            *("--plots", d / "plots", "--params", params),
        )
        out[name] = (d, params)
    return out


def test_yaw_bins_keep_the_canonical_views_scores_and_optimum(yaw_runs):
    (flat, _), (yaw, _) = yaw_runs["flat"], yaw_runs["yaw"]
    v0, v1 = zarr.open_group(str(flat / "views")), zarr.open_group(str(yaw / "views"))
    (oid,) = v0.attrs["objects"]
    g0, g1 = v0[oid], v1[oid]
    assert "view_yaw" not in g0
    np.testing.assert_array_equal(g1["view_yaw"][:], np.repeat(np.radians(yaw_order(YAWS)), 6))
    for name in ("cam_pose", "obj_points", "obj_count", "scene_points", "scene_count"):
        assert g1[name].shape[0] == 18
        np.testing.assert_array_equal(g1[name][:6], g0[name][:])  # canonical views first
    s0 = zarr.open_group(str(flat / "scores"))[oid]["aggregate"][:]
    s1 = zarr.open_group(str(yaw / "scores"))[oid]["aggregate"][:]
    np.testing.assert_array_equal(s1[:6], s0)

    # each view knows the object pose it was rendered with
    data = load_object(g1, oid)
    canon = np.asarray(g1.attrs["obj_pose"])
    for k in (0, 7, 13):
        view = view_observation(data, oid, k, None)
        np.testing.assert_allclose(
            view.attrs["obj_pose"], yawed(canon, float(data["view_yaw"][k])), atol=1e-12
        )
    # views of a turned object look at the same spot from the same region of the world, but
    # see it from other object-frame directions
    p_turned = positions_in_object(data["cam_pose"][6:12], yawed(canon, np.radians(20.0)))
    p_canon = positions_in_object(data["cam_pose"][6:12], canon)
    assert not np.allclose(p_turned, p_canon)

    o0 = json.loads((flat / "optima.json").read_text())[oid]
    o1 = json.loads((yaw / "optima.json").read_text())[oid]
    assert [b["yaw_deg"] for b in o1["yaw_bins"]] == sorted(YAWS)
    canon_bin = next(b for b in o1["yaw_bins"] if b["yaw_deg"] == 0.0)
    assert {k: v for k, v in canon_bin.items() if k != "yaw_deg"} == o0
    assert {k: v for k, v in o1.items() if k != "yaw_bins"} == o0
    for b in o1["yaw_bins"]:  # view indices point into the object's full view list
        lo = 6 * yaw_order(YAWS).index(b["yaw_deg"])
        assert all(lo <= k < lo + 6 for k in b["cluster_views"])


def test_optimum_at_yaw_picks_the_nearest_usable_bin():
    def b(yaw, x, status="ok"):
        return {"yaw_deg": yaw, "status": status, "position": None if status == "failed" else x}

    rec = {
        "status": "ok",
        "position": [0.0, -0.4, 0.1],
        "yaw_bins": [
            b(-30.0, [1, 0, 0]),
            b(0.0, [0.0, -0.4, 0.1]),
            b(15.0, None, "failed"),
            b(30.0, [3, 0, 0]),
        ],
    }
    np.testing.assert_array_equal(optimum_at_yaw(rec, None), [0.0, -0.4, 0.1])
    np.testing.assert_array_equal(optimum_at_yaw(rec, np.radians(24.0)), [3, 0, 0])
    np.testing.assert_array_equal(optimum_at_yaw(rec, np.radians(14.0)), [0.0, -0.4, 0.1])
    np.testing.assert_array_equal(optimum_at_yaw(rec, np.radians(-172.0)), [1, 0, 0])  # wraps
    rest = np.array([0, 0, 0.4, 1.0, 0, 0, 0])
    pose = yawed(rest, np.radians(27.0))
    np.testing.assert_array_equal(label_optimum(rec, pose, rest, "yaw"), [3, 0, 0])
    np.testing.assert_array_equal(label_optimum(rec, pose, rest, "eq1"), [0.0, -0.4, 0.1])
    flat = {k: v for k, v in rec.items() if k != "yaw_bins"}
    with pytest.raises(MvpError, match="render.yaws_deg"):
        optimum_at_yaw(flat, 0.1)


def test_yaw_labels_without_yaw_bins_fail_before_writing(tmp_path, params_file):
    params = load_params(params_file(samples__label="yaw", samples__count=8))
    optima = {
        o.object_id: {"position": [0.05, -0.42, 0.12], "status": "ok"}
        for o in build_catalog(params.objects)
    }
    out = tmp_path / "s.zarr"
    with pytest.raises(MvpError, match=r"samples.label: yaw .*render.yaws_deg"):
        generate_samples(
            params, optima, out, tmp_path / "s.json", ComputeConfig(scheduler="synchronous")
        )
    assert not out.exists() and not (tmp_path / "s.json").exists()


def test_yaw_labels_follow_the_sample_yaw(tmp_path, params_file):
    """samples.label: yaw builds each label from the bin nearest the sample's yaw: with one bin
    marked by its own optimum, p_cam_obj tells which bin a sample used."""
    params = load_params(params_file(samples__label="yaw", samples__count=24, samples__yaw_deg=30))
    front = [0.05, -0.42, 0.12]
    marks = {-20.0: [0.04, -0.42, 0.12], 0.0: front, 20.0: [0.06, -0.42, 0.12]}
    optima = {
        o.object_id: {
            "position": front,
            "status": "ok",
            "yaw_bins": [{"yaw_deg": y, "status": "ok", "position": p} for y, p in marks.items()],
        }
        for o in build_catalog(params.objects)
    }
    out = tmp_path / "s.zarr"
    generate_samples(
        params, optima, out, tmp_path / "s.json", ComputeConfig(scheduler="synchronous")
    )
    from pipeline.dataset.samples import Pool

    root = zarr.open_group(str(out), mode="r")
    ids = root.attrs["object_ids"]
    pool = Pool(params, ids)
    seen = set()
    for split in ("train", "test"):
        g = root[split]
        for pose, p, j in zip(
            g["obj_pose"][:], g["p_cam_obj"][:], g["object_index"][:], strict=True
        ):
            yaw = np.degrees(relative_yaw(pose[3:], pool.rest[j][3:]))
            want = min(marks, key=lambda y: abs(y - yaw))
            np.testing.assert_array_equal(p, marks[want])
            seen.add(want)
    assert seen == set(marks)


# ---- the label_yaw relook and its paired contrast with label -----------------------------------
def test_label_yaw_contrast_is_paired_and_reported(setup):  # noqa: F811
    from tests.test_evaluation_results import _trial

    p, _ = setup(evaluate__detectors=["antipodal"], evaluate__bootstrap=500)
    rng = np.random.default_rng(3)
    rs = []
    for t in range(200):
        base = int(rng.integers(0, 4))
        up = int(rng.random() < 0.5)
        rs.append(_trial("similar", t, {"initial": base, "label": base, "label_yaw": base + up}))
    m = ev.aggregate(rs, [], p)
    d = m["ci"]["antipodal"]["similar"]["label_yaw-label"]["sr5"]
    want = 100 * np.mean([sum(r.views["label_yaw"].outcomes["antipodal"]) for r in rs]) / 5
    want -= 100 * np.mean([sum(r.views["label"].outcomes["antipodal"]) for r in rs]) / 5
    assert d["diff"] == pytest.approx(want) and d["low"] <= want <= d["high"]
    assert d["low"] > 0  # a gain on half the trials is resolved by 200 paired trials
    report = ev.report_markdown(m, p)
    assert "label_yaw − label" in report and LABELS_ROW in report


LABELS_ROW = "Label view, yaw bins"


def test_results_methods_option_and_label_yaw_end_to_end(tmp_path, params_file):
    """``mvp results --methods initial,label,label_yaw`` on optima with yaw bins: only those
    relooks run; with the same optimum in every bin label_yaw looks from label's very pose."""
    params = params_file(results__trials=2, results__oracle_views=2, results__bootstrap=200)
    _, ck, optima, samples = stage_inputs(tmp_path, params)
    rec = json.loads(optima.read_text())
    for r in rec.values():
        r["yaw_bins"] = [
            {"yaw_deg": y, "status": "ok", "position": r["position"]} for y in (-30.0, 0.0, 30.0)
        ]
    optima.write_text(json.dumps(rec))
    out = tmp_path / "out"
    args = ["results", "--checkpoint", ck, "--optima", optima, "--samples", samples]
    args += ["--params", params, "--metrics", out / "r.json", "--report", out / "r.md"]
    chosen = "initial,label,label_yaw,label_world"
    args += ["--plots", out / "plots", "--cgn-trials", "0", "--methods", chosen]
    _cli(*args)
    m = json.loads((out / "r.json").read_text())
    assert m["timing"]["methods"] == chosen.split(",")
    for det in ("antipodal", "tsdf"):
        for g in ("similar", "novel"):
            assert set(m[det][g]) == set(chosen.split(","))
            d = m["ci"][det][g]["label_yaw-label"]["sr5"]
            assert d == {"diff": 0.0, "low": 0.0, "high": 0.0}
            assert "label_world-label" in m["ci"][det][g]
    report = (out / "r.md").read_text()
    assert "label_yaw − label" in report and "label_world − label" in report
    res = runner.invoke(app, [str(a) for a in [*args[:-1], "label,initial"]])
    assert res.exit_code != 0 and "'initial' first" in res.output


# ---- samples.label: world and the label_world relook ---------------------------------------------
def test_world_label_keeps_the_canonical_world_offset_at_every_yaw():
    """label: world re-expresses the canonical optimum so that Eq. 1 puts the camera at the
    same world offset from the object whatever its yaw; at the canonical pose it is Eq. 1's."""
    from pipeline.geometry import best_position

    rec = {"status": "ok", "position": [0.05, -0.42, 0.12]}
    tilt = np.array([np.cos(0.2), np.sin(0.2), 0.0, 0.0])  # a resting pose that is not upright
    rest = np.array([0.1, 0.2, 0.4, *quat_mul(yaw_quat(0.3), tilt)])
    want = quat_to_matrix(rest[3:]) @ np.asarray(rec["position"])
    for deg in (-30.0, -7.0, 0.0, 12.0, 30.0):
        pose = yawed(rest, np.radians(deg))
        p = label_optimum(rec, pose, rest, "world")
        np.testing.assert_allclose(
            best_position(pose[:3], pose[3:], p) - pose[:3], want, atol=1e-12
        )
        eq1 = best_position(pose[:3], pose[3:], label_optimum(rec, pose, rest, "eq1")) - pose[:3]
        if deg == 0.0:
            np.testing.assert_allclose(p, rec["position"], atol=1e-12)
        else:  # Eq. 1 turns the offset with the object: |deg| degrees round world z
            turn = np.degrees(np.arctan2(eq1[1], eq1[0]) - np.arctan2(want[1], want[0]))
            assert turn == pytest.approx(deg, abs=1e-9)
    assert label_optimum({"status": "failed"}, rest, rest, "world") is None
    with pytest.raises(MvpError, match="samples.label: world needs"):
        label_optimum(rec, None, rest, "world")


def test_world_labels_in_the_samples_stage(tmp_path, params_file):
    """samples.label: world: every sample's label position sits at its object's canonical world
    offset (t_best - t_obj = R(rest) p), and p_cam_obj is what Eq. 1 needs to put it there."""
    from pipeline.dataset.samples import Pool
    from pipeline.geometry import best_position

    params = load_params(
        params_file(samples__label="world", samples__count=12, samples__yaw_deg=30)
    )
    front = np.array([0.05, -0.42, 0.12])
    optima = {
        o.object_id: {"position": front.tolist(), "status": "ok"}
        for o in build_catalog(params.objects)
    }
    out = tmp_path / "s.zarr"
    generate_samples(
        params, optima, out, tmp_path / "s.json", ComputeConfig(scheduler="synchronous")
    )
    root = zarr.open_group(str(out), mode="r")
    pool = Pool(params, root.attrs["object_ids"])
    yaws = []
    for split in ("train", "test"):
        g = root[split]
        for pose, p, j in zip(
            g["obj_pose"][:], g["p_cam_obj"][:], g["object_index"][:], strict=True
        ):
            rest = pool.rest[j]
            off = best_position(pose[:3], pose[3:], p) - pose[:3]
            np.testing.assert_allclose(off, quat_to_matrix(rest[3:]) @ front, atol=1e-6)
            yaws.append(abs(relative_yaw(pose[3:], rest[3:])))
    assert max(yaws) > np.radians(5)  # the samples were turned: Eq. 1 would have moved them
