"""DBSCAN optimum extraction on synthetic score fields."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.config import OptimumConfig
from pipeline.geometry import quat_to_matrix
from pipeline.optimum import find_optimum, positions_in_object

CFG = OptimumConfig(top_m=64, eps_scale=1.5, min_samples=4)


def field(peak, n=600, seed=0, sigma=0.05):
    """Views spread uniformly in a 40 cm cube; a Gaussian score field peaking at ``peak``."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-0.2, 0.2, size=(n, 3)) + np.array([0, -0.4, 0.2])
    scores = np.exp(-np.sum((pos - peak) ** 2, axis=1) / (2 * sigma**2))
    return pos, scores


def test_recovers_known_peak_within_1cm():
    peak = np.array([0.03, -0.42, 0.18])
    pos, scores = field(peak)
    # a weaker second peak must not win the largest-cluster vote
    second = np.array([-0.12, -0.3, 0.3])
    scores = scores + 0.6 * np.exp(-np.sum((pos - second) ** 2, axis=1) / (2 * 0.02**2))
    rec = find_optimum(pos, scores, np.ones(len(pos), bool), CFG)
    assert rec["status"] == "ok"
    assert np.linalg.norm(np.array(rec["position"]) - peak) < 0.01
    assert rec["cluster_size"] >= CFG.min_samples and rec["top_m"] == 64
    assert all(np.isfinite(rec["position"]))


def test_positions_in_object_frame():
    q = np.array([np.cos(0.3), 0, 0, np.sin(0.3)])
    obj = np.array([0.1, 0.2, 0.4, *q])
    p_obj = np.array([[0.0, -0.5, 0.1]])
    cam_world = obj[:3] + p_obj @ quat_to_matrix(q).T
    cam = np.concatenate([cam_world, [[1, 0, 0, 0]]], axis=1)
    np.testing.assert_allclose(positions_in_object(cam, obj), p_obj, atol=1e-12)


@pytest.mark.parametrize(
    ("case", "reason"),
    [("never_visible", "never visible"), ("all_zero", "all view scores are zero"), ("nan", "NaN")],
)
def test_bad_inputs_fail_with_reason(case, reason):
    pos, scores = field(np.zeros(3), n=50)
    visible = np.ones(50, bool)
    if case == "never_visible":
        visible[:] = False
    elif case == "all_zero":
        scores[:] = 0.0
    else:
        scores[3] = np.nan
    rec = find_optimum(pos, scores, visible, CFG)
    assert rec["status"] == "failed" and rec["position"] is None
    assert reason in rec["reason"]


def test_no_cluster_falls_back_to_best_view():
    pos, scores = field(np.array([0, -0.4, 0.2]), n=40)
    rec = find_optimum(pos, scores, np.ones(40, bool), OptimumConfig(top_m=8, min_samples=20))
    assert rec["status"] == "fallback" and "DBSCAN" in rec["reason"]
    np.testing.assert_allclose(rec["position"], pos[np.argmax(scores)])


def test_top_m_of_four_or_fewer_is_the_best_view_and_says_why():
    """``optimum.top_m <= 4`` gives the best single view (the best-view labels): too few views to
    set eps, and the reason says so instead of blaming DBSCAN."""
    pos, scores = field(np.array([0.1, -0.3, 0.2]), n=40)
    for m in (2, 4):
        rec = find_optimum(pos, scores, np.ones(40, bool), OptimumConfig(top_m=m))
        assert rec["status"] == "fallback" and rec["top_m"] == m
        assert f"optimum.top_m={m}" in rec["reason"] and "DBSCAN found" not in rec["reason"]
        np.testing.assert_allclose(rec["position"], pos[np.argmax(scores)])
    assert find_optimum(pos, scores, np.ones(40, bool), OptimumConfig(top_m=5))["eps_m"] > 0


def test_deterministic():
    pos, scores = field(np.array([0.0, -0.35, 0.25]), seed=3)
    a = find_optimum(pos, scores, np.ones(len(pos), bool), CFG)
    b = find_optimum(pos, scores, np.ones(len(pos), bool), CFG)
    assert a == b
