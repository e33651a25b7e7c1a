"""`mvp ensemble`: members' checkpoints -> one network answering as their mean, its errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torch import nn
from typer.testing import CliRunner

from pipeline.config import ModelConfig, TrainConfig
from pipeline.inference import checkpoint_payload, load_model, params_hash, predict
from pipeline.model.ensemble import Ensemble
from pipeline.model.mvpnet import build_model
from pipeline.model.traced import observation
from stages.cli import app
from tests.conftest import predict_args

# the default frame (world): every member reads the camera's orientation too
CFG = ModelConfig(width=16, layers=1, heads=2, centroids=4, mask_base_width=4)
N_POINTS, MASK = 32, 32


def _member(d, name: str, seed: int, cfg: ModelConfig = CFG, n_points: int = N_POINTS):
    torch.manual_seed(seed)
    net = build_model(cfg).eval()
    # a random head, so members answer apart (a fresh head starts every member at Δt = 0)
    with torch.no_grad():
        for p in net.head.parameters():
            p.normal_(0.0, 0.3)
    phash = params_hash(cfg, TrainConfig(seed=seed))
    torch.save(checkpoint_payload(net, cfg, n_points, MASK, phash), d / name)
    return d / name


def _run(*args):
    return CliRunner().invoke(app, ["ensemble", *map(str, args)])


@pytest.fixture(scope="module")
def members(tmp_path_factory):
    d = tmp_path_factory.mktemp("ens")
    return d, [_member(d, f"m{s}.pt", s) for s in (0, 1, 2)]


def _inputs(seed: int):
    m, p, q, _ = observation(MASK, N_POINTS, seed)
    return m[0, 0].numpy() > 0.5, p[0].numpy(), q[0].numpy()


def test_ensemble_answers_as_the_members_mean(members):
    d, (a, b, _) = members
    res = _run("--member", a, "--member", b, "--out", d / "ab.pt")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["members"] == [str(a), str(b)]
    ens = load_model(d / "ab.pt")  # traced, as the evaluation loads it
    assert ens.decision is not None and isinstance(ens.net, Ensemble)
    assert len(ens.net.members) == 2 and ens.params_hash == out["params_hash"]
    ma, mb = load_model(a, trace=False), load_model(b, trace=False)
    for seed in (3, 4):
        x = _inputs(seed)
        (ta, qa), (tb, qb), (te, qe) = predict(ma, *x), predict(mb, *x), predict(ens, *x)
        assert np.abs(ta - tb).max() > 1e-3  # the members disagree: the mean is not either
        np.testing.assert_allclose(te, (ta + tb) / 2, atol=1e-6)
        qb = qb if qa @ qb >= 0 else -qb
        want = (qa + qb) / np.linalg.norm(qa + qb)
        np.testing.assert_allclose(qe, want if want[0] >= 0 else -want, atol=1e-5)


def test_quaternions_average_on_one_hemisphere():
    class Fixed(nn.Module):
        def __init__(self, dt, dq):
            super().__init__()
            self.cfg = CFG
            self.out = torch.tensor([dt], dtype=torch.float32), torch.from_numpy(np.array([dq]))

        def forward(self, *_):
            return self.out

    q = np.array([0.9, 0.1, -0.3, 0.2])
    q /= np.linalg.norm(q)
    ens = Ensemble([Fixed([0.1, 0, 0], q), Fixed([0.3, 0, 0], -q)]).eval()  # one rotation, twice
    dt, dq = ens(None, None)
    np.testing.assert_allclose(dt[0].numpy(), [0.2, 0, 0], atol=1e-7)
    np.testing.assert_allclose(dq[0].numpy(), q, atol=1e-6)  # not the zero a plain mean gives


def test_an_ensemble_member_joins_with_its_members(members):
    d, (a, b, c) = members
    assert _run("--member", a, "--member", b, "--out", d / "ab2.pt").exit_code == 0
    res = _run("--member", d / "ab2.pt", "--member", c, "--out", d / "abc.pt")
    assert res.exit_code == 0, res.output
    ens = load_model(d / "abc.pt", CFG, trace=False)
    assert len(ens.net.members) == 3
    x = _inputs(5)
    want = np.mean([predict(load_model(p, trace=False), *x)[0] for p in (a, b, c)], axis=0)
    np.testing.assert_allclose(predict(ens, *x)[0], want, atol=1e-6)


def test_predict_runs_an_ensemble(members, tmp_path):
    d, (a, b, _) = members
    assert _run("--member", a, "--member", b, "--out", tmp_path / "e.pt").exit_code == 0
    res = CliRunner().invoke(app, predict_args(tmp_path, tmp_path / "e.pt"))
    assert res.exit_code == 0, res.output
    assert len(json.loads(res.stdout.strip().splitlines()[-1])["target_pose"]) == 7


@pytest.mark.parametrize(
    "case, message",
    [
        ("one", "at least two member checkpoints"),
        ("same", "same params as"),
        ("config", "model_config"),
        ("points", "n_points 64 differs"),
        ("foreign", "not an MVPNet checkpoint"),
    ],
)
def test_bad_members_are_one_error_line_and_no_output(members, tmp_path, case, message):
    d, (a, b, _) = members
    other = {
        "one": [],
        "same": [a],
        "config": [_member(tmp_path, "o.pt", 7, CFG.model_copy(update={"heads": 4}))],
        "points": [_member(tmp_path, "p.pt", 8, n_points=64)],
        "foreign": [tmp_path / "x.pt"],
    }[case]
    torch.save({"weights": torch.zeros(2)}, tmp_path / "x.pt")
    args = ["--member", a]
    for p in other:
        args += ["--member", p]
    res = _run(*args, "--out", tmp_path / "e.pt")
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], lines
    assert not (tmp_path / "e.pt").exists()
    assert not list(tmp_path.glob("e.pt*"))  # no temporary left either
