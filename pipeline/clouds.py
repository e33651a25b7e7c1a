"""Compiled per-pixel kernels of the render stage: frame decoding and cloud extraction.

One pass over a rendered frame replaces some forty numpy passes (each a full-image temporary) of
:func:`pipeline.render.split_observations_reference`, which stays as the specification: the
kernels repeat its arithmetic operation for operation, in the same precisions (float32 where
numpy computes float32 under NEP 50, float64 where it promotes), so their clouds are bit-identical
to it (``tests/test_clouds.py`` compares them on rendered frames at several resolutions).

Compiled with numba (``cache=True``: one compilation per machine, then loaded from
``__pycache__``), no fast-math, so no reassociation or fused multiply-adds.
"""

from __future__ import annotations

import numba
import numpy as np

CELLS_MAX = 1 << 24  # cells of the dense voxel table (64 MB of int32); beyond: numpy reference


@numba.njit(cache=True, nogil=True, error_model="numpy")
def decode_frame(zbuf, seg, lut, wide, c_lin, d_lin, depth_out, geom_out):  # pragma: no cover
    """OpenGL buffers (bottom-up rows) -> metric z-depth (float32) and geom id (-1: none).

    ``zbuf``: (H, W) float32 depth in [0, 1]; ``seg``: (H, W, 3) uint8 segmentation colours;
    ``lut``: segid + 1 -> geom id; ``wide``: ids use all three channels (else red only).
    Depth as ``mujoco.Renderer``: ``d_lin / (z + c_lin)`` in float64, rounded to float32.
    """
    h, w = zbuf.shape
    top = len(lut) - 1
    for v in range(h):
        row = h - 1 - v
        for u in range(w):
            depth_out[v, u] = np.float32(d_lin / (np.float64(zbuf[row, u]) + c_lin))
            if wide:
                sid = (
                    np.int64(seg[row, u, 0])
                    | (np.int64(seg[row, u, 1]) << 8)
                    | (np.int64(seg[row, u, 2]) << 16)
                )
                geom_out[v, u] = lut[min(sid, top)]
            else:
                geom_out[v, u] = lut[seg[row, u, 0]]


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _scene_row(
    grow, drow, mrow, s, rv, cam, lo0, lo1, lo2, s0, s1, s2, cell_row, x_row, y_row
):  # pragma: no cover
    """The branch-free half of one scene-grid row of :func:`split_view` (see there)."""
    ccx, ccy, czf, rf, fxf, fyf, cxf, voxf, r2 = cam
    for q in range(len(grow)):
        g = grow[q]
        z = drow[q]
        x = (np.float64(q * s) - cxf) * np.float64(z / fxf)
        y = rv * np.float64(z / fyf)
        dx = x - ccx
        dy = y - ccy
        dz = z - czf
        px = np.float32(x)
        py = np.float32(y)
        i = np.int32(np.floor(px / voxf)) - lo0
        j = np.int32(np.floor(py / voxf)) - lo1
        k = np.int32(np.floor(z / voxf)) - lo2
        keep = (g >= 0) & (mrow[q] == 0) & (abs(dz) <= rf)
        keep &= dx * dx + dy * dy + np.float64(dz * dz) <= r2
        inside = (i >= 0) & (j >= 0) & (k >= 0) & (i < s0) & (j < s1) & (k < s2)
        # -2: kept but outside the box (cannot happen; the caller falls back)
        cell_row[q] = ((k * s1 + j) * s0 + i) if inside else -2
        cell_row[q] = cell_row[q] if keep else -1
        x_row[q] = px
        y_row[q] = py


