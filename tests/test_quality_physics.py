"""The ``physics`` and ``physics_tsdf`` view qualities: a view scores the share of its detector's
top-n grasps that lift the object in MuJoCo, from the scene the render stage rendered."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from pipeline.config import parse_params
from pipeline.errors import MvpError
from pipeline.quality import NEEDS_PARAMS, QUALITY, check_scores, get_quality
from pipeline.quality import physics as qp
from pipeline.rng import view_rng
from pipeline.scoring import view_observation
from tests.conftest import tiny_params


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """Six rendered views of the tiny catalog's first object (a 5 x 5 x 10 cm box) in the
    cabinet, as the score stage reads them, and the params."""
    from pipeline.render import render_object
    from pipeline.sim.catalog import build_catalog, mesh_root
    from tests.conftest import box_obj, prism_obj

    d = tmp_path_factory.mktemp("meshes")
    (d / "box_a.obj").write_text(box_obj((2.5, 2.5, 5.0)))
    (d / "box_b.obj").write_text(box_obj((4.0, 2.0, 2.5)))
    (d / "prism.obj").write_text(prism_obj(2.5, 4.0))
    (d / "box_c.obj").write_text(box_obj((2.0, 3.0, 3.0)))
    raw = tiny_params(d)
    raw["render"]["n_views"] = 6
    raw["scoring"]["repeats"] = 2
    params = parse_params(raw)
    obj = build_catalog(params.objects)[0]
    out = render_object(obj, params)
    data = {**out["arrays"], "attrs": out["attrs"]}
    root = mesh_root(params.objects)
    views = [view_observation(data, obj.object_id, k, root) for k in range(6)]
    return params, views


def _scores(fn, views, params):
    return np.array(
        [
            check_scores(
                fn(v, view_rng(params.seed, v.object_id, v.view), params.scoring), v, params.scoring
            )
            for v in views
        ]
    )


@pytest.mark.parametrize("name", ["physics", "physics_tsdf"])
def test_scores_are_shares_of_top_n_and_repeatable(rendered, name):
    params, views = rendered
    fn = get_quality(name, params)
    a = _scores(fn, views, params)
    top_n = params.evaluate.top_n
    assert a.shape == (6, 2)
    np.testing.assert_allclose(a * top_n, np.round(a * top_n), atol=1e-12)  # k of top_n
    assert a.max() > 0  # a box in reach lifts from some view
    # a new process builds its own scene: the same scores from a cold cache
    qp._SCENES.clear()
    np.testing.assert_array_equal(_scores(fn, views[::-1], params), a[::-1])


def test_score_is_the_evaluations_outcome_for_the_same_grasps(rendered):
    """The quality's scene is the evaluation's world: the same grasps from the same view have
    the same outcomes, grasp for grasp."""
    from pipeline.evaluation.world import World, cam_matrix
    from pipeline.grasps import antipodal
    from pipeline.sim.catalog import build_catalog
    from pipeline.sim.scene import Placement

    params, views = rendered
    obj = build_catalog(params.objects)[0]
    pose = np.asarray(views[0].attrs["obj_pose"])
    world = World(params, [Placement(obj, pose[:3], pose[3:])])
    gs = qp._scene(views[0], params)
    np.testing.assert_array_equal(gs.s0, world.s0)
    from pipeline.grasps.physics import execute_top

    checked = 0
    for v in views:
        g = antipodal.detect(
            v.obj_points,
            v.scene_points,
            np.random.default_rng(v.view),
            params.scoring,
            v.table_plane(),
        )
        if not len(g):
            continue
        mine = execute_top(gs, cam_matrix(v.cam_pose), g.poses, g.widths, 5, params.evaluate)
        view = type("V", (), {"cam_pose": v.cam_pose})
        theirs = world.execute(view, g, 5, None)
        assert mine == theirs
        checked += len(mine)
    world.close()
    assert checked >= 5


def test_an_unseen_view_scores_zero_without_physics(rendered):
    from pipeline.quality import mean_quality

    params, views = rendered
    empty = type(views[0])(**{**views[0].__dict__, "obj_points": np.zeros((0, 3), np.float32)})
    assert (
        mean_quality(
            get_quality("physics", params), empty, np.random.default_rng(0), params.scoring
        )
        == 0.0
    )


def test_needs_params_and_names_what_is_missing(rendered):
    params, views = rendered
    assert {"physics", "physics_tsdf"} <= NEEDS_PARAMS <= set(QUALITY)
    for name in ("physics", "physics_tsdf"):
        with pytest.raises(MvpError, match=f"scoring.quality='{name}'.*needs the params"):
            get_quality(name)
    no_root = type(views[0])(**{**views[0].__dict__, "mesh_root": None})
    with pytest.raises(MvpError, match="--mesh-root"):
        get_quality("physics", params)(no_root, np.random.default_rng(0), params.scoring)
    attrs = {k: v for k, v in views[0].attrs.items() if k != "mesh"}
    no_mesh = type(views[0])(**{**views[0].__dict__, "attrs": attrs})
    with pytest.raises(MvpError, match="attribute 'mesh' missing"):
        get_quality("physics", params)(no_mesh, np.random.default_rng(0), params.scoring)


def test_score_stage_with_physics_same_bytes_on_two_workers(tmp_path, params_file):
    """`mvp render` then `mvp score` with scoring.quality: physics, synchronous and on two
    local workers: the same scores, byte for byte."""
    import zarr
    from typer.testing import CliRunner

    from stages.cli import app

    p = params_file()
    raw = yaml.safe_load(p.read_text())
    raw["render"]["n_views"] = 4
    raw["scoring"]["quality"] = "physics"
    p.write_text(yaml.safe_dump(raw))
    runner = CliRunner()
    views = tmp_path / "views"
    r = runner.invoke(app, ["render", "--out", str(views), "--params", str(p)])
    assert r.exit_code == 0, r.output
    out = {}
    for name, extra in (("sync", []), ("two", ["--workers", "2", "--scheduler", "local"])):
        r = runner.invoke(
            app,
            [
                "score",
                "--views",
                str(views),
                "--scores",
                str(tmp_path / name),
                "--params",
                str(p),
                *extra,
            ],
        )
        assert r.exit_code == 0, r.output
        out[name] = zarr.open_group(str(tmp_path / name), mode="r")
    ids = out["sync"].attrs["object_ids"]
    assert out["sync"].attrs["quality"] == "physics"
    for oid in ids:
        a = out["sync"][f"{oid}/raw"][:]
        np.testing.assert_array_equal(out["two"][f"{oid}/raw"][:], a)
        assert np.all((a >= 0) & (a <= 1))
    assert max(out["sync"][f"{oid}/raw"][:].max() for oid in ids) > 0
