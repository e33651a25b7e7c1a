"""The traced batch-1 decision (pipeline/model/traced.py) is the eager network's function."""

from __future__ import annotations

import contextlib
import warnings

import numpy as np
import pytest
import torch

import pipeline.model.traced as traced
from pipeline.config import ModelConfig
from pipeline.inference import checkpoint_payload, load_model, predict
from pipeline.model import pointnet2, pointnext
from pipeline.model.mvpnet import build_model
from pipeline.model.registry import POINT_ENCODER_SETS
from pipeline.model.traced import TraceMismatch, observation, trace_decision

TINY = ModelConfig(width=16, layers=1, heads=2, centroids=4, mask_base_width=4)
N_POINTS, MASK = 64, 32

VARIANTS = [
    {},
    {"input_frame": "camera"},
    {"input_frame": "gravity"},
    {"fusion": "mlp"},
    {"modalities": "points"},
    {"modalities": "mask"},
    {"modalities": "mask", "input_frame": "camera"},
    {"privileged_pose": True},
    *({"point_encoders": k} for k in POINT_ENCODER_SETS if k != TINY.point_encoders),
]


def inference_net(cfg: ModelConfig, seed: int = 0):
    torch.manual_seed(seed)
    net = build_model(cfg)
    # BatchNorm statistics away from (0, 1), as after training, so folding them is exercised
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
    return net.eval().for_inference()


def call_args(cfg: ModelConfig, seed: int):
    mask, points, q, rel = observation(MASK, N_POINTS, seed)
    return mask, points, q if cfg.needs_pose else None, rel if cfg.privileged_pose else None


@pytest.mark.parametrize(
    "update", VARIANTS, ids=lambda u: ",".join(f"{k}={v}" for k, v in u.items()) or "default"
)
def test_traced_decision_equals_the_eager_network_on_new_inputs(update):
    cfg = TINY.model_copy(update=update)
    net = inference_net(cfg)
    dec = trace_decision(net, MASK, N_POINTS, cfg.needs_pose, cfg.privileged_pose)
    with torch.no_grad():
        for seed in (11, 12, 13):  # none of them the trace's example or its checks
            args = call_args(cfg, seed)
            for want, got in zip(net(*args), dec(*args), strict=True):
                torch.testing.assert_close(got, want, atol=1e-6, rtol=1e-5)


def test_the_traced_index_ops_run_on_every_input():
    """A graph with the example's FPS and ball-query indices frozen in would give another
    cloud's answer from the example's neighbourhoods: the ops must appear in the graph."""
    net = inference_net(TINY)
    dec = trace_decision(net, MASK, N_POINTS, TINY.needs_pose, False)
    graph = str(dec.module.graph)
    assert "mvp::farthest_point_sample" in graph and "mvp::ball_query" in graph
    # and the swap is undone: eager code calls the numpy/numba functions again
    assert pointnet2.ball_query is traced._BALL_QUERY and pointnext.ball_query is traced._BALL_QUERY
    assert pointnet2.farthest_point_sample is traced._FPS


def test_a_trace_that_freezes_indices_is_caught(monkeypatch):
    """An index computed through numpy outside the swapped ops (as a new encoder might) is a
    constant of the trace: the checks must refuse it."""

    def via_numpy(fn):  # correct eagerly; hidden from the tracer, which sees only its result
        def f(*args):
            state = torch._C._get_tracing_state()
            torch._C._set_tracing_state(None)
            try:
                return fn(*[a.detach().clone() if torch.is_tensor(a) else a for a in args])
            finally:
                torch._C._set_tracing_state(state)

        return f

    monkeypatch.setattr(traced, "index_ops_traceable", contextlib.nullcontext)
    monkeypatch.setattr(pointnet2, "farthest_point_sample", via_numpy(traced._FPS))
    for mod in (pointnet2, pointnext):
        monkeypatch.setattr(mod, "ball_query", via_numpy(traced._BALL_QUERY))
    net = inference_net(TINY)
    with pytest.raises(TraceMismatch, match="differs from the eager network"):
        trace_decision(net, MASK, N_POINTS, TINY.needs_pose, False)


def test_load_model_traces_and_predict_gives_the_eager_answer(tmp_path):
    cfg = TINY
    net = build_model(cfg)
    torch.save(checkpoint_payload(net, cfg, N_POINTS, MASK, "h"), tmp_path / "m.pt")
    fast, slow = load_model(tmp_path / "m.pt"), load_model(tmp_path / "m.pt", trace=False)
    assert fast.decision is not None and slow.decision is None
    for seed in range(3):
        mask, points, q, _ = observation(MASK, N_POINTS, 20 + seed)
        args = (mask[0, 0].numpy().astype(np.uint8), points[0].numpy(), q[0].numpy())
        (dt_a, dq_a), (dt_b, dq_b) = predict(fast, *args), predict(slow, *args)
        np.testing.assert_allclose(dt_a, dt_b, atol=1e-6)
        np.testing.assert_allclose(dq_a, dq_b, atol=1e-6)


def test_load_model_falls_back_to_eager_with_a_warning(tmp_path, monkeypatch):
    def refuse(*a, **k):
        raise TraceMismatch("the traced decision differs (test)")

    monkeypatch.setattr(traced, "trace_decision", refuse)
    torch.save(checkpoint_payload(build_model(TINY), TINY, N_POINTS, MASK, "h"), tmp_path / "m.pt")
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        model = load_model(tmp_path / "m.pt")
    assert model.decision is None
    assert any("decisions run the eager network" in str(w.message) for w in seen)
    mask, points, q, _ = observation(MASK, N_POINTS, 5)
    dt, dq = predict(model, mask[0, 0].numpy(), points[0].numpy(), q[0].numpy())
    assert np.isfinite(dt).all() and abs(np.linalg.norm(dq) - 1) < 1e-6


def test_a_trace_giving_nan_is_caught(monkeypatch):
    """NaN is never close to the eager answer (nor larger than any difference): refused too."""

    def nan_graph(module):
        return lambda *args: tuple(torch.full_like(t, float("nan")) for t in module(*args))

    monkeypatch.setattr(torch.jit, "freeze", nan_graph)
    with pytest.raises(TraceMismatch, match="by up to nan"):
        trace_decision(inference_net(TINY), MASK, N_POINTS, TINY.needs_pose, False)
