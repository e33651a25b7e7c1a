"""PointNet++ set abstraction (Qi et al. 2017) in PyTorch, no custom ops (paper §III-C1).

The building blocks (farthest point sampling, ball query, grouping) are shared with
:mod:`pipeline.model.pointnext` and with preprocessing (:mod:`pipeline.inference`).  Each fast,
batched op has a naive loop reference beside it (``*_naive``), and ``tests/test_model.py`` checks
that they agree, as pytorch3d does for ``sample_farthest_points``.  On a CPU, FPS follows
fpsample's exact FPS rule and the ball query PointNet++'s, as numba kernels (both index
computations, never differentiated); so are the training path's max over a ball's neighbours
(:func:`max_neighbours`), whose gradient is torch's ``max`` backward, and the gradient of its
grouped sum (:func:`grouped_sum`), autograd's to the bit.

Coordinates entering the encoders are centred on the cloud centroid and divided by
``POINT_SCALE_M`` (done in :mod:`pipeline.model.mvpnet`), so radii here are in those units.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass

import numba
import numpy as np
import torch
from torch import nn

POINT_SCALE_M = 0.1  # 10 cm: an object of the catalog (~7.5 cm) spans about one unit


# --- sampling and grouping -------------------------------------------------------------------


@torch.no_grad()
def farthest_point_sample(xyz: torch.Tensor, n: int) -> torch.Tensor:
    """Farthest point sampling, starting at index 0 (deterministic).

    xyz: (B, N, 3) float; n <= N.  Returns (B, n) int64 indices.  Each step takes the point
    farthest from those chosen (squared distances in float32, summed x + y + z); a tie goes to
    the highest index.  That is fpsample's exact ``fps_sampling`` rule, which trained every
    checkpoint before this kernel: the same sequence, so the same networks.

    On a CPU a numba kernel (:func:`_fps_rows`): one pass per step that updates the distances
    and their maximum over coordinate columns (vectorised), then a backward scan for the
    maximum's last index; about twice as fast as fpsample's at a decision's 1024 -> 128 points
    (docs/architecture.md, "Decision time"; ``benchmarks/index_ops.py``).  A batch of several clouds runs one per thread on
    torch's intra-op threads, so a decision pinned to one thread stays on one core."""
    B, N, _ = xyz.shape
    if n > N:
        raise ValueError(f"farthest_point_sample: asked for {n} of {N} points")
    if xyz.device.type != "cpu":
        return farthest_point_sample_torch(xyz, n)
    out = np.empty((B, n), dtype=np.int64)
    if B == 0 or n == 0:
        return torch.from_numpy(out)
    x = np.ascontiguousarray(xyz.detach().to(torch.float32).numpy())
    threads = min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS, B)
    if threads > 1:
        numba.set_num_threads(threads)
        _fps_parallel(x, out, threads)
    else:
        _fps_rows(x, out, 0, B)
    return torch.from_numpy(out)


