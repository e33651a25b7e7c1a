"""`mvp score` and `mvp optimum` end to end on a small synthetic views store."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
import zarr
from typer.testing import CliRunner

from pipeline.geometry import look_at, matrix_to_quat
from stages.cli import app
from tests.test_antipodal import HALF, raycast_box

K, N = 6, 2048


def write_views(root, object_ids=("boxa", "hidden")):
    """Per object K views on a ring; 'hidden' is never visible (obj_count = 0)."""
    g = zarr.open_group(str(root), mode="w")
    obj_t = np.array([0.0, 0.0, 0.45])
    for oid in object_ids:
        og = g.create_group(oid)
        cam = np.zeros((K, 7))
        pts = np.zeros((K, N, 3), np.float32)
        cnt = np.zeros(K, np.int32)
        for k in range(K):
            az = np.radians(-50 + 20 * k)
            eye = obj_t + 0.45 * np.array([np.sin(az), -np.cos(az), 0.25])
            R = look_at(eye, obj_t)  # world <- camera
            cam[k] = np.concatenate([eye, matrix_to_quat(R)])
            if oid == "hidden":
                continue
            c = R.T @ (obj_t - eye)
            p = raycast_box(HALF, R.T, c)[:N]
            pts[k, : len(p)], cnt[k] = p, len(p)
        for name, arr in (
            ("cam_pose", cam),
            ("obj_points", pts),
            ("obj_count", cnt),
            ("scene_points", np.zeros((K, 16, 3), np.float32)),
            ("scene_count", np.zeros(K, np.int32)),
        ):
            og.create_array(name, shape=arr.shape, dtype=arr.dtype, chunks=arr.shape)[...] = arr
        og.attrs.update(
            {
                "object_id": oid,
                "mesh": "box.obj",
                "scale": 1.0,
                "group": "similar",
                "obj_pose": [*obj_t.tolist(), 1.0, 0.0, 0.0, 0.0],
                "table_z": 0.0,
                "intrinsics": {
                    "fx": 450.0,
                    "fy": 450.0,
                    "cx": 159.5,
                    "cy": 89.5,
                    "width": 320,
                    "height": 180,
                },
                "extent": [2 * h for h in HALF],
            }
        )
    return root


@pytest.fixture
def workspace(tmp_path):
    views = write_views(tmp_path / "views")
    params = tmp_path / "params.yaml"
    params.write_text(
        yaml.safe_dump(
            {
                "seed": 3,
                "scoring": {"repeats": 2, "n_candidates": 64},
                "optimum": {"top_m": 4, "min_samples": 2},
                "compute": {"scheduler": "synchronous"},
            }
        )
    )
    return tmp_path, views, params


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_score_then_optimum(workspace):
    tmp, views, params = workspace
    scores = tmp / "scores"
    r = run("score", "--views", views, "--scores", scores, "--params", params)
    assert r.exit_code == 0, r.output
    g = zarr.open_group(str(scores), mode="r")
    assert g.attrs["object_ids"] == ["boxa", "hidden"]
    raw, agg = g["boxa/raw"][:], g["boxa/aggregate"][:]
    assert raw.shape == (K, 2) and agg.shape == (K,)
    np.testing.assert_allclose(agg, raw.mean(axis=1))
    assert agg.max() > 0 and np.all((raw >= 0) & (raw <= 1))
    np.testing.assert_array_equal(g["hidden/aggregate"][:], 0.0)

    # same seed -> identical bytes
    r2 = run("score", "--views", views, "--scores", tmp / "scores2", "--params", params)
    assert r2.exit_code == 0
    np.testing.assert_array_equal(
        zarr.open_group(str(tmp / "scores2"), mode="r")["boxa/raw"][:], raw
    )

    optima, plots = tmp / "optima.json", tmp / "plots"
    r = run(
        "optimum",
        "--views",
        views,
        "--scores",
        scores,
        "--optima",
        optima,
        "--plots",
        plots,
        "--params",
        params,
    )
    assert r.exit_code == 0, r.output
    res = json.loads(optima.read_text())
    assert res["hidden"]["status"] == "failed" and res["hidden"]["position"] is None
    assert "never visible" in res["hidden"]["reason"]
    # top_m 4: the best single view, and the stage says so
    assert res["boxa"]["status"] == "fallback" and "optimum.top_m=4" in res["boxa"]["reason"]
    assert "optimum.top_m=4 (<= 4) asks for each object's best single view" in r.output
    assert np.all(np.isfinite(res["boxa"]["position"]))
    assert sorted(p.name for p in plots.iterdir()) == ["boxa.png", "hidden.png"]

    # the figures drawn on two dask workers: the same bytes, the same optima
    args = ["--views", views, "--scores", scores, "--params", params]
    out2 = ["--optima", tmp / "optima2.json", "--plots", tmp / "plots2"]
    r = run("optimum", *args, *out2, "--scheduler", "local", "--workers", "2")
    assert r.exit_code == 0, r.output
    assert (tmp / "optima2.json").read_bytes() == optima.read_bytes()
    for name in ("boxa.png", "hidden.png"):
        png = (plots / name).read_bytes()
        assert png.startswith(b"\x89PNG") and (tmp / "plots2" / name).read_bytes() == png


def test_score_with_the_tsdf_quality(workspace):
    """`scoring.quality: tsdf` through the stage: the views' clouds become masked depth images
    the TSDF detector scores; an unseen view scores 0, the same seed the same bytes."""
    tmp, views, params = workspace
    raw = yaml.safe_load(params.read_text())
    raw["scoring"]["quality"] = "tsdf"
    params.write_text(yaml.safe_dump(raw))
    out = {}
    for name in ("a", "b"):
        r = run("score", "--views", views, "--scores", tmp / name, "--params", params)
        assert r.exit_code == 0, r.output
        out[name] = zarr.open_group(str(tmp / name), mode="r")
    box = out["a"]["boxa/raw"][:]
    assert box.shape == (K, 2) and np.all((box >= 0) & (box <= 1)) and box.max() > 0
    np.testing.assert_array_equal(out["b"]["boxa/raw"][:], box)
    np.testing.assert_array_equal(out["a"]["hidden/aggregate"][:], 0.0)


def test_failed_figure_leaves_no_optima(workspace, monkeypatch):
    """The figures are drawn before anything is written: a figure that fails leaves neither
    optima.json nor the plots folder for DVC to take as finished."""
    import pipeline.optimum
    from pipeline.errors import MvpError

    tmp, views, params = workspace
    scores = tmp / "scores"
    assert run("score", "--views", views, "--scores", scores, "--params", params).exit_code == 0

    def broken(*args):
        raise MvpError("figure: no room on the canvas")

    monkeypatch.setattr(pipeline.optimum, "figure_png", broken)
    optima, plots = tmp / "optima.json", tmp / "plots"
    args = ["--views", views, "--scores", scores, "--optima", optima, "--plots", plots]
    r = run("optimum", *args, "--params", params)
    assert r.exit_code != 0 and "no room on the canvas" in r.output
    assert not optima.exists() and not plots.exists()


@pytest.mark.parametrize(
    ("field", "name"), [("quality", "graps"), ("refine", "physiks")], ids=["quality", "refine"]
)
def test_unknown_quality_is_a_clear_error(workspace, field, name):
    """A misspelt scoring.quality or scoring.refine: the error names the parameter and the
    registered names, and nothing is written."""
    tmp, views, params = workspace
    raw = yaml.safe_load(params.read_text())
    raw["scoring"][field] = name
    params.write_text(yaml.safe_dump(raw))
    r = run("score", "--views", views, "--scores", tmp / "s", "--params", params)
    assert r.exit_code == 2
    assert f"scoring.{field}={name!r} is not registered" in r.output
    assert "grasp" in r.output and "visible_surface" in r.output and "physics" in r.output
    assert not (tmp / "s").exists()


def test_missing_views_store(workspace):
    tmp, _, params = workspace
    (tmp / "empty").mkdir()
    r = run("score", "--views", tmp / "empty", "--scores", tmp / "s", "--params", params)
    assert r.exit_code == 2 and "mvp render" in r.output


def test_refine_rescores_the_proxys_best_views(workspace):
    """`scoring.refine`: the first quality scores every view, the second each object's
    refine_top best of them, from the generators a whole run of the second gives them."""
    tmp, views, params = workspace
    raw = yaml.safe_load(params.read_text())
    stores = {}
    for name, scoring in (
        ("proxy", {}),
        ("full", {"quality": "tsdf"}),
        ("refined", {"refine": "tsdf", "refine_top": 3}),
    ):
        raw["scoring"] = {"repeats": 2, "n_candidates": 64, **scoring}
        p = tmp / f"{name}.yaml"
        p.write_text(yaml.safe_dump(raw))
        r = run("score", "--views", views, "--scores", tmp / name, "--params", p)
        assert r.exit_code == 0, r.output
        stores[name] = zarr.open_group(str(tmp / name), mode="r")
    ref = stores["refined"]
    assert ref.attrs["quality"] == "grasp" and ref.attrs["refine"] == "tsdf"
    assert ref.attrs["refine_top"] == 3 and "refine" not in stores["proxy"].attrs
    proxy = stores["proxy"]["boxa/aggregate"][:]
    np.testing.assert_array_equal(ref["boxa/proxy"][:], proxy)
    top = np.argsort(-proxy, kind="stable")[:3]
    assert len(set(proxy.round(12))) > 3  # the proxy ranks the views: the top 3 are not a tie
    rest = np.setdiff1d(np.arange(K), top)
    full = stores["full"]["boxa/raw"][:]
    np.testing.assert_array_equal(ref["boxa/raw"][:][top], full[top])
    np.testing.assert_array_equal(ref["boxa/raw"][:][rest], 0.0)
    assert full[rest].max() > 0  # so the zeros are the refine's, not the quality's
    np.testing.assert_allclose(ref["boxa/aggregate"][:], ref["boxa/raw"][:].mean(axis=1))
    np.testing.assert_array_equal(ref["hidden/aggregate"][:], 0.0)


def test_refine_by_yaw_takes_the_best_of_each_yaw():
    from pipeline.scoring import refine_views

    proxy = np.array([0.1, 0.9, 0.5, 0.5, 0.8, 0.2, 0.7])
    assert refine_views(proxy, None, 3) == [1, 4, 6]
    assert refine_views(proxy, None, 100) == list(range(7))
    yaws = np.array([0.0, 0.0, 0.0, 90.0, 90.0, 90.0, 90.0])
    assert refine_views(proxy, yaws, 1) == [1, 4]
    assert refine_views(proxy, yaws, 2) == [1, 2, 4, 6]
    # a tie goes to the lower index
    assert refine_views(np.array([0.5, 0.7, 0.7]), None, 1) == [1]
