"""Training: it learns, it is deterministic, its checkpoint round-trips, the stage wires it."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import yaml
from typer.testing import CliRunner

from pipeline.config import ModelConfig, TrainConfig
from pipeline.dataset.loader import SamplesDataset, make_loader
from pipeline.errors import MvpError
from pipeline.inference import load_model, params_hash, predict
from pipeline.model.loss import mvp_loss
from pipeline.model.mvpnet import build_model
from pipeline.training import (
    make_optimizer,
    mean_quaternion,
    model_inputs,
    reference_predictions,
    train,
)
from tests.samples_fixture import write_synthetic_samples

TINY_MODEL = ModelConfig(width=16, layers=1, heads=2, centroids=4, mask_base_width=4)
TINY_TRAIN = TrainConfig(epochs=2, batch_size=8, lr=2e-3, shuffle_buffer=16, step_size=1)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_synthetic_samples(
        tmp_path_factory.mktemp("s") / "samples.zarr",
        24,
        8,
        n_points=32,
        mask_size=32,
        shard_size=8,
    )


def _run(store, out, seed=0, cfg_model=TINY_MODEL, cfg_train=TINY_TRAIN):
    return train(store, cfg_model, cfg_train, seed, out / "m.pt", out / "train.json", out / "live")


def test_a_few_steps_reduce_the_loss(store):
    torch.manual_seed(0)
    net = build_model(TINY_MODEL).train()
    opt = make_optimizer(net, TINY_TRAIN.model_copy(update={"lr": 3e-3}))
    b = next(iter(make_loader(SamplesDataset(store, "train", shuffle=False), 16)))

    def step() -> float:
        dt, dq = net(*model_inputs(net, b))
        loss, _ = mvp_loss(dt, dq, b["delta_t"], b["delta_q"], 1.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
        return float(loss.detach())

    losses = [step() for _ in range(25)]
    assert losses[-1] < 0.5 * losses[0]


def test_backbone_gets_its_own_learning_rate():
    net = build_model(TINY_MODEL)
    opt = make_optimizer(net, TINY_TRAIN.model_copy(update={"backbone_lr": 1e-5}))
    lrs = sorted(g["lr"] for g in opt.param_groups)
    assert lrs == [1e-5, TINY_TRAIN.lr]
    n = sum(p.numel() for g in opt.param_groups for p in g["params"])
    assert n == sum(p.numel() for p in net.parameters())
    assert opt.param_groups[1]["params"] == net.backbone_parameters()


def test_train_writes_checkpoint_metrics_and_plots(store, tmp_path):
    m = _run(store, tmp_path)
    saved = json.loads((tmp_path / "train.json").read_text())
    assert saved == json.loads(json.dumps(m))
    for name in ("mean_delta", "centroid_offset"):
        assert set(saved["reference"][name]) == {"trans_err_cm", "rot_err_deg"}
    assert {"loss", "trans_err_cm", "rot_err_deg"} <= set(saved["test"])
    assert (tmp_path / "live" / "plots" / "metrics" / "test" / "trans_err_cm.tsv").is_file()
    rows = (tmp_path / "live" / "plots" / "metrics" / "train" / "loss.tsv").read_text().splitlines()
    assert len(rows) == 1 + TINY_TRAIN.epochs
    assert not list(tmp_path.glob(".*tmp*"))

    model = load_model(tmp_path / "m.pt", TINY_MODEL)
    assert (model.n_points, model.mask_size) == (32, 32)
    assert model.params_hash == params_hash(TINY_MODEL, TINY_TRAIN) == saved["params_hash"]
    ds = SamplesDataset(store, "test", shuffle=False)
    b = next(iter(make_loader(ds, 1)))
    dt, dq = predict(model, b["mask"][0, 0].numpy(), b["points"][0].numpy(), b["cam_q"][0].numpy())
    with torch.no_grad():
        ref_t, ref_q = model.net(b["mask"], b["points"], b["cam_q"])
    assert np.allclose(dt, ref_t[0].numpy(), atol=1e-6)
    assert np.isclose(abs(np.dot(dq, ref_q[0].numpy())), 1.0, atol=1e-6)

    other = TINY_MODEL.model_copy(update={"width": 32})
    with pytest.raises(MvpError, match=r"model\.width: checkpoint 16, params 32"):
        load_model(tmp_path / "m.pt", other)
    with pytest.raises(MvpError, match="no checkpoint"):
        load_model(tmp_path / "none.pt", None)


@pytest.mark.parametrize("frame", ["gravity", "world"])
def test_a_pose_frame_model_trains_and_predicts_with_the_stored_pose(store, tmp_path, frame):
    cfg = TINY_MODEL.model_copy(update={"input_frame": frame})
    m = _run(store, tmp_path, cfg_model=cfg)
    assert np.isfinite(m["test"]["trans_err_cm"])
    model = load_model(tmp_path / "m.pt", cfg)
    b = next(iter(make_loader(SamplesDataset(store, "test", shuffle=False), 1)))
    dt, _ = predict(model, b["mask"][0, 0].numpy(), b["points"][0].numpy(), b["cam_q"][0].numpy())
    with torch.no_grad():
        ref_t, _ = model.net(b["mask"], b["points"], b["cam_q"])
    assert np.allclose(dt, ref_t[0].numpy(), atol=1e-6)
    with pytest.raises(MvpError, match="needs the camera's pose"):
        predict(model, b["mask"][0, 0].numpy(), b["points"][0].numpy())


def test_same_seed_same_weights_other_seed_other_weights(store, tmp_path):
    _run(store, tmp_path / "a", seed=5)
    _run(store, tmp_path / "b", seed=5)
    _run(store, tmp_path / "c", seed=6)
    sa, sb, sc = (torch.load(tmp_path / d / "m.pt", weights_only=True)["state_dict"] for d in "abc")
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)
    assert (tmp_path / "a" / "train.json").read_text() == (
        tmp_path / "b" / "train.json"
    ).read_text()


def test_reference_predictors(store):
    refs = reference_predictions(store)
    for dt, dq in refs.values():
        assert dt.shape == (8, 3) and dq.shape == (8, 4)
        assert np.allclose(np.linalg.norm(dq, axis=1), 1.0)
    q = np.array([[1.0, 0, 0, 0], [-0.99, 0.1, 0, 0], [0.99, 0.1, 0, 0]])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    assert np.allclose(mean_quaternion(q), [1, 0, 0, 0], atol=1e-2)


def test_train_stage_command(store, tmp_path):
    from stages.cli import app

    params = tmp_path / "params.yaml"
    params.write_text(
        yaml.safe_dump(
            {"model": TINY_MODEL.model_dump(), "train": {**TINY_TRAIN.model_dump(), "epochs": 1}}
        )
    )
    out = tmp_path / "out"
    args = ["train", "--samples", str(store), "--model-out", str(out / "m.pt"), "--metrics"]
    args += [str(out / "t.json"), "--live-dir", str(out / "live"), "--params", str(params)]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout.strip().splitlines()[-1])["test"]["trans_err_cm"] > 0
    assert (out / "m.pt").is_file()
    res = CliRunner().invoke(app, [*args[:2], str(tmp_path / "missing.zarr"), *args[3:]])
    assert res.exit_code == 2 and "no samples store" in res.output


def test_train_seed_retrains_on_the_same_samples(store, tmp_path):
    """``train.seed`` replaces the global seed in training only: set, it gives the weights of a
    run under that global seed; null, those of the global seed."""
    from stages.cli import app

    def run(name: str, seed: int, train_seed: int | None) -> dict:
        params = tmp_path / f"{name}.yaml"
        cfg_train = {**TINY_TRAIN.model_dump(), "epochs": 1, "seed": train_seed}
        params.write_text(
            yaml.safe_dump({"seed": seed, "model": TINY_MODEL.model_dump(), "train": cfg_train})
        )
        out = tmp_path / name
        args = ["train", "--samples", str(store), "--model-out", str(out / "m.pt"), "--metrics"]
        args += [str(out / "t.json"), "--live-dir", str(out / "live"), "--params", str(params)]
        res = CliRunner().invoke(app, args)
        assert res.exit_code == 0, res.output
        return torch.load(out / "m.pt", weights_only=True)["state_dict"]

    base, retrain, same = run("g0", 0, None), run("t7", 0, 7), run("g7", 7, None)
    assert all(torch.equal(retrain[k], same[k]) for k in retrain)
    assert not all(torch.equal(base[k], retrain[k]) for k in base)
    assert all(torch.equal(base[k], v) for k, v in run("t0", 3, 0).items())


def test_holdout_objects_are_never_trained_on_and_scored_each_epoch(store, tmp_path, monkeypatch):
    """``train.holdout_objects``: the held-out objects' rows leave both splits; no training
    batch holds one; their train-split rows are scored each epoch (``holdout/``) and at the end,
    beside the references' errors on them."""
    import pipeline.training as training
    from pipeline.dataset.loader import read_arrays

    seen: list[int] = []
    real = training.train_epoch

    def spy(net, loader, *args, **kw):
        seen.extend(int(i) for b in loader for i in b["index"])
        return real(net, loader, *args, **kw)

    monkeypatch.setattr(training, "train_epoch", spy)
    cfg = TINY_TRAIN.model_copy(update={"holdout_objects": 1})
    m = _run(store, tmp_path, cfg_train=cfg)
    held = training.holdout_objects(store, 1, 0)
    obj_tr = read_arrays(store, "train", ("object_index",))["object_index"]
    obj_te = read_arrays(store, "test", ("object_index",))["object_index"]
    held_rows = set(np.flatnonzero(np.isin(obj_tr, held)).tolist())
    assert held_rows and not held_rows & set(seen)
    assert sorted(set(seen)) == sorted(set(range(len(obj_tr))) - held_rows)
    assert m["n_train"] == len(obj_tr) - len(held_rows) and m["n_holdout"] == len(held_rows)
    assert m["n_test"] == int((~np.isin(obj_te, held)).sum())
    assert m["holdout_objects"] == [f"box{i}" for i in held]
    assert {"trans_err_cm", "rot_err_deg", "loss"} <= set(m["holdout"])
    assert set(m["reference_holdout"]) == set(m["reference"])
    rows = (tmp_path / "live" / "plots" / "metrics" / "holdout" / "trans_err_cm.tsv").read_text()
    assert len(rows.splitlines()) == 1 + cfg.epochs
    assert m["params_hash"] != params_hash(TINY_MODEL, TINY_TRAIN)
    with pytest.raises(MvpError, match="train.holdout_objects: 4, but .* holds 4 objects"):
        _run(store, tmp_path / "all", cfg_train=cfg.model_copy(update={"holdout_objects": 4}))


def test_no_holdout_keeps_the_committed_checkpoints_hash():
    """A zero ``train.holdout_objects`` is left out of the params hash, so the default's
    checkpoint (``metrics/train.json``, committed) keeps the hash it was trained under."""
    from pathlib import Path

    from pipeline.config import load_params

    root = Path(__file__).resolve().parents[1]
    params = load_params(root / "params.yaml")
    committed = json.loads((root / "metrics" / "train.json").read_text())["params_hash"]
    assert params.train.holdout_objects == 0
    assert params_hash(params.model, params.train) == committed
    one = params.train.model_copy(update={"holdout_objects": 1})
    assert params_hash(params.model, one) != committed


def test_a_last_batch_of_one_sample_is_left_out_not_fatal(tmp_path):
    """17 training samples at batch 8 leave a last batch of one, on which BatchNorm has no
    statistics: the epoch skips it instead of stopping with torch's error."""
    small = write_synthetic_samples(tmp_path / "s.zarr", 17, 4, n_points=32, mask_size=32)
    cfg = TINY_TRAIN.model_copy(update={"epochs": 1})
    m = _run(small, tmp_path / "run", cfg_train=cfg)
    assert m["n_train"] == 17 and np.isfinite(m["train"]["trans_err_cm"])