# nnan: no NaN reaches the loop (inputs are finite), which lets LLVM vectorise the min/max;
# contraction and reassociation stay off, so each distance is the float32
# ((dx*dx + dy*dy) + dz*dz) of the reference
@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"nnan"})
def _fps_rows(xyz, out, start, stop):  # pragma: no cover (compiled)
    """:func:`farthest_point_sample` of the clouds ``start``..``stop - 1`` of ``xyz`` (B, N, 3)
    into ``out`` (B, n)."""
    N, n = xyz.shape[1], out.shape[1]
    x = np.empty(N, np.float32)
    y = np.empty(N, np.float32)
    z = np.empty(N, np.float32)
    d = np.empty(N, np.float32)
    for b in range(start, stop):
        for j in range(N):
            x[j], y[j], z[j] = xyz[b, j, 0], xyz[b, j, 1], xyz[b, j, 2]
            d[j] = np.inf
        cur = 0
        for i in range(n):
            out[b, i] = cur
            if i == n - 1:
                break
            cx, cy, cz = x[cur], y[cur], z[cur]
            m = np.float32(-1.0)
            for j in range(N):
                dx = x[j] - cx
                dy = y[j] - cy
                dz = z[j] - cz
                v = min(dx * dx + dy * dy + dz * dz, d[j])
                d[j] = v
                m = max(m, v)
            j = N - 1
            while j > 0 and d[j] != m:  # the last index at the maximum
                j -= 1
            cur = j


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _fps_parallel(xyz, out, chunks):  # pragma: no cover (compiled)
    """:func:`_fps_rows` over the batch in ``chunks`` chunks, one per thread."""
    B = xyz.shape[0]
    for c in numba.prange(chunks):
        _fps_rows(xyz, out, B * c // chunks, B * (c + 1) // chunks)


@torch.no_grad()
def farthest_point_sample_torch(xyz: torch.Tensor, n: int) -> torch.Tensor:
    """Batched pure-torch FPS (the GPU path of :func:`farthest_point_sample`, same tie rule)."""
    B, N, _ = xyz.shape
    idx = torch.zeros(B, n, dtype=torch.long, device=xyz.device)
    dist = torch.full((B, N), float("inf"), dtype=xyz.dtype, device=xyz.device)
    far = torch.zeros(B, dtype=torch.long, device=xyz.device)
    rows = torch.arange(B, device=xyz.device)
    for i in range(n):
        idx[:, i] = far
        c = xyz[rows, far].unsqueeze(1)  # (B, 1, 3)
        dist = torch.minimum(dist, ((xyz - c) ** 2).sum(-1))  # (B, N)
        far = N - 1 - dist.flip(-1).argmax(-1)  # (B,) the last index at the maximum
    return idx


def farthest_point_sample_naive(xyz: torch.Tensor, n: int) -> torch.Tensor:
    """Loop reference for :func:`farthest_point_sample` (one cloud and one point at a time;
    float32 distances, a tie to the highest index)."""
    out = []
    for cloud in xyz.to(torch.float32).numpy():
        chosen = [0]
        best = [np.float32(np.inf)] * len(cloud)
        while len(chosen) < n:
            last = cloud[chosen[-1]]
            for j, p in enumerate(cloud):
                dx, dy, dz = (p[0] - last[0]), (p[1] - last[1]), (p[2] - last[2])
                best[j] = min(best[j], dx * dx + dy * dy + dz * dz)  # float32 throughout
            m = max(best)
            chosen.append(len(best) - 1 - best[::-1].index(m))
        out.append(chosen)
    return torch.tensor(out, dtype=torch.long)


#: the ball query's pruning block (points in index order): a rendered cloud is in image order,
#: so consecutive points lie close together and most blocks' boxes miss a given ball
BALL_BLOCK = 16
#: fewer points than this and the query scans without pruning: the deeper levels' clouds are in
#: FPS order, spread over the object, where few blocks could be skipped
BALL_PRUNE_MIN_POINTS = 512


@torch.no_grad()
def ball_query(xyz: torch.Tensor, centres: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    """The first ``k`` points (in index order) within ``radius`` of each centre, as in PointNet++.

    xyz: (B, N, 3); centres: (B, S, 3).  Returns (B, S, k) int64.  Slots beyond the points found
    repeat the first one found; a centre with no neighbour (never the case when centres are a
    subset of xyz) gets index 0.  In the ball: squared distance < radius², computed in float64
    (the differences of float32 inputs are exact there; the sum of their squares is rounded in
    the same order as :func:`ball_query_naive`, so the two pick the same points).

    On a CPU a numba kernel scans each centre's points and stops at the k-th found: at batch 1
    (a decision) 5-20x faster than the dense (S, N) form of :func:`ball_query_torch`, which is
    the GPU path.  On a cloud of at least ``BALL_PRUNE_MIN_POINTS`` it skips each block of
    ``BALL_BLOCK`` consecutive points whose bounding box lies outside the ball: the box's
    squared distance, rounded the same way, is never above a member's, so no point in the ball
    is ever skipped and the answer is the unpruned scan's.  It uses torch's intra-op thread
    count, so a decision pinned to one thread (:func:`pipeline.inference.forward_one`) stays on
    one core."""
    if xyz.device.type != "cpu":
        return ball_query_torch(xyz, centres, radius, k)
    B, S = centres.shape[:2]
    N = xyz.shape[1]
    out = np.empty((B, S, k), dtype=np.int64)
    if B * S == 0 or k == 0:
        return torch.from_numpy(out)
    x = np.ascontiguousarray(xyz.detach().to(torch.float32).numpy())
    c = np.ascontiguousarray(centres.detach().to(torch.float32).numpy())
    r2 = float(radius) * float(radius)
    blk = BALL_BLOCK if N >= BALL_PRUNE_MIN_POINTS else max(N, 1)
    threads = min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS)
    if threads > 1 and B > 1:
        numba.set_num_threads(threads)
        _ball_query_parallel(x, c, r2, blk, out, threads)
    else:
        _ball_query_serial(x, c, r2, blk, out)
    return torch.from_numpy(out)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _block_boxes(xyz, blk):  # pragma: no cover (compiled)
    """Per cloud, the float64 bounding box of each block of ``blk`` consecutive points:
    (lo, hi), each (B, ceil(N / blk), 3)."""
    B, N = xyz.shape[0], xyz.shape[1]
    nb = (N + blk - 1) // blk
    lo = np.full((B, nb, 3), np.inf)
    hi = np.full((B, nb, 3), -np.inf)
    for b in range(B):
        for j in range(N):
            q = j // blk
            for a in range(3):
                v = np.float64(xyz[b, j, a])
                lo[b, q, a] = min(lo[b, q, a], v)
                hi[b, q, a] = max(hi[b, q, a], v)
    return lo, hi


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _ball_query_rows(xyz, centres, r2, lo, hi, out, start, stop):  # pragma: no cover (compiled)
    """:func:`ball_query` for the flat (b, s) rows ``start``..``stop - 1`` of ``out`` (B, S, K);
    ``lo``, ``hi``: :func:`_block_boxes` of ``xyz``."""
    S, K, N = centres.shape[1], out.shape[2], xyz.shape[1]
    nb = lo.shape[1]
    blk = (N + nb - 1) // nb
    for t in range(start, stop):
        b, s = t // S, t % S
        cx = np.float64(centres[b, s, 0])
        cy = np.float64(centres[b, s, 1])
        cz = np.float64(centres[b, s, 2])
        n = 0
        for q in range(nb):
            # the box's squared distance: each term at most a member's, in the same rounding
            # (one block: no pruning, the plain scan)
            if nb > 1:
                ex = max(lo[b, q, 0] - cx, 0.0, cx - hi[b, q, 0])
                ey = max(lo[b, q, 1] - cy, 0.0, cy - hi[b, q, 1])
                ez = max(lo[b, q, 2] - cz, 0.0, cz - hi[b, q, 2])
                if ex * ex + ey * ey + ez * ez >= r2:
                    continue
            for j in range(q * blk, min(N, (q + 1) * blk)):
                dx = np.float64(xyz[b, j, 0]) - cx
                dy = np.float64(xyz[b, j, 1]) - cy
                dz = np.float64(xyz[b, j, 2]) - cz
                if dx * dx + dy * dy + dz * dz < r2:
                    out[b, s, n] = j
                    n += 1
                    if n == K:
                        break
            if n == K:
                break
        first = out[b, s, 0] if n > 0 else 0
        for i in range(n, K):
            out[b, s, i] = first


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _ball_query_serial(xyz, centres, r2, blk, out):  # pragma: no cover (compiled)
    """:func:`_ball_query_rows` over every row, boxes of ``blk`` points (one compiled call: a
    decision's small queries pay one dispatch)."""
    lo, hi = _block_boxes(xyz, blk)
    _ball_query_rows(xyz, centres, r2, lo, hi, out, 0, centres.shape[0] * centres.shape[1])


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _ball_query_parallel(xyz, centres, r2, blk, out, chunks):  # pragma: no cover (compiled)
    """:func:`_ball_query_rows` over every row in ``chunks`` chunks, one per thread."""
    lo, hi = _block_boxes(xyz, blk)
    rows = centres.shape[0] * centres.shape[1]
    for c in numba.prange(chunks):
        _ball_query_rows(
            xyz, centres, r2, lo, hi, out, rows * c // chunks, rows * (c + 1) // chunks
        )


@torch.no_grad()
def ball_query_torch(
    xyz: torch.Tensor, centres: torch.Tensor, radius: float, k: int
) -> torch.Tensor:
    """:func:`ball_query` as dense tensor ops over (B, S, N), for any device (the GPU path).

    The in-ball test goes through ``torch.cdist``, whose matrix-product form can decide a point
    lying within float32 rounding of the sphere differently from the CPU kernel."""
    B, S = centres.shape[:2]
    N = xyz.shape[1]
    within = torch.cdist(centres, xyz).square() < radius * radius  # (B, S, N)
    # the j-th in-ball point (index order) is where the running count first reaches j
    count = within.cumsum(-1, dtype=torch.int32)  # (B, S, N), non-decreasing
    j = torch.arange(1, k + 1, dtype=torch.int32, device=xyz.device).expand(B, S, k)
    idx = torch.searchsorted(count, j.contiguous())  # (B, S, k), N where fewer than j
    first = idx[..., :1]  # (B, S, 1)
    first = torch.where(first == N, torch.zeros_like(first), first)
    return torch.where(idx == N, first, idx)  # (B, S, k)


def ball_query_naive(
    xyz: torch.Tensor, centres: torch.Tensor, radius: float, k: int
) -> torch.Tensor:
    """Loop reference for :func:`ball_query`."""
    out = []
    for cloud, cs in zip(xyz.tolist(), centres.tolist(), strict=True):
        rows = []
        for c in cs:
            found = [
                j
                for j, p in enumerate(cloud)
                if sum((a - b) ** 2 for a, b in zip(p, c, strict=True)) < radius * radius
            ][:k]
            found = found or [0]
            rows.append(found + [found[0]] * (k - len(found)))
        out.append(rows)
    return torch.tensor(out, dtype=torch.long)


#: the training path's max over a ball's neighbours is :func:`max_neighbours` (``False``:
#: torch's ``max(dim=2).indices``, the reference that tests and ``benchmarks/model.py`` compare
#: it against; see :func:`torch_argmax`)
COMPILED_ARGMAX = True


@contextlib.contextmanager
def _reference_path(flag: str) -> Iterator[None]:
    """The module flag ``flag`` set to False (its reference path) for the duration."""
    here = globals()
    before, here[flag] = here[flag], False
    try:
        yield
    finally:
        here[flag] = before


def torch_argmax() -> contextlib.AbstractContextManager[None]:
    """Take the neighbour max with torch's ``max(dim=2)`` (the reference) for the duration."""
    return _reference_path("COMPILED_ARGMAX")


@torch.no_grad()
def max_neighbours(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The maximum over K of a grouped tensor x (B, S, K, C) and its index: values (B, S, C) and
    indices (B, S, C) int64, exactly ``torch.max(x, dim=2)`` on a CPU: the first index at the
    maximum, and a NaN is the maximum (its first index), as torch's reduction propagates it.
    Not differentiated (:func:`pool_neighbours` is).

    On a CPU a numba kernel (:func:`_max_k_rows`): per (b, s) row, one pass over K that keeps
    each channel's running maximum and its index with selects instead of branches, so LLVM
    vectorises the channels.  torch's reduction with indices over a non-inner dimension is about
    5x slower at the first set-abstraction level's (32, 128, 16, 64), where it was the training
    step's dearest op after the matrix products (docs/architecture.md, "Training speed").  A
    batch runs on torch's intra-op threads."""
    if (
        x.device.type != "cpu"
        or not COMPILED_ARGMAX
        or x.dtype not in (torch.float32, torch.float64)
    ):
        return tuple(x.max(dim=2))  # type: ignore[return-value]
    B, S, K, C = x.shape
    if K == 0:
        raise IndexError("max_neighbours: an empty neighbour dimension has no maximum")
    arr = x.detach().numpy()
    values = np.empty((B * S, C), dtype=arr.dtype)
    out = np.empty((B * S, C), dtype=np.int64)
    if out.size:
        rows = np.ascontiguousarray(arr).reshape(B * S, K, C)
        threads = min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS, B * S)
        if threads > 1:
            numba.set_num_threads(threads)
            _max_k_parallel(rows, values, out, threads)
        else:
            _max_k_rows(rows, values, out, 0, B * S)
    return torch.from_numpy(values).view(B, S, C), torch.from_numpy(out).view(B, S, C)


class _PoolNeighbours(torch.autograd.Function):
    """x (B, S, K, C) -> its maximum over K, with torch's ``max`` backward: the gradient goes to
    the one entry :func:`max_neighbours` chose, scattered into zeros."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        values, idx = max_neighbours(x)
        ctx.save_for_backward(idx)
        ctx.shape = x.shape
        return values

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (idx,) = ctx.saved_tensors
        out = grad.new_zeros(ctx.shape)
        return out.scatter_(2, idx.unsqueeze(2), grad.unsqueeze(2))


def pool_neighbours(x: torch.Tensor) -> torch.Tensor:
    """``torch.max(x, dim=2).values`` of a grouped tensor x (B, S, K, C), with its gradient, by
    :func:`max_neighbours` (the same values, the same gradient)."""
    if x.device.type != "cpu" or not COMPILED_ARGMAX:
        return x.max(dim=2).values
    return _PoolNeighbours.apply(x)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _max_k_rows(x, values, out, start, stop):  # pragma: no cover (compiled)
    """:func:`max_neighbours` of the rows ``start``..``stop - 1`` of ``x`` (R, K, C) into
    ``values`` and ``out`` (R, C)."""
    K, C = x.shape[1], x.shape[2]
    best = np.empty(C, x.dtype)
    idx = np.empty(C, np.int32)
    for r in range(start, stop):
        for c in range(C):
            best[c] = x[r, 0, c]
            idx[c] = 0
        for k in range(1, K):
            kk = np.int32(k)
            for c in range(C):
                v = x[r, k, c]
                b = best[c]
                take = (v > b) | ((v != v) & (b == b))  # larger, or the first NaN
                best[c] = v if take else b
                idx[c] = kk if take else idx[c]
        for c in range(C):
            values[r, c] = best[c]
            out[r, c] = idx[c]


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _max_k_parallel(x, values, out, chunks):  # pragma: no cover (compiled)
    """:func:`_max_k_rows` over every row in ``chunks`` chunks, one per thread."""
    R = x.shape[0]
    for c in numba.prange(chunks):
        _max_k_rows(x, values, out, R * c // chunks, R * (c + 1) // chunks)


#: the training path's grouped sum ``Σ_k x[nbr]`` takes its gradient from a numba kernel
#: (:func:`grouped_sum`; ``False``: autograd's own through ``index_select``, the reference that
#: tests and ``benchmarks/model.py`` compare it against; see :func:`torch_grouped_sum`)
COMPILED_GROUPED_SUM = True


def torch_grouped_sum() -> contextlib.AbstractContextManager[None]:
    """Take the grouped sum's gradient through torch's ``index_select`` (the reference) for the
    duration."""
    return _reference_path("COMPILED_GROUPED_SUM")


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _add_rows(g, dense, has_dense, nbr, out, start, stop):  # pragma: no cover (compiled)
    """``out[b, nbr[b, s, k]] += g[b, s] (+ dense[b, s, k])`` for the clouds ``start``..``stop - 1``
    in (s, k) order, the order in which ``index_add_`` walks its flattened index."""
    S, K = nbr.shape[1], nbr.shape[2]
    C = g.shape[2]
    for b in range(start, stop):
        for s in range(S):
            for k in range(K):
                j = nbr[b, s, k]
                if has_dense:
                    for c in range(C):
                        out[b, j, c] += dense[b, s, k, c] + g[b, s, c]
                else:
                    for c in range(C):
                        out[b, j, c] += g[b, s, c]


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _add_rows_parallel(g, dense, has_dense, nbr, out, chunks):  # pragma: no cover (compiled)
    """:func:`_add_rows` over every cloud in ``chunks`` chunks, one per thread (a cloud's rows
    are its own, so no two threads add into one)."""
    B = nbr.shape[0]
    for c in numba.prange(chunks):
        _add_rows(g, dense, has_dense, nbr, out, B * c // chunks, B * (c + 1) // chunks)


class _GroupedSum(torch.autograd.Function):
    """(x (B, N, C), nbr (B, S, K)) -> (Σ_k x[nbr] (B, S, C), x[nbr] (B, S, K, C)), computed as
    :func:`gather_points` and ``sum(2)`` are.  The backward adds each (b, s)'s gradient (plus
    the gathered tensor's own, where it has one) into the rows its neighbours came from, in
    ``index_add_``'s order: the bits of autograd's gradient, without the (B, S, K, C) copy that
    the sum's expanded gradient needs before ``index_select``'s backward can take it."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, nbr: torch.Tensor):
        gathered = gather_points(x, nbr)
        ctx.set_materialize_grads(False)
        ctx.save_for_backward(nbr)
        ctx.shape = x.shape
        return gathered.sum(2), gathered

    @staticmethod
    def backward(ctx, g_sum: torch.Tensor | None, g_gathered: torch.Tensor | None):
        if g_sum is None and g_gathered is None:
            return None, None
        (nbr,) = ctx.saved_tensors
        B, N, C = ctx.shape
        S, K = nbr.shape[1], nbr.shape[2]
        dtype = (g_sum if g_sum is not None else g_gathered).dtype
        grad = torch.zeros(B, N, C, dtype=dtype)
        # an unused sum adds +0.0, which moves no bit of rows that start at +0.0
        g = torch.zeros(B, S, C, dtype=dtype) if g_sum is None else g_sum.detach().contiguous()
        has_dense = g_gathered is not None
        dense = (
            g_gathered.detach().contiguous() if has_dense else torch.empty(0, 0, 0, 0, dtype=dtype)
        )
        args = (g.numpy(), dense.numpy(), has_dense, nbr.contiguous().numpy(), grad.numpy())
        threads = min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS, B)
        if grad.numel() and S * K:
            if threads > 1:
                numba.set_num_threads(threads)
                _add_rows_parallel(*args, threads)
            else:
                _add_rows(*args, 0, B)
        return grad, None


