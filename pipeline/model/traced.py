"""MVPNet's batch-1 decision as one frozen TorchScript graph (``torch.jit.trace`` + ``freeze``).

At batch 1 on a CPU a forward is about 1600 small aten ops, and the Python around them (module
calls, the encoders' bookkeeping) is a large part of a decision's time (docs/architecture.md,
"Decision time").  A trace replays the same ops from C++, with the inference copy's weights
frozen in as constants: the same function, without the Python.

FPS and the ball query are index computations in numba kernels that a trace cannot
see into: a plain trace would freeze the example's indices into the graph and give every later
cloud the example's neighbourhoods.  Here they are torch custom ops
(``torch.library.custom_op``: ``mvp::farthest_point_sample``, ``mvp::ball_query``, which call
:mod:`pipeline.model.pointnet2`'s own functions), and while tracing, the model modules'
references to those functions are swapped for the ops, so the graph calls them on every input.
Every trace is checked against the eager network on clouds other than the example
(:func:`trace_decision`); a mismatch raises :class:`TraceMismatch`, and
:func:`pipeline.inference.load_model` then keeps the eager network: a slower decision, never a
different one.

TorchScript is deprecated in favour of ``torch.compile`` and ``torch.export``.  On the locked
torch it works, and it is the one that pays here: ``torch.compile`` took 72 s to compile this
network and was slower at batch 1 (9.8 against 6.3 ms), and ``torch.export`` refuses the mask
encoder's cached position embedding.  Where a later torch drops it, ``load_model`` falls back
to eager with a warning.
"""

from __future__ import annotations

import contextlib
import sys
import warnings
from collections.abc import Iterator

import numpy as np
import torch
from torch import nn

from pipeline.model import pointnet2

#: the eager index functions the ops wrap (captured before any swap)
_FPS = pointnet2.farthest_point_sample
_BALL_QUERY = pointnet2.ball_query

#: a traced decision must agree with the eager network this closely on every check input
#: (float32 outputs in metres and quaternion components; freezing may reorder a sum)
ATOL = 1e-5
RTOL = 1e-4
CHECKS = 3  # check inputs besides the example


@torch.library.custom_op("mvp::farthest_point_sample", mutates_args=())
def _fps_op(xyz: torch.Tensor, n: int) -> torch.Tensor:
    return _FPS(xyz, n)


@_fps_op.register_fake
def _(xyz: torch.Tensor, n: int) -> torch.Tensor:
    return xyz.new_empty((xyz.shape[0], n), dtype=torch.long)


