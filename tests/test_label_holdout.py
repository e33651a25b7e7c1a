"""scripts/label_holdout.py: choose a view on one scoring repeat, judge it on another."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import zarr

SPEC = importlib.util.spec_from_file_location(
    "label_holdout", Path(__file__).resolve().parents[1] / "scripts" / "label_holdout.py"
)
label_holdout = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(label_holdout)


def _cap(k: int, rng: np.random.Generator) -> np.ndarray:
    """(k, 3) camera positions 0.45 m from the object, on the front half of the sphere."""
    u = rng.normal(size=(k, 3))
    u[:, 1] = -np.abs(u[:, 1])
    return 0.45 * u / np.linalg.norm(u, axis=1, keepdims=True)


def _bump(pos: np.ndarray, peak: np.ndarray, width_deg: float) -> np.ndarray:
    ang = label_holdout.view_angles(np.vstack([peak[None], pos]))[0, 1:]
    return np.exp(-0.5 * (ang / width_deg) ** 2)


def test_without_noise_the_best_view_is_the_held_out_maximum():
    rng = np.random.default_rng(0)
    pos = _cap(128, rng)
    q = _bump(pos, pos[7], 25.0)
    r = label_holdout.held_out(pos, np.stack([q, q, q], axis=1), [6.0, 15.0], (4, 64))
    assert r["best"] == r["other_best"] == q.max()
    assert r["best_of_4"] == q[:4].max() and r["best_of_64"] == q[:64].max()
    assert r["smooth_6"] <= r["best"] and r["smooth_15"] <= r["best"]
    assert r["mean"] == pytest.approx(q.mean())


def test_under_heavy_noise_smoothing_beats_the_noisy_best_view():
    """A broad optimum under noise as large as its height: the arg-max of one repeat lands
    on noise, the smoothed one near the peak; the other repeat's score says so on average."""
    rng = np.random.default_rng(1)
    best, smooth = [], []
    for _ in range(200):
        pos = _cap(128, rng)
        q = _bump(pos, pos[0], 30.0)
        raw = q[:, None] + rng.normal(scale=1.0, size=(128, 2))
        r = label_holdout.held_out(pos, raw, [15.0])
        best.append(r["best"])
        smooth.append(r["smooth_15"])
    assert np.mean(smooth) > np.mean(best) + 0.2


def test_one_repeat_is_refused():
    with pytest.raises(ValueError, match="R >= 2"):
        label_holdout.held_out(np.ones((4, 3)), np.ones((4, 1)), [6.0])


def test_the_script_reads_the_render_and_score_outputs(tmp_path, capsys):
    rng = np.random.default_rng(2)
    views, scores = tmp_path / "views", tmp_path / "scores"
    for i, group in enumerate(["similar", "similar", "novel"]):
        pos = _cap(32, rng)
        obj = [0.0, 0.12, 0.43, 1.0, 0.0, 0.0, 0.0]
        cams = np.zeros((32, 7))
        cams[:, :3] = pos + obj[:3]
        cams[:, 3] = 1.0
        g = zarr.open_group(str(views / f"obj{i}"), mode="w")
        g.create_array("cam_pose", data=cams)
        g.attrs.update({"obj_pose": obj, "group": group})
        q = _bump(pos, pos[3], 20.0)
        s = zarr.open_group(str(scores / f"obj{i}"), mode="w")
        s.create_array("raw", data=np.stack([q, q], axis=1))
    out = label_holdout.main(
        ["--views", str(views), "--scores", str(scores), "--sigmas", "8", "--counts", "2"]
    )
    assert out["all"]["objects"] == 3 and out["similar"]["objects"] == 2
    assert out["novel"]["best"] == out["novel"]["other_best"] == pytest.approx(1.0)
    assert out["all"]["smooth_8_minus_best"][1] <= 0.0
    assert out["all"]["best_minus_best_of_2"][1] >= 0.0  # the peak is candidate 3
    assert '"novel"' in capsys.readouterr().out