def grouped_sum(x: torch.Tensor, nbr: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(gather_points(x, nbr).sum(2), gather_points(x, nbr))`` for x (B, N, C) and nbr
    (B, S, K) int64: the same values, and on a CPU the same gradient bit for bit, by
    :class:`_GroupedSum`'s kernel (about 4x faster than autograd's copy and ``index_add_``)."""
    if (
        x.device.type != "cpu"
        or not COMPILED_GROUPED_SUM
        or x.dtype not in (torch.float32, torch.float64)
        or not torch.is_grad_enabled()
        or not x.requires_grad
    ):
        gathered = gather_points(x, nbr)
        return gathered.sum(2), gathered
    return _GroupedSum.apply(x, nbr)


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x: (B, N, C), idx: (B, ...) int64 -> (B, ..., C).

    Rows are copied with one ``index_select`` over the flattened (B*N, C) array: on a CPU that
    is several times faster than ``torch.gather`` with an index expanded over C.
    """
    B, N, C = x.shape
    flat = idx.reshape(B, -1)  # (B, S*K)
    if B > 1:
        flat = flat + N * torch.arange(B, device=idx.device).unsqueeze(1)
    out = x.reshape(B * N, C).index_select(0, flat.reshape(-1))  # (B*S*K, C)
    return out.view(*idx.shape, C)


