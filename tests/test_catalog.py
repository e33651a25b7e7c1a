"""The catalog's resting-pose search: the pruned search gives the exhaustive search's answer
(:func:`pipeline.sim.catalog.stable_rest_exhaustive`, the specification)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from pipeline.config import ObjectsConfig
from pipeline.sim import catalog
from pipeline.sim.catalog import stable_rest
from pipeline.sim.catalog import stable_rest_exhaustive as exhaustive_rest


def hull_of(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    verts, faces, _ = catalog._hull(points - points.mean(axis=0), catalog.Path("test"))
    return verts, faces


def same(a, b) -> bool:
    return np.array_equal(a[0], b[0]) and a[1] == b[1]


def default_hulls(count: int) -> list[tuple[np.ndarray, np.ndarray]]:
    cfg = ObjectsConfig()
    out = []
    for p in catalog.list_meshes(cfg, catalog.default_mesh_root()):
        try:
            v = catalog.load_vertices(p)
        except catalog.MvpError:
            continue
        v = v * (cfg.default_extent_m / float((v.max(axis=0) - v.min(axis=0)).max()))
        out.append(hull_of(v))
        if len(out) == count:
            return out
    return out


def test_pruned_search_equals_exhaustive_on_bundled_meshes():
    rng = np.random.default_rng(3)
    hulls = default_hulls(60)
    assert len(hulls) == 60
    for verts, faces in hulls:
        for stretch in (np.ones(3), rng.uniform(0.4, 2.5, 3)):
            v = verts * stretch
            for margin in (0.004, 0.0, 0.02):
                assert same(stable_rest(v, faces, margin), exhaustive_rest(v, faces, margin))


@pytest.mark.parametrize("margin", [0.004, 0.05, 10.0])
def test_pruned_search_equals_exhaustive_on_shapes(margin):
    """Ties (a box's opposite faces are equally tall), round blobs, and a margin no plane has
    (every plane unstable: the most stable one, the search's second loop)."""
    rng = np.random.default_rng(7)
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    shapes = [
        corners * [0.04, 0.06, 0.1],
        corners * [0.05, 0.05, 0.05],
        np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.08, 0], [0.02, 0.02, 0.12]], float),
    ]
    for _ in range(6):
        d = rng.normal(size=(80, 3))
        shapes.append(0.05 * d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.5, 2, 3))
    for pts in shapes:
        verts, faces = hull_of(pts)
        assert ConvexHull(verts).volume > 0
        assert same(stable_rest(verts, faces, margin), exhaustive_rest(verts, faces, margin))


def test_rest_is_upright_for_a_standing_box():
    """A 4 x 6 x 10 cm box stands on its smallest face: the tallest stable resting pose."""
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    verts, faces = hull_of(corners * [0.04, 0.06, 0.1])
    q, height = stable_rest(np.roll(verts, 1, axis=1), faces)  # the long side along x
    assert height == pytest.approx(0.1)
    assert np.isclose(np.linalg.norm(q), 1.0) and q[0] >= 0
