"""Samples stage: label round trip (Eq. 1-2), shard layout, determinism, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import zarr

from pipeline.config import ComputeConfig, load_params
from pipeline.dataset.samples import generate_samples
from pipeline.errors import MvpError
from pipeline.geometry import (
    apply_delta,
    delta_pose,
    look_at,
    matrix_to_quat,
    quat_angle,
    quat_to_matrix,
    target_orientation,
)
from pipeline.sim.catalog import build_catalog

FRONT = [0.05, -0.42, 0.12]  # an admissible optimum in the object frame


def _optima(params, failed: int | None = None) -> dict:
    cat = build_catalog(params.objects)
    out = {o.object_id: {"position": FRONT, "status": "ok"} for o in cat}
    if failed is not None:
        out[cat[failed].object_id] = {"position": None, "status": "failed", "reason": "test"}
    return out


def _run(params, tmp: Path, name: str, workers: int = 1, failed=None):
    compute = ComputeConfig(scheduler="synchronous" if workers == 1 else "local", workers=workers)
    out = tmp / f"{name}.zarr"
    summary = generate_samples(params, _optima(params, failed), out, tmp / f"{name}.json", compute)
    return out, summary


def test_label_round_trip_and_layout(tmp_path, params_file):
    params = load_params(params_file())
    out, summary = _run(params, tmp_path, "a")
    root = zarr.open_group(str(out), mode="r")
    assert root.attrs["n_points"] == 128 and root.attrs["mask_size"] == 32
    n_train, n_test = summary["splits"]["train"], summary["splits"]["test"]
    assert n_train + n_test == 48 and n_test == 5
    g = root["train"]
    assert g["points"].shape == (n_train, 128, 3)
    # samples.chunk_size null (the default): one chunk per shard, one decode per shard
    assert g["points"].shards[0] == 16 and g["points"].chunks[0] == 16
    cams, objs = g["cam_pose"][:], g["obj_pose"][:]
    dts, dqs, p = g["delta_t"][:], g["delta_q"][:], g["p_cam_obj"][:]
    for k in range(n_train):
        t_best = objs[k, :3] + quat_to_matrix(objs[k, 3:]) @ p[k]
        t_new, q_new = apply_delta(
            cams[k, :3], cams[k, 3:], dts[k].astype(np.float64), dqs[k].astype(np.float64)
        )
        assert np.linalg.norm(t_new - t_best) < 1e-5 * 10  # float32 storage of Δt
        q_t = target_orientation(t_best, objs[k, :3])
        assert quat_angle(q_new, q_t) < 1e-5 * 10
        # the new camera looks at the object with no roll
        R = quat_to_matrix(q_new)
        assert abs(R[2, 0]) < 1e-4
    assert np.all(np.isfinite(g["points"][:]))
    assert g["mask"][:].reshape(n_train, -1).max(axis=1).min() == 1


def test_float64_round_trip_exact():
    rng = np.random.default_rng(0)
    for _ in range(20):
        t_cam = rng.normal(size=3)
        q_cam = matrix_to_quat(look_at(t_cam, t_cam + rng.normal(size=3)))
        t_best = rng.normal(size=3)
        q_t = target_orientation(t_best, t_best + np.array([0.3, 0.2, -0.1]))
        dt, dq = delta_pose(t_cam, q_cam, t_best, q_t)
        t2, q2 = apply_delta(t_cam, q_cam, dt, dq)
        assert np.linalg.norm(t2 - t_best) < 1e-9
        assert quat_angle(q2, q_t) < 1e-6
        # -q is the same rotation: applying -Δq lands on the same orientation
        _, q3 = apply_delta(t_cam, -q_cam, dt, -dq)
        assert quat_angle(q3, q_t) < 1e-6
        assert dq[0] >= 0


def test_failed_optimum_excluded_and_listed(tmp_path, params_file):
    params = load_params(params_file(samples__count=16))
    _, summary = _run(params, tmp_path, "b", failed=0)
    cat = build_catalog(params.objects)
    assert cat[0].object_id in summary["excluded_objects"]
    assert cat[0].object_id not in summary["per_object"]


def test_no_usable_object_is_an_error(tmp_path, params_file):
    params = load_params(params_file(samples__count=8))
    cat = build_catalog(params.objects)
    optima = {o.object_id: {"status": "failed", "reason": "x"} for o in cat}
    with pytest.raises(MvpError, match="no similar object"):
        generate_samples(
            params,
            optima,
            tmp_path / "c.zarr",
            tmp_path / "c.json",
            ComputeConfig(scheduler="synchronous"),
        )
    assert not (tmp_path / "c.zarr").exists()


def test_inadmissible_optimum_counted(tmp_path, params_file):
    params = load_params(params_file(samples__count=8, samples__max_draws=3))
    cat = build_catalog(params.objects)
    behind = {o.object_id: {"position": [0.0, 0.4, 0.1], "status": "ok"} for o in cat}
    with pytest.raises(MvpError, match="optimum_inadmissible"):
        generate_samples(
            params,
            behind,
            tmp_path / "d.zarr",
            tmp_path / "d.json",
            ComputeConfig(scheduler="synchronous"),
        )


@pytest.mark.slow
def test_same_bytes_with_one_and_two_workers(tmp_path, params_file):
    params = load_params(params_file(samples__count=32))
    a, sa = _run(params, tmp_path, "w1", workers=1)
    b, sb = _run(params, tmp_path, "w2", workers=2)
    assert json.dumps(sa, sort_keys=True) == json.dumps(sb, sort_keys=True)
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert files_a == files_b
    for f in files_a:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f


def test_rgb_randomised_and_other_arrays_unchanged(tmp_path, params_file):
    """samples.rgb stores a randomised RGB frame; lighting and colours touch nothing else."""
    plain = load_params(params_file())
    rgb = load_params(params_file(samples__rgb=True))
    out_a, _ = _run(plain, tmp_path, "plain")
    out_b, _ = _run(rgb, tmp_path, "rgb")
    a, b = zarr.open_group(str(out_a), mode="r"), zarr.open_group(str(out_b), mode="r")
    assert "rgb" not in a["train"]
    for name in ("mask", "points", "delta_t", "delta_q", "cam_pose"):
        np.testing.assert_array_equal(a["train"][name][:], b["train"][name][:])
    im = b["train"]["rgb"][:]
    m = b.attrs["mask_size"]
    assert im.shape == (b["train"]["mask"].shape[0], m, m, 3) and im.dtype == np.uint8
    # letterboxed like the mask: the padding rows are black, the frame is not
    assert im[:, 0].max() == 0 and im[:, m // 2].max() > 0
    # lighting and colours differ between samples: the mean colour of the frame varies
    means = im[:, m // 4 : 3 * m // 4].reshape(len(im), -1, 3).mean(axis=1)
    assert means.std(axis=0).min() > 2.0


def test_light_intensity_range_checked(tmp_path, params_file):
    with pytest.raises(MvpError, match="samples.light_intensity"):
        load_params(params_file(samples__light_intensity=[0.9, 0.3]))


def test_chunk_size_changes_the_layout_not_the_samples(tmp_path, params_file):
    """samples.chunk_size 1 (a chunk per sample, the layout before session 23) against the
    default's whole-shard chunks: the same arrays, only the chunking differs."""
    whole = load_params(params_file(samples__count=40))
    per_sample = load_params(params_file(samples__count=40, samples__chunk_size=1))
    out_a, sa = _run(whole, tmp_path, "whole")
    out_b, sb = _run(per_sample, tmp_path, "per_sample")
    assert json.dumps(sa, sort_keys=True) == json.dumps(sb, sort_keys=True)
    a, b = zarr.open_group(str(out_a), mode="r"), zarr.open_group(str(out_b), mode="r")
    for split in ("train", "test"):
        for name in a[split].array_keys():
            x, y = a[split][name], b[split][name]
            assert y.chunks[0] == 1 and x.chunks[0] == x.shards[0] == y.shards[0]
            np.testing.assert_array_equal(x[:], y[:])
    with pytest.raises(MvpError, match="samples.chunk_size must divide"):
        load_params(params_file(samples__chunk_size=5))