# --- modules ---------------------------------------------------------------------------------


def batch_norm_last(bn: nn.modules.batchnorm._BatchNorm, x: torch.Tensor) -> torch.Tensor:
    """``bn`` (BatchNorm1d/2d) applied to a channels-last tensor (..., C): the statistics run over
    every leading dimension, as BatchNorm does over (B, *spatial) of a channels-first one."""
    if bn.training and bn.track_running_stats and bn.num_batches_tracked is not None:
        bn.num_batches_tracked.add_(1)
    if bn.momentum is None:  # cumulative moving average, as _BatchNorm.forward
        momentum = 1.0 / float(bn.num_batches_tracked) if bn.training else 0.0
    else:
        momentum = bn.momentum
    batch_stats = bn.training or bn.running_mean is None
    track = not bn.training or bn.track_running_stats
    y = nn.functional.batch_norm(
        x.reshape(-1, x.shape[-1]),
        bn.running_mean if track else None,
        bn.running_var if track else None,
        bn.weight,
        bn.bias,
        batch_stats,
        momentum,
        bn.eps,
    )
    return y.view(x.shape)


def _linear_bn(
    conv: nn.Module, bn: nn.Module | None, training: bool
) -> tuple[torch.Tensor, torch.Tensor | None, bool]:
    """A 1x1 conv's (C', C) weight and bias, with the following eval-mode BatchNorm folded in.

    Returns (weight, bias, folded): ``folded`` False when ``bn`` is still to be applied (training,
    or no BatchNorm)."""
    w = conv.weight.flatten(1)
    b = conv.bias
    if bn is None or training or bn.running_mean is None:
        return w, b, False
    scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)  # (C',)
    shift = bn.bias - bn.running_mean * scale
    if b is not None:
        shift = shift + b * scale
    return w * scale.unsqueeze(1), shift, True


