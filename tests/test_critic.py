"""``model.critic`` (docs/critic.md): a head that scores candidate views, trained on each
sample's candidates scored in its own scene (``samples.scene_scores``), and the evaluation's
``critic`` relook that picks the best of ``evaluate.critic_views`` by it."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import zarr

from pipeline.config import ComputeConfig, ConfigError, ModelConfig, TrainConfig, load_params
from pipeline.dataset.loader import SamplesDataset
from pipeline.dataset.samples import generate_samples, scene_best
from pipeline.errors import MvpError
from pipeline.geometry import quat_to_matrix
from pipeline.inference import params_hash, stored_model_config
from pipeline.model.loss import critic_loss
from pipeline.model.mvpnet import build_model
from pipeline.sim.catalog import build_catalog
from pipeline.training import critic_metrics
from tests.conftest import front_view

FRONT = [0.05, -0.42, 0.12]  # an admissible Eq. 1 optimum (object frame) for every object


def height_quality(view, rng, cfg):
    """Prefers high cameras, so each sample's best candidate is known (the highest)."""
    z = float(view.cam_pose[2]) - float(view.attrs["table_z"])
    return np.full(cfg.repeats, float(np.clip(z, 0.0, 1.0)))


def _inputs(b=3, k=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    mask = (torch.rand(b, 1, 32, 32, generator=g) > 0.5).float()
    points = torch.randn(b, 64, 3, generator=g) * 0.03 + torch.tensor([0.0, 0.0, 0.45])
    q = torch.nn.functional.normalize(torch.randn(b, 4, generator=g), dim=-1)
    views = torch.randn(b, k, 3, generator=g) * 0.2
    return mask, points, q, views


def _small(**kw) -> ModelConfig:
    return ModelConfig(width=32, heads=4, centroids=8, mask_base_width=4, **kw)


def test_a_model_without_the_critic_is_the_model_before_it():
    """The critic head is built last: the same seed gives the other weights bit for bit, and
    the regression outputs do not depend on whether the head exists."""
    torch.manual_seed(0)
    plain = build_model(_small()).eval()
    torch.manual_seed(0)
    critic = build_model(_small(critic=True)).eval()
    assert plain.critic_head is None and critic.critic_head is not None
    sd = critic.state_dict()
    for k, v in plain.state_dict().items():
        assert torch.equal(v, sd[k]), k
    assert not any(k.startswith("critic_head") for k in plain.state_dict())
    mask, points, q, views = _inputs()
    with torch.no_grad():
        dt0, dq0 = plain(mask, points, q)
        dt1, dq1, s = critic.forward_critic(mask, points, q, None, views)
    assert torch.equal(dt0, dt1) and torch.equal(dq0, dq1)
    assert s.shape == (3, 5)
    with pytest.raises(ValueError, match="no critic"):
        plain.forward_critic(mask, points, q, None, views)


def test_critic_scores_follow_their_views():
    """Each score depends on its own candidate only: permuting the views permutes the scores,
    and the scores see the views in the input frame (rotating the camera changes them)."""
    torch.manual_seed(1)
    net = build_model(_small(critic=True)).eval()
    mask, points, q, views = _inputs(k=6)
    perm = torch.tensor([5, 0, 3, 1, 4, 2])
    with torch.no_grad():
        _, _, s = net.forward_critic(mask, points, q, None, views)
        _, _, sp = net.forward_critic(mask, points, q, None, views[:, perm])
        _, _, s_other = net.forward_critic(mask, points, q.flip(0), None, views)
    torch.testing.assert_close(sp, s[:, perm])
    assert not torch.allclose(s, s_other)


def test_critic_loss_is_relative_and_normalised():
    s = torch.tensor([[0.1, 0.4, 0.2], [0.5, 0.3, 0.9]])
    scale2 = float(s.var(dim=1, unbiased=False).mean())
    assert float(critic_loss(s + torch.tensor([[2.0], [-1.0]]), s, scale2)) == pytest.approx(0)
    assert float(critic_loss(torch.zeros_like(s), s, scale2)) == pytest.approx(1.0)
    assert float(critic_loss(-s, s, scale2)) == pytest.approx(4.0)


def test_critic_metrics_by_hand():
    s = np.array([[0.1, 0.5, 0.3], [0.2, 0.1, 0.6]])
    s_hat = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # right, then wrong
    views = np.zeros((2, 3, 3))
    views[:, :, 0] = [0.0, 1.0, 2.0]
    label = np.array([[1.9, 0.0, 0.0], [0.1, 0.0, 0.0]])  # nearest: view 2, then view 0
    m = critic_metrics(s_hat, s, views, label, 1.0)
    assert m["critic_top1"] == 0.5
    assert m["critic_regret"] == pytest.approx((0.0 + 0.4) / 2)
    assert m["random_regret"] == pytest.approx((0.5 - 0.3 + 0.6 - 0.3) / 2)
    assert m["label_regret"] == pytest.approx((0.2 + 0.4) / 2)


def test_scene_best_is_the_first_positive_maximum():
    cams = np.arange(12, dtype=float).reshape(4, 3)
    np.testing.assert_array_equal(scene_best(cams, np.array([0.1, 0.3, 0.3, 0.2])), cams[1])
    assert scene_best(cams, np.zeros(4)) is None


def test_critic_config_is_checked_and_kept_out_of_old_hashes(params_file):
    with pytest.raises(ConfigError, match="model.critic"):
        load_params(params_file(model__critic=True, model__modalities="mask"))
    cfg = ModelConfig()
    assert "critic" not in stored_model_config(cfg)
    assert stored_model_config(ModelConfig(critic=True))["critic"] is True
    # a model without the head never reads train.critic_weight: it stays out of the hash
    assert params_hash(cfg, TrainConfig()) == params_hash(cfg, TrainConfig(critic_weight=3.0))
    crit = ModelConfig(critic=True)
    assert params_hash(crit, TrainConfig()) != params_hash(crit, TrainConfig(critic_weight=3.0))


def _generate(params, tmp_path, name):
    optima = {
        o.object_id: {"position": FRONT, "status": "ok"} for o in build_catalog(params.objects)
    }
    out = tmp_path / f"{name}.zarr"
    generate_samples(
        params, optima, out, tmp_path / f"{name}.json", ComputeConfig(scheduler="synchronous")
    )
    return out


def test_scene_scores_are_stored_beside_unchanged_samples(tmp_path, params_file):
    """samples.scene_scores adds each sample's candidates and scores and moves no other array;
    with samples.label: scene, the label is the stored candidate that scores best; a store
    without them is refused, by name, for a critic."""
    kw = dict(samples__count=10, scoring__quality="tests.test_critic:height_quality")
    plain = _generate(load_params(params_file(**kw)), tmp_path, "plain")
    scored = _generate(
        load_params(params_file(samples__scene_scores=True, samples__scene_views=4, **kw)),
        tmp_path,
        "scored",
    )
    labelled = _generate(
        load_params(
            params_file(
                samples__scene_scores=True, samples__scene_views=4, samples__label="scene", **kw
            )
        ),
        tmp_path,
        "labelled",
    )
    a, b, c = (zarr.open_group(str(p), mode="r") for p in (plain, scored, labelled))
    for split in ("train", "test"):
        for name in a[split].array_keys():
            np.testing.assert_array_equal(a[split][name][:], b[split][name][:], err_msg=name)
        assert b[split]["scene_dt"].shape == (a[split]["points"].shape[0], 4, 3)
        dt, s = c[split]["scene_dt"][:], c[split]["scene_score"][:]
        best = dt[np.arange(len(s)), s.argmax(1)]
        np.testing.assert_allclose(c[split]["delta_t"][:], best, atol=1e-6)
        # the stored offsets are Eq. 2's Δt: the highest candidate scores best
        cam = c[split]["cam_pose"][:]
        world = np.stack([cam[i, :3] + quat_to_matrix(cam[i, 3:]) @ best[i] for i in range(len(s))])
        heights = [
            (cam[i, :3] + dt[i] @ quat_to_matrix(cam[i, 3:]).T)[:, 2].max() for i in range(len(s))
        ]
        np.testing.assert_allclose(world[:, 2], heights, atol=1e-6)
    with pytest.raises(MvpError, match="samples.scene_scores"):
        SamplesDataset(plain, "train", shuffle=False, scene=True)
    item = next(iter(SamplesDataset(scored, "train", shuffle=False, scene=True)))
    assert item["scene_dt"].shape == (4, 3) and item["scene_score"].shape == (4,)


def test_a_critic_trains_loads_and_chooses_its_best_view(tmp_path, params_file):
    """Train a tiny critic on a scored store; the loaded checkpoint's scores are the network's,
    and the critic relook aims at the candidate it scores best (a model without the head makes
    the relook absent)."""
    from pipeline import evaluation as ev
    from pipeline.inference import critic_scores, load_model, preprocess
    from pipeline.training import train
    from pipeline.views import sample_positions

    params = load_params(
        params_file(
            samples__count=24,
            samples__scene_scores=True,
            samples__scene_views=4,
            scoring__quality="tests.test_critic:height_quality",
        )
    )
    store = _generate(params, tmp_path, "scored")
    cfg = ModelConfig(width=16, layers=1, heads=2, centroids=4, mask_base_width=4, critic=True)
    tcfg = TrainConfig(epochs=2, batch_size=8, lr=2e-3, shuffle_buffer=16)
    m = train(store, cfg, tcfg, 0, tmp_path / "c.pt", tmp_path / "c.json", tmp_path / "live")
    for key in ("critic_loss", "critic_regret", "random_regret", "label_regret", "critic_top1"):
        assert np.isfinite(m["test"][key]), key
    assert m["critic_scale2"] > 0
    model = load_model(tmp_path / "c.pt", cfg)
    ds = SamplesDataset(store, "test", shuffle=False, scene=True)
    b = next(iter(ds))
    s = critic_scores(
        model, b["mask"][0].numpy(), b["points"].numpy(), b["cam_q"].numpy(), b["scene_dt"].numpy()
    )
    with torch.no_grad():
        _, _, ref = model.net.forward_critic(
            b["mask"][None], b["points"][None], b["cam_q"][None], None, b["scene_dt"][None]
        )
    np.testing.assert_allclose(s, ref[0].numpy(), atol=1e-6)
    with pytest.raises(MvpError, match="expected \\(K, 3\\)"):
        critic_scores(model, b["mask"][0].numpy(), b["points"].numpy(), b["cam_q"].numpy(), s)

    view, centre, lay = front_view(params)
    cam, R = view.cam_pose, quat_to_matrix(view.cam_pose[3:])
    ctx = ev.RelookContext(
        params=params,
        layout=lay,
        view0=view,
        centre=centre,
        stream=lambda *n: np.random.default_rng(7),
        world=None,
        score=lambda v, i: 0.0,
        net=lambda: model,
    )
    d = ev.RELOOKS["critic"](ctx)
    rng = np.random.default_rng(7)
    pos = sample_positions(params.evaluate.critic_views, centre, params.views, lay, rng)
    mm, pp = preprocess(
        view.mask,
        points=view.obj_points,
        n_points=model.n_points,
        mask_size=model.mask_size,
        rng=rng,
    )
    want = critic_scores(model, mm, pp, cam[3:], (pos - cam[:3]) @ R)
    np.testing.assert_allclose(d.pose[:3], pos[int(np.argmax(want))])
    axis = quat_to_matrix(d.pose[3:])[:, 2]
    np.testing.assert_allclose(axis, (centre - d.pose[:3]) / np.linalg.norm(centre - d.pose[:3]))

    plain_cfg = cfg.model_copy(update={"critic": False})
    train(store, plain_cfg, tcfg, 0, tmp_path / "p.pt", tmp_path / "p.json", tmp_path / "live2")
    plain = load_model(tmp_path / "p.pt", plain_cfg, trace=False)
    assert (
        ev.RELOOKS["critic"](ctx.__class__(**{**ctx.__dict__, "net": lambda: plain})).pose is None
    )


def test_the_report_shows_the_critic_and_its_contrast(params_file):
    from pipeline import evaluation as ev
    from tests.test_evaluation_results import _trial

    p = load_params(params_file(evaluate__detectors=["antipodal"], evaluate__bootstrap=200))
    rs = [_trial("similar", t, {"initial": 1, "optimized": 2, "critic": 3}) for t in range(20)]
    m = ev.aggregate(rs, [], p)
    d = m["ci"]["antipodal"]["similar"]["critic-optimized"]["sr5"]
    assert d["diff"] == pytest.approx(20.0) and d["low"] == d["high"] == pytest.approx(20.0)
    m["timing"]["methods"] = ["initial", "optimized", "critic"]
    report = ev.report_markdown(m, p)
    assert "Critic (MVPNet's best-scored" in report and "critic − optimized" in report