@torch.library.custom_op("mvp::ball_query", mutates_args=())
def _ball_query_op(xyz: torch.Tensor, centres: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    return _BALL_QUERY(xyz, centres, radius, k)


@_ball_query_op.register_fake
def _(xyz: torch.Tensor, centres: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    return xyz.new_empty((xyz.shape[0], centres.shape[1], k), dtype=torch.long)


def _fps_traced(xyz: torch.Tensor, n: int) -> torch.Tensor:
    return torch.ops.mvp.farthest_point_sample(xyz, int(n))


def _ball_query_traced(xyz: torch.Tensor, centres: torch.Tensor, radius: float, k: int):
    return torch.ops.mvp.ball_query(xyz, centres, float(radius), int(k))


@contextlib.contextmanager
def index_ops_traceable() -> Iterator[None]:
    """While inside, every ``pipeline.model.*`` module's name for the eager FPS or ball query
    (``from pipeline.model.pointnet2 import ball_query`` included) is the custom op's wrapper."""
    changed: list[tuple[object, str, object]] = []
    here = sys.modules[__name__]
    for name, mod in list(sys.modules.items()):
        if mod is None or mod is here or not name.startswith("pipeline.model"):
            continue
        for attr, val in list(vars(mod).items()):
            if val is _FPS or val is _BALL_QUERY:
                setattr(mod, attr, _fps_traced if val is _FPS else _ball_query_traced)
                changed.append((mod, attr, val))
    try:
        yield
    finally:
        for mod, attr, val in changed:
            setattr(mod, attr, val)


class TraceMismatch(RuntimeError):
    """A traced decision disagreed with the eager network (it would have given other answers)."""


class _Tensors(nn.Module):
    """``net(mask, points, cam_q, obj_rel)`` taking only the inputs its config reads (a trace's
    inputs are tensors, never None)."""

    def __init__(self, net: nn.Module, use_q: bool, use_rel: bool) -> None:
        super().__init__()
        self.net, self.use_q, self.use_rel = net, use_q, use_rel

    def forward(self, mask: torch.Tensor, points: torch.Tensor, *rest: torch.Tensor):
        it = iter(rest)
        q = next(it) if self.use_q else None
        rel = next(it) if self.use_rel else None
        return self.net(mask, points, q, rel)


class TracedDecision:
    """Callable as the network, ``(mask (1, 1, M, M), points (1, P, 3), cam_q (1, 4) | None,
    obj_rel (1, 9) | None) -> (dt (1, 3), dq (1, 4))``, for these shapes only."""

    def __init__(self, module: torch.jit.ScriptModule, use_q: bool, use_rel: bool) -> None:
        self.module, self.use_q, self.use_rel = module, use_q, use_rel

    def __call__(self, mask, points, cam_q=None, obj_rel=None):
        args = [mask, points]
        if self.use_q:
            args.append(cam_q)
        if self.use_rel:
            args.append(obj_rel)
        return self.module(*args)


def observation(mask_size: int, n_points: int, seed: int) -> tuple[torch.Tensor, ...]:
    """A synthetic batch-1 input of the decision's shapes: a rectangular mask, an ellipsoidal
    object-sized cloud about 0.45 m before the camera, a random camera orientation (w >= 0) and
    a random object pose relative to it (9 numbers); ``seed`` moves all of them."""
    rng = np.random.default_rng(seed)
    m = np.zeros((mask_size, mask_size), dtype=np.float32)
    h, w = rng.integers(mask_size // 6, mask_size // 2, size=2)
    y, x = rng.integers(0, mask_size - h), rng.integers(0, mask_size - w)
    m[y : y + h, x : x + w] = 1.0
    half = rng.uniform(0.015, 0.05, size=3)
    pts = rng.normal(size=(n_points, 3)) * half + [*rng.uniform(-0.05, 0.05, 2), 0.45]
    q = rng.normal(size=4)
    q = q / np.linalg.norm(q) * np.sign(q[0] or 1.0)
    rel = rng.uniform(-1.0, 1.0, size=9)
    return (
        torch.from_numpy(m)[None, None],
        torch.from_numpy(pts.astype(np.float32))[None],
        torch.from_numpy(q.astype(np.float32))[None],
        torch.from_numpy(rel.astype(np.float32))[None],
    )


@torch.no_grad()
def trace_decision(
    net: nn.Module, mask_size: int, n_points: int, use_q: bool, use_rel: bool
) -> TracedDecision:
    """``net`` (an eval-mode inference copy) traced and frozen for batch-1 decisions of these
    shapes, then checked against ``net`` on :data:`CHECKS` other synthetic inputs (which also
    warm the graph executor up, so the first decision is not its profiling run).

    Raises :class:`TraceMismatch` if any output differs beyond ``ATOL``/``RTOL``."""
    if net.training:
        raise ValueError("trace_decision: call .eval() first")
    wrapped = _Tensors(net, use_q, use_rel).eval()

    def inputs(seed: int) -> tuple[torch.Tensor, ...]:
        mask, points, q, rel = observation(mask_size, n_points, seed)
        return (mask, points) + ((q,) if use_q else ()) + ((rel,) if use_rel else ())

    example = inputs(0)
    with warnings.catch_warnings(), index_ops_traceable():
        # TorchScript's deprecation notice, and TracerWarnings for shape-only Python values
        # (the checks below catch any value a trace would wrongly hold constant)
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        frozen = torch.jit.freeze(torch.jit.trace(wrapped, example, check_trace=False))
    off: list[float] = []  # max |difference| of each output that is not close (NaN included)
    for seed in range(1, CHECKS + 1):
        x = inputs(seed)
        want, got = wrapped(*x), frozen(*x)
        for a, b in zip(want, got, strict=True):
            if not torch.allclose(a, b, atol=ATOL, rtol=RTOL):
                off.append(float((a - b).abs().max()))
    if off:
        worst = max(off, key=lambda d: (d != d, d))  # a NaN is the worst
        raise TraceMismatch(
            f"the traced decision differs from the eager network by up to {worst:.3g} on "
            "synthetic inputs; a model module may compute an index outside "
            "pipeline.model.pointnet2's farthest_point_sample / ball_query"
        )
    frozen(*example)  # one more optimised run, as a warm-up
    return TracedDecision(frozen, use_q, use_rel)