def _momentum(bn: nn.modules.batchnorm._BatchNorm) -> float:
    """The running-statistics momentum of one training-mode forward, as ``_BatchNorm.forward``
    (which also counts the batch)."""
    bn.num_batches_tracked.add_(1)
    if bn.momentum is None:  # cumulative moving average
        return 1.0 / float(bn.num_batches_tracked)
    return bn.momentum


#: the training-mode moment paths below (``False``: plain Conv -> BatchNorm, the reference that
#: tests and ``benchmarks/model.py`` compare them against; see :func:`plain_batchnorm`)
FUSED_TRAINING = True


def plain_batchnorm() -> contextlib.AbstractContextManager[None]:
    """Train with torch's own BatchNorm over every row (the reference) for the duration."""
    return _reference_path("FUSED_TRAINING")


def _fusable(bn: nn.Module | None) -> bool:
    """A training-mode BatchNorm whose batch statistics the moment paths below can take over."""
    return (
        FUSED_TRAINING
        and isinstance(bn, nn.modules.batchnorm._BatchNorm)
        and bn.training
        and bn.affine
        and bn.track_running_stats
        and bn.running_mean is not None
    )


def _widens(conv: nn.Module) -> bool:
    """``conv`` has at most as many inputs as outputs: its input's (C_in x C_in) Gram matrix, the
    cost of :func:`linear_bn_train`, is then no dearer than the layer itself."""
    return conv.in_channels <= conv.out_channels


