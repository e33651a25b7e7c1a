"""Object catalog and the render stage end to end, with every bad input failing cleanly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr
from typer.testing import CliRunner

from pipeline.config import ObjectsConfig
from pipeline.errors import MvpError
from pipeline.sim.catalog import build_catalog, split_counts
from stages.cli import app
from tests.conftest import box_obj

runner = CliRunner()


def _render(params: Path, out: Path):
    return runner.invoke(app, ["render", "--params", str(params), "--out", str(out)])


def test_default_catalog_split_is_deterministic_and_disjoint():
    a = build_catalog(ObjectsConfig())
    b = build_catalog(ObjectsConfig())
    assert [o.object_id for o in a] == [o.object_id for o in b]
    sim = {o.object_id for o in a if o.group == "similar"}
    nov = {o.object_id for o in a if o.group == "novel"}
    assert len(sim) == 65 and len(nov) == 18 and not sim & nov
    for o in a:
        assert o.extent.min() < 0.07  # the hand can close on it
        assert o.mass_kg > 0 and o.volume_m3 > 0


def test_user_mesh_dir_split(mesh_dir):
    cfg = ObjectsConfig(mesh_dir=str(mesh_dir), mesh_scale=0.01)
    cat = build_catalog(cfg)
    assert [o.group for o in cat].count("similar") == 3
    assert split_counts(1, cfg) == (1, 0)
    # the id follows mesh content and scale
    cat2 = build_catalog(ObjectsConfig(mesh_dir=str(mesh_dir), mesh_scale=0.011))
    assert cat[0].object_id != cat2[0].object_id


def test_render_two_objects_end_to_end(tmp_path, mesh_dir, params_file):
    for p in list(mesh_dir.iterdir())[2:]:
        p.unlink()
    params = params_file(render__n_views=8)
    out = tmp_path / "views"
    res = _render(params, out)
    assert res.exit_code == 0, res.output
    root = zarr.open_group(str(out), mode="r")
    ids = root.attrs["objects"]
    assert len(ids) == 2
    for oid in ids:
        g = root[oid]
        assert g["cam_pose"].shape == (8, 7)
        assert g["obj_points"].shape == (8, 512, 3)
        counts = g["obj_count"][:]
        assert (counts > 0).all()
        pts = g["obj_points"][0][: counts[0]]
        assert np.all(pts[:, 2] > 0.2)  # in front of the camera, at the sampled distances
        assert g["scene_count"][:].max() > 0
        assert g.attrs["intrinsics"]["width"] == 160
    # byte-identical on a rerun
    out2 = tmp_path / "views2"
    assert _render(params, out2).exit_code == 0
    for oid in ids:
        np.testing.assert_array_equal(
            root[oid]["obj_points"][:], zarr.open_group(str(out2))[oid]["obj_points"][:]
        )


def _bad(tmp_path: Path, params: Path, match: str) -> None:
    out = tmp_path / "views_bad"
    res = _render(params, out)
    assert res.exit_code != 0
    assert match in res.output, res.output
    assert "Traceback" not in res.output
    assert not out.exists()
    assert not list(tmp_path.glob(".views_bad.tmp-*"))


@pytest.mark.parametrize(
    "content, match",
    [
        ("", "empty"),
        ("this is not a mesh\n", "no readable triangles"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n", "zero volume"),
        (box_obj((0.2, 0.2, 0.2)), "cm across"),
        (box_obj((40.0, 40.0, 40.0)), "cm across"),
    ],
    ids=["empty", "unparsable", "flat", "too_small", "too_large"],
)
def test_bad_mesh_fails_cleanly(tmp_path, mesh_dir, params_file, content, match):
    (mesh_dir / "aaa_bad.obj").write_text(content)
    _bad(tmp_path, params_file(), match)


def test_missing_mesh_dir(tmp_path, params_file):
    p = params_file(objects__mesh_dir=str(tmp_path / "nope"))
    _bad(tmp_path, p, "objects.mesh_dir")


def test_walls_block_every_view(tmp_path, params_file):
    p = params_file(views__azimuth_deg=[85.0, 89.0], views__max_tries=3)
    _bad(tmp_path, p, "views")


def test_resolution_beyond_gl(tmp_path, params_file):
    p = params_file(camera__width=16400, camera__height=16400)  # past GL's 16384 limit
    _bad(tmp_path, p, "camera.width")


def test_unknown_param_key(tmp_path, params_file):
    p = params_file(render__n_veiws=3)
    _bad(tmp_path, p, "render.n_veiws")


def test_catalog_error_is_mvp_error(tmp_path):
    with pytest.raises(MvpError):
        build_catalog(ObjectsConfig(mesh_dir=str(tmp_path)))


def test_voxelise_keeps_first_point_per_voxel():
    from pipeline.geometry import voxelise

    rng = np.random.default_rng(0)
    pts = (rng.random((5000, 3)) * 0.3 - 0.1).astype(np.float32)
    out = voxelise(pts, 0.02)
    keys = np.floor(pts / 0.02).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    np.testing.assert_array_equal(out, pts[np.sort(first)])
