"""scripts/optima_directions.py: label views as world azimuth / elevation per object."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.geometry import matrix_to_quat
from pipeline.views import spherical_to_offset
from scripts import optima_directions as od
from tests.test_score_stage import write_views

YAW = np.radians(90.0)  # boxa's canonical pose is turned 90° about world z


def views_store(tmp_path):
    import zarr

    root = write_views(tmp_path / "views")
    g = zarr.open_group(str(root), mode="r+")
    Rz = np.array([[np.cos(YAW), -np.sin(YAW), 0], [np.sin(YAW), np.cos(YAW), 0], [0, 0, 1]])
    g["boxa"].attrs["obj_pose"] = [0.0, 0.0, 0.45, *matrix_to_quat(Rz).tolist()]
    return root, Rz


def optima_file(path, az_deg, el_deg, Rz):
    """boxa's label at world (az, el), 0.4 m, written in its object frame; hidden failed."""
    w = spherical_to_offset(np.radians(az_deg), np.radians(el_deg), 0.4)
    path.write_text(
        json.dumps(
            {
                "boxa": {"status": "fallback", "position": (Rz.T @ w).tolist()},
                "hidden": {"status": "failed", "position": None},
            }
        )
    )
    return path


def test_world_directions_angles_and_figure(tmp_path, capsys):
    views, Rz = views_store(tmp_path)
    a = optima_file(tmp_path / "a.json", 30.0, 20.0, Rz)
    b = optima_file(tmp_path / "b.json", 0.0, 45.0, Rz)
    fig, out = tmp_path / "fig.png", tmp_path / "out.json"
    od.main([f"a={a}", f"b={b}", "--views", str(views), "--figure", str(fig), "--json", str(out)])
    text = capsys.readouterr().out
    assert "| a | 1 | 30° | 20° [20°, 20°] | 0 % | 0.40 m |" in text
    assert "| b | 1 | 0° | 45° [45°, 45°] | 100 % | 0.40 m |" in text
    # the angle between the two directions, seen from the object
    u = spherical_to_offset(np.radians(30.0), np.radians(20.0), 1.0)
    v = spherical_to_offset(0.0, np.radians(45.0), 1.0)
    want = np.degrees(np.arccos(u @ v))
    res = json.loads(out.read_text())
    assert res["apart_deg"]["b"] == pytest.approx([want])
    assert f"a median {want:.0f}° apart" in text
    assert res["rows"]["a"]["azimuth_deg"] == pytest.approx([30.0])
    assert fig.read_bytes().startswith(b"\x89PNG")


def test_bad_inputs_name_the_file(tmp_path):
    views, Rz = views_store(tmp_path)
    a = optima_file(tmp_path / "a.json", 30.0, 20.0, Rz)
    with pytest.raises(SystemExit, match="give NAME=OPTIMA.json"):
        od.main([str(a)])
    with pytest.raises(SystemExit, match="no views store here"):
        od.main([f"a={a}", "--views", str(tmp_path / "nowhere")])
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"ghost": {"position": [0.0, -0.4, 0.1]}}))
    with pytest.raises(SystemExit, match=r"no views of 1 object\(s\) the optima name \(ghost\)"):
        od.main([f"a={other}", "--views", str(views)])
    none = tmp_path / "none.json"
    none.write_text(json.dumps({"hidden": {"status": "failed", "position": None}}))
    with pytest.raises(SystemExit, match="every optimum failed"):
        od.main([f"a={none}", "--views", str(views)])
    with pytest.raises(SystemExit, match="missing.json"):
        od.main([f"a={tmp_path / 'missing.json'}", "--views", str(views)])