@numba.njit(cache=True, nogil=True, error_model="numpy")
def split_view(  # pragma: no cover
    depth,
    geom,
    obj_ids,
    fx,
    fy,
    cx,
    cy,
    centre,
    r,
    vox,
    s,
    lo,
    span,
    table,
    stamp,
    obj_out,
    scn_out,
    mask_out,
    cell_row,
    x_row,
    y_row,
):
    """Object cloud, voxelised scene cloud and object mask of one view (camera frame).

    The object cloud: every object pixel in row-major order, ``((u - cx) z / fx, (v - cy) z / fy,
    z)`` in float64, rounded to float32.  The scene cloud: on the stride-``s`` grid, non-object
    geometry pixels whose depth is within ``r`` of the centre's and whose point is within ``r`` of
    it, rounded to float32; of those, the first in each ``vox`` cell (``floor(p / vox)`` in
    float32), in pixel order.  Cells index ``table`` (one per cell of the box ``lo`` + [0,
    ``span``), x fastest) by equality with ``stamp`` (a fresh value per call: nothing to reset).
    Each grid row is done in two loops: a branch-free one the compiler vectorises (points, cells,
    -1 where rejected, into the ``*_row`` scratch) and the sequential first-per-cell test.

    Returns (object count, scene count); the scene count is -1 if a cell fell outside the box
    (the caller falls back to the reference).
    """
    h, w = depth.shape
    n_obj = 0
    for v in range(h):
        grow, drow, mrow = geom[v], depth[v], mask_out[v]
        o0 = obj_ids[0]
        any_hit = False
        for u in range(w):
            mrow[u] = grow[u] == o0
            any_hit |= grow[u] == o0
        for o in obj_ids[1:]:
            for u in range(w):
                mrow[u] |= grow[u] == o
                any_hit |= grow[u] == o
        if not any_hit:
            continue
        for u in range(w):
            if mrow[u]:
                z = np.float64(drow[u])
                obj_out[n_obj, 0] = np.float32((np.float64(u) - cx) * (z / fx))
                obj_out[n_obj, 1] = np.float32((np.float64(v) - cy) * (z / fy))
                obj_out[n_obj, 2] = np.float32(z)
                n_obj += 1
    czf = np.float32(centre[2])
    rf = np.float32(r)
    fxf = np.float32(fx)
    fyf = np.float32(fy)
    cxf = np.float64(np.float32(cx))
    cyf = np.float64(np.float32(cy))
    voxf = np.float32(vox)
    r2 = r * r
    cam = (centre[0], centre[1], czf, rf, fxf, fyf, cxf, voxf, r2)
    lo0, lo1, lo2 = np.int32(lo[0]), np.int32(lo[1]), np.int32(lo[2])
    s0, s1, s2 = np.int32(span[0]), np.int32(span[1]), np.int32(span[2])
    nu = (w + s - 1) // s
    n_scn = 0
    for v in range(0, h, s):
        rv = np.float64(v) - cyf
        if s == 1:  # contiguous rows: the vectoriser's best case
            grow, drow, mrow = geom[v], depth[v], mask_out[v]
            _scene_row(
                grow, drow, mrow, 1, rv, cam, lo0, lo1, lo2, s0, s1, s2, cell_row, x_row, y_row
            )
        else:
            grow, drow, mrow = geom[v, ::s], depth[v, ::s], mask_out[v, ::s]
            _scene_row(
                grow, drow, mrow, s, rv, cam, lo0, lo1, lo2, s0, s1, s2, cell_row, x_row, y_row
            )
        for q in range(nu):
            cell = cell_row[q]
            if cell < 0:
                if cell == -2:
                    return n_obj, -1
                continue
            if table[cell] == stamp:
                continue
            table[cell] = stamp
            scn_out[n_scn, 0] = x_row[q]
            scn_out[n_scn, 1] = y_row[q]
            scn_out[n_scn, 2] = drow[q]
            n_scn += 1
    return n_obj, n_scn


class CloudSplitter:
    """Reusable buffers and voxel table for :func:`split_view` (one per process and frame size)."""

    def __init__(self) -> None:
        self._table = np.zeros(0, np.int32)
        self._stamp = 0
        self._shape: tuple[int, int] = (0, 0)

    def _buffers(self, shape: tuple[int, int]) -> None:
        if shape != self._shape:
            h, w = shape
            self._obj = np.empty((h * w, 3), np.float32)
            self._scn = np.empty((h * w, 3), np.float32)
            self._cell = np.empty(w, np.int32)
            self._x = np.empty(w, np.float32)
            self._y = np.empty(w, np.float32)
            self._shape = shape

    def split(
        self,
        depth: np.ndarray,
        geom: np.ndarray,
        obj_ids: np.ndarray,
        K,
        centre: np.ndarray,
        r: float,
        vox: float,
        s: int,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(object cloud, scene cloud, mask) as new arrays; None where the reference must run
        (a voxel box beyond :data:`CELLS_MAX`)."""
        self._buffers(depth.shape)
        c = np.asarray(centre, dtype=np.float64)
        # every kept scene point lies within r of the centre: its cell within the box, with a
        # margin of two cells for float32 rounding at the faces
        lo = np.floor((c - r) / vox).astype(np.int64) - 2
        span = np.floor((c + r) / vox).astype(np.int64) + 3 - lo
        cells = int(np.prod(span))
        if cells > CELLS_MAX:
            return None
        if len(self._table) < cells:
            self._table = np.zeros(cells, np.int32)
            self._stamp = 0
        self._stamp += 1
        if self._stamp >= np.iinfo(np.int32).max:
            self._table[:] = 0
            self._stamp = 1
        mask = np.empty(depth.shape, np.uint8)
        n_obj, n_scn = split_view(
            depth,
            geom,
            np.asarray(obj_ids, dtype=np.int32),
            float(K.fx),
            float(K.fy),
            float(K.cx),
            float(K.cy),
            c,
            float(r),
            float(vox),
            int(s),
            lo,
            span,
            self._table,
            np.int32(self._stamp),
            self._obj,
            self._scn,
            mask,
            self._cell,
            self._x,
            self._y,
        )
        if n_scn < 0:
            return None
        return self._obj[:n_obj].copy(), self._scn[:n_scn].copy(), mask.view(bool)