def bn_affine_from_moments(
    bn: nn.modules.batchnorm._BatchNorm,
    mean: torch.Tensor,
    ex2: torch.Tensor,
    rows: int,
    sign: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Training-mode BatchNorm as a per-channel affine ``y -> a * y + c`` from the batch's first
    and second moments (``mean`` = E[y], ``ex2`` = E[y²] over ``rows`` rows, float64), and the
    running statistics updated as ``_BatchNorm`` does (unbiased variance).  Differentiable in
    ``mean`` and ``ex2``: the gradient through the batch statistics is BatchNorm's.

    ``sign`` (C',) of ±1: the moments are those of ``sign * y`` (a layer whose weight rows were
    flipped); the affine returned is for ``sign * y`` (scale ``weight * sign / std``) and the
    running mean is ``y``'s."""
    var = (ex2 - mean * mean).clamp_min(0.0)  # biased, as BatchNorm normalises with
    weight = bn.weight.double() if sign is None else bn.weight.double() * sign.double()
    a = weight * torch.rsqrt(var + bn.eps)
    c = bn.bias.double() - a * mean
    with torch.no_grad():
        m = _momentum(bn)
        unbiased = var * (rows / max(rows - 1, 1))
        true_mean = mean if sign is None else mean * sign.double()
        bn.running_mean.mul_(1 - m).add_(m * true_mean.to(bn.running_mean))
        bn.running_var.mul_(1 - m).add_(m * unbiased.to(bn.running_var))
    return a.to(bn.weight), c.to(bn.weight)


def linear_moments(x: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, int]:
    """E[y] and E[y²] per channel (float64) of ``y = x @ w.T`` over every row of x (..., C),
    from x's mean and Gram matrix (E[y] = W E[x], E[y²]_c = w_c^T E[x x^T] w_c), and the row
    count: y itself is never formed."""
    rows = x.reshape(-1, x.shape[-1])
    n = rows.shape[0]
    mean_x = rows.sum(0).double() / n  # (C,); a sum: its backward broadcasts, no (n, C) divide
    gram = (rows.transpose(0, 1) @ rows).double() / n  # (C, C)
    wd = w.double()
    return wd @ mean_x, ((wd @ gram) * wd).sum(-1), n


def linear_bn_train(
    x: torch.Tensor, w: torch.Tensor, bn: nn.modules.batchnorm._BatchNorm
) -> torch.Tensor:
    """``batch_norm(x @ w.T)`` in training mode as one linear with the normalisation folded in.

    x: (..., C) channels-last; w: (C', C).  The batch statistics come from
    :func:`linear_moments`, so the (..., C') pre-normalisation tensor is never formed and then
    normalised: one (C x C) Gram product replaces BatchNorm's passes over the rows, which are
    memory-bound on a CPU (docs/architecture.md, "Training speed").  Same values and gradients as
    ``Conv -> BatchNorm`` up to float rounding (tests/test_model.py)."""
    a, c = bn_affine_from_moments(bn, *linear_moments(x, w))
    return nn.functional.linear(x, w * a.unsqueeze(1), c)


def grouped_moments(
    per_point: torch.Tensor, offset: torch.Tensor, nbr: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """E[y] and E[y²] per channel (float64) of the grouped ``y = per_point[nbr] + offset`` over
    every (b, s, k), and the gathered ``per_point[nbr]`` (B, S, K, C').

    per_point: (B, N, C'); offset: (B, S, C'); nbr: (B, S, K).  With Q = Σ_k per_point[nbr] and
    n_j the times point j is gathered, Σ y = Σ Q + K Σ offset and
    Σ y² = Σ_j n_j per_point_j² + 2 Σ offset·Q + K Σ offset², so the offset is never broadcast
    over K."""
    B, N, _ = per_point.shape
    K = nbr.shape[-1]
    rows = nbr.numel()
    q, gathered = grouped_sum(per_point, nbr)  # (B, S, C'), (B, S, K, C')
    flat = nbr.reshape(B, -1) + N * torch.arange(B, device=nbr.device).unsqueeze(1)
    counts = torch.bincount(flat.reshape(-1), minlength=B * N).view(B, N, 1)
    f64 = torch.float64
    s1 = q.sum((0, 1), dtype=f64) + K * offset.sum((0, 1), dtype=f64)
    s2 = (
        (per_point.square() * counts).sum((0, 1), dtype=f64)  # Σ_j n_j per_point_j²
        + 2 * (offset * q).sum((0, 1), dtype=f64)
        + K * offset.square().sum((0, 1), dtype=f64)
    )
    return s1 / rows, s2 / rows, gathered


class PointwiseMLP(nn.Sequential):
    """1x1 convolutions + BatchNorm (+ ReLU), evaluated channels-last.

    The modules are the usual ``Conv1d/Conv2d(k=1)``, ``BatchNorm1d/2d`` and ``ReLU`` (so
    checkpoints and parameter counts are those of the channels-first form), but ``forward`` takes
    (..., C) and applies each 1x1 convolution as a matrix product over the last dimension, with an
    eval-mode BatchNorm folded into it: on a CPU at batch 1 that is several times faster than
    torch's 1x1 convolutions, and a max-pool over a ball's K neighbours then reduces a non-inner
    dimension, which vectorises.  In training, a BatchNorm's batch statistics come from its
    input's moments and its normalisation is folded into the convolution as well
    (:func:`linear_bn_train`, :func:`grouped_moments`).
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (..., C_in) -> (..., C_out)
        return self._run(x, 0)

    def pool_grouped(
        self,
        xyz: torch.Tensor,
        centres: torch.Tensor,
        radius: float,
        feats: torch.Tensor | None,
        nbr: torch.Tensor,
    ) -> torch.Tensor:
        """max over K of ``forward(cat([(xyz[nbr] - centre) / radius, feats[nbr]], -1))``.

        xyz: (B, N, 3); centres: (B, S, 3); feats: (B, N, C) or None; nbr: (B, S, K) indices.
        Returns (B, S, C_out).  The first layer is linear, so it is applied once per point (and
        once per centre for the ``- centre`` term) and the result gathered, instead of once per
        (centre, neighbour) pair.  In eval mode a single Conv-BN-ReLU layer pools before its
        per-centre offset and ReLU (both monotone per channel), so no (S, K, C') tensor but the
        gathered one is ever formed; in training it does so too, with BatchNorm's batch
        statistics from :func:`grouped_moments` (:meth:`_pool_grouped_train`).
        """
        mods = list(self)
        bn = (
            mods[1]
            if len(mods) > 1 and isinstance(mods[1], nn.modules.batchnorm._BatchNorm)
            else None
        )
        w, b, folded = _linear_bn(mods[0], bn, self.training)
        train_path = self._train_path(mods)
        sign = None
        if train_path and len(mods) == 3:
            # one layer: flip the rows of channels whose BatchNorm weight is negative, so that
            # a single max over K is each channel's extreme (_pool_grouped_train)
            sign = torch.where(bn.weight.detach() < 0, -1.0, 1.0).to(w)
            w = w * sign.unsqueeze(1)
        w_xyz = w[:, :3] / radius  # (C', 3)
        per_point = nn.functional.linear(xyz, w_xyz)  # (B, N, C')
        if feats is not None:
            per_point = per_point + nn.functional.linear(feats, w[:, 3:])
        offset = -nn.functional.linear(centres, w_xyz)  # (B, S, C'): - W c / r (+ bias)
        if b is not None:
            offset = offset + b
        if train_path:
            return self._pool_grouped_train(mods, per_point, offset, nbr, sign)
        rest = 2 if folded else 1
        if (folded or bn is None) and len(mods) == rest + 1 and isinstance(mods[rest], nn.ReLU):
            # one affine layer and a ReLU (an eval-mode BatchNorm folded, here or by
            # fuse_pointwise_bn): both the offset and the ReLU are monotone per channel
            pooled = gather_points(per_point, nbr).amax(dim=2)  # (B, S, C')
            return torch.relu(pooled + offset)
        y = gather_points(per_point, nbr) + offset.unsqueeze(2)  # (B, S, K, C')
        return self._run(y, rest).amax(dim=2)

    def _train_path(self, mods: list[nn.Module]) -> bool:
        """Training, and the modules are Conv-BN-ReLU triples (what :func:`shared_mlp` builds)."""
        if not self.training or not mods or len(mods) % 3:
            return False
        return all(
            isinstance(mods[i], nn.Conv1d | nn.Conv2d)
            and mods[i].bias is None
            and (i == 0 or _widens(mods[i]))
            and _fusable(mods[i + 1])
            and isinstance(mods[i + 2], nn.ReLU)
            for i in range(0, len(mods), 3)
        )

    def _pool_grouped_train(
        self,
        mods: list[nn.Module],
        per_point: torch.Tensor,
        offset: torch.Tensor,
        nbr: torch.Tensor,
        sign: torch.Tensor | None,
    ) -> torch.Tensor:
        """:meth:`pool_grouped` in training: the same function, fewer passes over (B, S, K, C).

        Layer 1's batch statistics come from :func:`grouped_moments`, its normalisation is an
        affine ``a y + c``.  With one layer (``sign``: its weight rows were flipped where the
        BatchNorm weight is negative, so ``a > 0``), the max over K is taken before the affine
        and ReLU (both monotone) and gathered again at (B, S, C') with its gradient, so the
        grouped tensor is only read.  With more, the affine and the per-centre offset are one
        pass over the gathered tensor, the middle layers go through :func:`linear_bn_train`, and
        the last pools before its shift and ReLU."""
        mean, ex2, gathered = grouped_moments(per_point, offset, nbr)
        a, c = bn_affine_from_moments(mods[1], mean, ex2, nbr.numel(), sign)
        if sign is not None:
            with torch.no_grad():
                k = max_neighbours(gathered)[1]  # (B, S, C')
                src = torch.gather(nbr, 2, k)  # (B, S, C') the point each channel pools
            ext = torch.gather(per_point, 1, src)  # (B, S, C'), gradient to those points only
            return torch.relu(a * (ext + offset) + c)
        # layer 1 normalised, a * (per_point[nbr] + offset) + c, in one pass over (B, S, K, C')
        y = torch.relu_(torch.addcmul((a * offset + c).unsqueeze(2), gathered, a))
        last = len(mods) - 3
        for i in range(3, last, 3):
            y = torch.relu_(linear_bn_train(y, mods[i].weight.flatten(1), mods[i + 1]))
        # the last layer: rows flipped where the BatchNorm weight is negative, so that the max
        # over K comes before the affine and ReLU (the affine then scales by |weight| / std)
        bn = mods[last + 1]
        sign = torch.where(bn.weight.detach() < 0, -1.0, 1.0).to(y)
        w = mods[last].weight.flatten(1) * sign.unsqueeze(1)
        a, c = bn_affine_from_moments(bn, *linear_moments(y, w), sign)
        u = nn.functional.linear(y, w)  # (B, S, K, C'), flipped
        return torch.relu(a * pool_neighbours(u) + c)  # (B, S, C')

    def _run(self, x: torch.Tensor, start: int) -> torch.Tensor:
        mods = list(self)
        i = start
        while i < len(mods):
            m = mods[i]
            if isinstance(m, nn.Conv1d | nn.Conv2d):
                nxt = mods[i + 1] if i + 1 < len(mods) else None
                bn = nxt if isinstance(nxt, nn.modules.batchnorm._BatchNorm) else None
                # the Gram product costs C_in / C_out of the layer's: only where it widens
                if self.training and m.bias is None and _fusable(bn) and _widens(m):
                    x = linear_bn_train(x, m.weight.flatten(1), bn)
                    i += 2
                    continue
                w, b, folded = _linear_bn(m, bn, self.training)
                x = nn.functional.linear(x, w, b)
                i += 2 if folded else 1
                continue
            if isinstance(m, nn.modules.batchnorm._BatchNorm):
                x = batch_norm_last(m, x)
            else:
                x = m(x)
            i += 1
        return x


def fuse_pointwise_bn(net: nn.Module) -> nn.Module:
    """Fold every eval-mode BatchNorm of ``net``'s :class:`PointwiseMLP` s into the 1x1
    convolution before it, in place (``torch.nn.utils.fusion.fuse_conv_bn_eval``), so a decision
    does not refold them on every forward.  For inference only: the BatchNorms are gone."""
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    if net.training:
        raise ValueError("fuse_pointwise_bn: call .eval() first (training needs the BatchNorms)")
    for mlp in [m for m in net.modules() if isinstance(m, PointwiseMLP)]:
        mods, out = list(mlp), []
        i = 0
        while i < len(mods):
            m, nxt = mods[i], mods[i + 1] if i + 1 < len(mods) else None
            if isinstance(m, nn.Conv1d | nn.Conv2d) and isinstance(
                nxt, nn.modules.batchnorm._BatchNorm
            ):
                out.append(fuse_conv_bn_eval(m, nxt))
                i += 2
                continue
            out.append(m)
            i += 1
        for k in list(mlp._modules):
            del mlp._modules[k]
        for k, m in enumerate(out):
            mlp.add_module(str(k), m)
    return net


def shared_mlp(channels: list[int]) -> PointwiseMLP:
    """1x1 convolutions + BatchNorm + ReLU over a channels-last (B, S, K, C) grouped tensor."""
    layers: list[nn.Module] = []
    for c_in, c_out in zip(channels[:-1], channels[1:], strict=True):
        layers += [
            nn.Conv2d(c_in, c_out, 1, bias=False),
            nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True),
        ]
    return PointwiseMLP(*layers)


@dataclass(frozen=True)
class SAStage:
    """One set-abstraction level: ``npoint`` centroids, ball of ``radius`` with ``nsample`` points."""

    npoint: int
    radius: float
    nsample: int
    channels: tuple[int, ...]  # output widths of the shared MLP


class SetAbstraction(nn.Module):
    """FPS -> ball query -> group (relative xyz / radius, features) -> shared MLP -> max-pool."""

    def __init__(self, stage: SAStage, c_in: int) -> None:
        super().__init__()
        self.stage = stage
        self.mlp = shared_mlp([3 + c_in, *stage.channels])
        self.out_channels = stage.channels[-1]

    def forward(
        self,
        xyz: torch.Tensor,
        feats: torch.Tensor | None,
        fps: torch.Tensor | None = None,
        cache: dict | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``cache``: a dict shared by encoders that run on the same sampling plan; the ball
        query of a level (same centres, radius and K) is then computed once."""
        s = self.stage
        if fps is None:
            fps = farthest_point_sample(xyz, s.npoint)  # (B, S)
        centres = gather_points(xyz, fps)  # (B, S, 3)
        key = (id(fps), s.radius, s.nsample)
        nbr = None if cache is None else cache.get(key)
        if nbr is None:
            nbr = ball_query(xyz, centres, s.radius, s.nsample)  # (B, S, K)
            if cache is not None:
                cache[key] = nbr
        out = self.mlp.pool_grouped(xyz, centres, s.radius, feats, nbr)  # (B, S, C')
        return centres, out  # (B, S, 3), (B, S, C')


class CentroidEmbedding(nn.Module):
    """Position embedding of a token's centroid xyz: a small MLP (as in Point-BERT / Point-MAE)."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(3, width), nn.GELU(), nn.Linear(width, width))

    def forward(self, xyz: torch.Tensor) -> torch.Tensor:
        return self.net(xyz)  # (B, T, width)


def sampling_plan(xyz: torch.Tensor, stages: tuple[SAStage, ...]) -> list[torch.Tensor]:
    """FPS indices of every level, computed once: encoders with the same levels share them
    (FPS is the encoders' main cost on a CPU and identical for identical inputs)."""
    plan = []
    for st in stages:
        idx = farthest_point_sample(xyz, st.npoint)  # (B, S)
        plan.append(idx)
        xyz = gather_points(xyz, idx)  # (B, S, 3)
    return plan


def default_stages(centroids: int) -> tuple[SAStage, SAStage]:
    """Two levels: 4x``centroids`` balls of 2 cm, then ``centroids`` balls of 4 cm (scaled units)."""
    return (
        SAStage(npoint=4 * centroids, radius=0.2, nsample=16, channels=(32, 32, 64)),
        SAStage(npoint=centroids, radius=0.4, nsample=16, channels=(64, 64, 128)),
    )


class PointNet2Encoder(nn.Module):
    """PointNet++ (SSG) encoder; its last level's centroids are the tokens.

    forward(xyz (B, P, 3) centred and scaled) -> tokens (B, centroids, width).
    """

    def __init__(self, width: int, centroids: int, stages: tuple[SAStage, ...] | None = None):
        super().__init__()
        stages = stages or default_stages(centroids)
        self.sa = nn.ModuleList()
        c = 0
        for st in stages:
            self.sa.append(SetAbstraction(st, c))
            c = self.sa[-1].out_channels
        self.proj = nn.Linear(c, width)
        self.pos = CentroidEmbedding(width)
        self.stages = tuple(stages)
        self.n_tokens = stages[-1].npoint

    def forward(
        self, xyz: torch.Tensor, plan: list[torch.Tensor] | None = None, cache: dict | None = None
    ) -> torch.Tensor:
        plan = plan if plan is not None else sampling_plan(xyz, self.stages)
        feats = None
        for sa, fps in zip(self.sa, plan, strict=True):
            xyz, feats = sa(xyz, feats, fps, cache)  # (B, S, 3), (B, S, C)
        return self.proj(feats) + self.pos(xyz)  # (B, T, width)
