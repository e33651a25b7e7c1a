"""scripts/generic_tie_break.py: among an object's tied best views, the one nearest frontal-high."""

from __future__ import annotations

import numpy as np

from pipeline.views import spherical_to_offset
from scripts import generic_tie_break as gt

IDENTITY = np.array([0.0, 0.0, 0.45, 1.0, 0.0, 0.0, 0.0])


def _pos(az_deg, el_deg):
    return spherical_to_offset(np.radians(az_deg), np.radians(el_deg), 0.4).tolist()


def test_sphere_angle():
    assert gt.sphere_angle_deg(np.array([0.0]), np.array([45.0]), 0.0, 45.0)[0] < 1e-6
    np.testing.assert_allclose(gt.sphere_angle_deg(np.array([90.0]), np.array([0.0]), 0, 0), 90)
    np.testing.assert_allclose(gt.sphere_angle_deg(np.array([0.0]), np.array([90.0]), 60, 0), 90)


def test_ties_go_to_the_view_nearest_frontal_high():
    dirs = [(40, 10), (5, 40), (-30, 20), (0, 45)]  # the last is not tied: lower score
    rec = {
        "best_view": 7,
        "cluster_size": 1,
        "cluster_views": [7],
        "position": _pos(40, 10),
        "ranked": {"views": [7, 2, 9, 4], "positions": [_pos(*d) for d in dirs]},
    }
    agg = np.zeros(10)
    agg[[7, 2, 9]] = 1.0
    agg[4] = 0.9
    untied = {**rec, "best_view": 7}
    cluster = {**rec, "cluster_size": 3}
    optima = {"a": rec, "b": cluster, "c": untied, "d": {"position": None}}
    scores = {"a": agg, "b": agg, "c": np.where(np.arange(10) == 7, 1.0, 0.5), "d": agg}
    poses = dict.fromkeys(optima, IDENTITY)
    out, changed = gt.tie_break(optima, scores, poses, 0.0, 45.0)
    assert changed == 1
    assert out["a"]["best_view"] == 2 and out["a"]["cluster_views"] == [2]
    np.testing.assert_allclose(out["a"]["position"], _pos(5, 40))
    assert out["b"] == cluster and out["c"] == untied and out["d"] == {"position": None}
    assert optima["a"]["best_view"] == 7  # the input is not modified
    # within one grasp in ten of the best, the frontal-high view itself counts as tied
    out, changed = gt.tie_break(optima, scores, poses, 0.0, 45.0, tolerance=0.1)
    assert changed == 1 and out["a"]["best_view"] == 4
    np.testing.assert_allclose(out["a"]["position"], _pos(0, 45))
    # "c": its other views score 0.5 and are not in reach of 0.1
    assert out["c"] == untied
