"""``samples.label: scene`` (docs/scene_labels.md): each sample's label is the best of
``samples.scene_views`` admissible views rendered in that sample's own scene and scored by the
quality function, as the evaluation's oracle chooses."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import zarr

from pipeline.config import ComputeConfig, ConfigError, load_params
from pipeline.dataset.samples import generate_samples, split_indices
from pipeline.geometry import best_position, quat_to_matrix
from pipeline.rng import Stream, item_rng
from pipeline.sim.catalog import build_catalog
from pipeline.sim.layout import Layout
from pipeline.views import admissible, sample_positions

FRONT = [0.05, -0.42, 0.12]  # an admissible Eq. 1 optimum (object frame): unused by scene labels
SEEN: list[dict] = []  # what height_quality was handed, for the test to check


def height_quality(view, rng, cfg):
    """A quality that prefers high cameras: (cfg.repeats,) scores from the camera's height above
    the table, so the chosen candidate is known in advance (the highest one)."""
    z = float(view.cam_pose[2]) - float(view.attrs["table_z"])
    SEEN.append({"pose": list(view.attrs["obj_pose"]), "n": len(view.obj_points)})
    return np.full(cfg.repeats, float(np.clip(z, 0.0, 1.0)))


def _generate(params, tmp_path, name, workers=1):
    optima = {
        o.object_id: {"position": FRONT, "status": "ok"} for o in build_catalog(params.objects)
    }
    compute = ComputeConfig(scheduler="synchronous" if workers == 1 else "local", workers=workers)
    out = tmp_path / f"{name}.zarr"
    summary = generate_samples(params, optima, out, tmp_path / f"{name}.json", compute)
    return zarr.open_group(str(out), mode="r"), summary


def test_scene_views_is_validated(params_file):
    with pytest.raises(ConfigError, match="scene_views"):
        load_params(params_file(samples__scene_views=0))
    with pytest.raises(ConfigError, match="samples.label"):
        load_params(params_file(samples__label="scenes"))


def test_scene_label_is_the_best_candidate_of_the_samples_scene(tmp_path, params_file):
    """With a quality whose best view is known (the highest camera), every label is exactly
    that candidate of the sample's own candidate stream, and it is admissible; the quality saw
    the object at the sample's pose."""
    SEEN.clear()
    params = load_params(
        params_file(
            samples__label="scene",
            samples__scene_views=5,
            samples__count=12,
            scoring__quality="tests.test_scene_labels:height_quality",
        )
    )
    root, summary = _generate(params, tmp_path, "scene")
    assert summary["rejected"] == {}  # every sample on its first attempt: attempt 0 below
    lay = Layout.from_config(params.scene)
    seen_poses = {tuple(np.round(s["pose"], 6)) for s in SEEN}
    assert any(s["n"] > 0 for s in SEEN)
    for split, idx in split_indices(params).items():
        g = root[split]
        for k, index in enumerate(idx):
            pose, p = g["obj_pose"][k], g["p_cam_obj"][k].astype(np.float64)
            t_best = best_position(pose[:3], pose[3:], p)
            rng = item_rng(params.seed, Stream.SAMPLES_SCENE, int(index), 0)
            cands = sample_positions(5, pose[:3], params.views, lay, rng)
            expected = cands[int(np.argmax(cands[:, 2]))]
            np.testing.assert_allclose(t_best, expected, atol=1e-5)
            assert admissible(t_best[None], pose[:3], params.views, lay)[0]
            # the stored p_cam_obj is in the object frame: Eq. 1 puts it back at the view
            off = quat_to_matrix(pose[3:]).T @ (expected - pose[:3])
            np.testing.assert_allclose(p, off, atol=1e-5)
            assert tuple(np.round(pose.astype(np.float64), 6)) in seen_poses


def test_scene_labels_with_the_grasp_quality_are_worker_independent(tmp_path, params_file):
    """The real antipodal quality: the labels differ from Eq. 1's and between samples of one
    object, and one worker and two give byte-identical arrays."""
    params = load_params(
        params_file(samples__label="scene", samples__scene_views=3, samples__count=16)
    )
    a, _ = _generate(params, tmp_path, "one")
    b, _ = _generate(params, tmp_path, "two", workers=2)
    for split in ("train", "test"):
        for name in a[split].array_keys():
            np.testing.assert_array_equal(a[split][name][:], b[split][name][:], err_msg=name)
    p = a["train"]["p_cam_obj"][:]
    assert not np.allclose(p, np.asarray(FRONT, dtype=np.float32), atol=1e-3)
    j = a["train"]["object_index"][:]
    obj, count = np.unique(j, return_counts=True)
    several = obj[count > 1]
    if len(several):  # an object drawn twice was labelled in two scenes
        rows = p[j == several[0]]
        assert not np.allclose(rows[0], rows[1:])


def test_scene_label_noise_script(tmp_path, params_file):
    """scripts/scene_label_noise.py: a deterministic quality chooses the same view twice in every
    scene; the antipodal quality's figures are rates and correlations."""
    spec = importlib.util.spec_from_file_location(
        "scene_label_noise", Path(__file__).parents[1] / "scripts" / "scene_label_noise.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    main = module.main
    path = params_file(samples__count=8, scoring__quality="tests.test_scene_labels:height_quality")
    _generate(load_params(path), tmp_path, "s")
    out = main(["--store", str(tmp_path / "s.zarr"), "--params", str(path), "--scenes", "3",
                "--views", "4"])  # fmt: skip
    assert out["scenes"] >= 1 and out["same_choice"] == 1.0
    assert out["median_rank_correlation"] == pytest.approx(1.0)
    path = params_file(samples__count=8)
    out = main(["--store", str(tmp_path / "s.zarr"), "--params", str(path), "--scenes", "3",
                "--views", "4"])  # fmt: skip
    assert 0.0 <= out["same_choice"] <= 1.0 and out["median_best_minus_second"] >= 0.0
