"""A wall-pose policy (docs/wall_policy.md): ``samples.keep_walls``, ``samples.wall_share: 1``,
``mvp route``'s routed checkpoints and the relook's choice between their two networks."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import zarr
from typer.testing import CliRunner

from pipeline.config import ComputeConfig, ConfigError, ModelConfig, TrainConfig, load_params
from pipeline.dataset.samples import at_wall, generate_samples, split_indices, wall_sample
from pipeline.errors import MvpError
from pipeline.evaluation import relook as R
from pipeline.geometry import best_position, quat_to_matrix
from pipeline.inference import ROUTE_REASONS, checkpoint_payload, load_model, params_hash, predict
from pipeline.model.mvpnet import build_model
from pipeline.sim.catalog import build_catalog
from pipeline.sim.layout import Layout
from pipeline.views import admissible
from stages.cli import app
from tests.conftest import front_view, predict_args

EDGE = [0.37, -0.26, 0.12]  # azimuth 55 deg of the tiny profile's +-60: out at some yaws
FRONT = [0.05, -0.42, 0.12]  # admissible at the tiny profile's poses


def _store_poses(root, params) -> dict[int, np.ndarray]:
    return {
        int(i): pose.astype(float)
        for split, idx in split_indices(params).items()
        for i, pose in zip(idx, root[split]["obj_pose"][:], strict=True)
    }


def test_keep_walls_keeps_the_wall_draws_with_eq1s_label(tmp_path, params_file):
    """samples.keep_walls: no draw is redrawn for its label leaving the region; each sample's
    label is Eq. 1's at its pose, outside the region at the wall poses; with samples.wall_share
    the wall poses fall where wall_sample() names them (1: every sample)."""
    kw = dict(samples__count=24, samples__test_fraction=0.5, samples__max_draws=80)
    params = load_params(params_file(samples__keep_walls=True, **kw))
    optima = {
        o.object_id: {"status": "ok", "position": EDGE, "ranked": {
            "views": [0, 1], "positions": [EDGE, FRONT], "scores": [2.0, 1.0]}}
        for o in build_catalog(params.objects)
    }  # fmt: skip
    sync = ComputeConfig(scheduler="synchronous")
    summary = generate_samples(params, optima, tmp_path / "k.zarr", tmp_path / "k.json", sync)
    assert summary["count"] == 24
    root = zarr.open_group(str(tmp_path / "k.zarr"), mode="r")
    lay = Layout.from_config(params.scene)
    rec = next(iter(optima.values()))
    poses = _store_poses(root, params)
    wall = {i: at_wall(rec, p, params.views, lay) for i, p in poses.items()}
    assert summary["rejected"] == {}  # every pose as first drawn, 19 of 24 at the walls here
    assert sum(wall.values()) == 19
    for split in ("train", "test"):
        g = root[split]
        labels = g["p_cam_obj"][:]
        np.testing.assert_array_equal(labels, np.tile(EDGE, (len(labels), 1)))
        for pose, cam, dt in zip(g["obj_pose"][:], g["cam_pose"][:], g["delta_t"][:], strict=True):
            t = best_position(pose[:3], pose[3:], np.asarray(EDGE))  # Eq. 1, wherever it lies
            np.testing.assert_allclose(cam[:3] + quat_to_matrix(cam[3:]) @ dt, t, atol=1e-5)
    outside = [
        not admissible(best_position(p[:3], p[3:], np.asarray(EDGE))[None], p[:3], params.views,
                       lay)[0]
        for p in poses.values()
    ]  # fmt: skip
    assert outside == list(wall.values())  # a wall pose is one whose label left the region
    # eq1 without it redraws every one of those poses (the default, byte for byte as before)
    with pytest.raises(MvpError, match="optimum_inadmissible"):
        plain = load_params(params_file(samples__count=24, samples__max_draws=1))
        generate_samples(plain, optima, tmp_path / "p.zarr", tmp_path / "p.json", sync)
    # a share of wall poses, and all of them
    for share in (0.5, 1.0):
        p = load_params(params_file(samples__keep_walls=True, samples__wall_share=share, **kw))
        out = tmp_path / f"s{share}.zarr"
        generate_samples(p, optima, out, tmp_path / f"s{share}.json", sync)
        got = _store_poses(zarr.open_group(str(out), mode="r"), p)
        want = [wall_sample(p, i) for i in sorted(got)]
        assert [at_wall(rec, got[i], p.views, lay) for i in sorted(got)] == want
        assert all(want) == (share == 1.0)


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"samples__keep_walls": True, "samples__label": "eq1_admissible"}, "keep_walls.*eq1, yaw"),
        ({"samples__keep_walls": True, "samples__label": "scene"}, "keep_walls.*eq1, yaw"),
        ({"samples__wall_share": 0.5}, "wall_share.*or samples.keep_walls"),
        ({"samples__wall_share": 1.5, "samples__label": "eq1_nearest"}, "wall_share"),
    ],
)
def test_bad_wall_options_are_one_config_error(params_file, overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_params(params_file(**overrides))


# ---- routed checkpoints -------------------------------------------------------------------------
CFG = ModelConfig(width=16, layers=1, heads=2, centroids=4, mask_base_width=4)
N_POINTS, MASK = 32, 32


def _fixed(d, name: str, seed: int, dt, cfg: ModelConfig = CFG):
    """A network that answers Δt = ``dt`` (in its input frame) and a level look, whatever it sees."""
    torch.manual_seed(seed)
    net = build_model(cfg).eval()
    with torch.no_grad():
        last = net.head.net[-1]
        last.weight.zero_()
        last.bias[:3] = torch.tensor(dt, dtype=torch.float32)
    torch.save(
        checkpoint_payload(net, cfg, N_POINTS, MASK, params_hash(cfg, TrainConfig())),  # one recipe
        d / name,
    )
    return d / name


def _route(*args):
    return CliRunner().invoke(app, ["route", *map(str, args)])


@pytest.fixture(scope="module")
def nets(tmp_path_factory):
    d = tmp_path_factory.mktemp("route")
    return d, _fixed(d, "stay.pt", 0, [0.0, 0.0, 0.0]), _fixed(d, "far.pt", 1, [0.0, 0.0, 5.0])


def test_the_wall_network_answers_where_the_primary_leaves_the_region(nets, params_file):
    """The primary decides; where its raw view leaves the region for one of the checkpoint's
    reasons (``--on``), the wall network answers from the same inputs."""
    d, stay, far = nets
    params = load_params(params_file())
    view, centre, lay = front_view(params)
    assert R.clamp_reason(view.cam_pose[:3], centre, params.views, lay) is None  # admissible
    assert ROUTE_REASONS == R.CLAMP_REASONS  # one list, kept in two modules
    # a plain checkpoint: nothing routed, its view 5 m away clamped as before
    info: dict = {}
    plain = load_model(far, CFG, trace=False)
    _, clamped, _, raw_far = R.predict_relook(
        plain, view, centre, params, lay, np.random.default_rng(3), None, info
    )
    assert info == {"routed": None} and clamped
    why = R.clamp_reason(raw_far, centre, params.views, lay)
    others = ",".join(r for r in R.CLAMP_REASONS if r != why)
    # only a route on the reason "far"'s view fails by hands it over
    cases = [(far, stay, why, True), (stay, far, why, False), (far, stay, others, False)]
    for primary, wall, on, routed in cases:
        out = d / f"{primary.stem}_{wall.stem}_{len(on)}.pt"
        res = _route("--primary", primary, "--wall", wall, "--out", out, "--on", on)
        assert res.exit_code == 0, res.output
        summary = json.loads(res.stdout.strip().splitlines()[-1])
        assert summary["on"] == on.split(",")
        model = load_model(out, CFG)  # traced, as the evaluation loads it
        assert model.wall is not None and model.params_hash == summary["params_hash"]
        assert model.route_on == tuple(on.split(","))
        info = {}
        rng = np.random.default_rng(3)
        pose, clamped, predicted, raw = R.predict_relook(
            model, view, centre, params, lay, rng, None, info
        )
        assert info == {"routed": routed} and predicted
        if primary == stay or routed:  # the answer is the network that answered: Δt = 0 stays
            assert not clamped
            np.testing.assert_allclose(raw, view.cam_pose[:3], atol=1e-5)
            np.testing.assert_allclose(pose[:3], view.cam_pose[:3], atol=1e-5)
        else:  # not routed: the primary's far view, clamped as a plain checkpoint's
            assert clamped and np.linalg.norm(raw - view.cam_pose[:3]) > 4.0
        with pytest.raises(MvpError, match="routed checkpoint"):
            predict(model, np.ones((MASK, MASK), bool), np.zeros((N_POINTS, 3), np.float32))
    # --test: a third network's view decides, and the primary answers where it passes
    nudge = _fixed(d, "nudge.pt", 3, [0.02, 0.0, 0.0])
    for test, wall, routed, moved in ((far, stay, True, 0.0), (stay, far, False, 0.02)):
        out = d / f"test_{test.stem}.pt"
        res = _route("--primary", nudge, "--wall", wall, "--test", test, "--out", out, "--on", why)
        assert res.exit_code == 0, res.output
        model = load_model(out, CFG)
        assert model.route_test is not None
        info = {}
        pose, clamped, _, raw = R.predict_relook(
            model, view, centre, params, lay, np.random.default_rng(3), None, info
        )
        assert info == {"routed": routed} and not clamped
        assert np.linalg.norm(raw - view.cam_pose[:3]) == pytest.approx(moved, abs=1e-5)


def test_per_trial_views_record_the_route_only_for_a_routed_checkpoint():
    from pipeline.evaluation.aggregate import per_trial_views
    from pipeline.evaluation.trial import TrialResult

    def trial(k, routed):
        return TrialResult("similar", k, "obj", np.r_[0, 0, 0, 1.0, 0, 0, 0], {}, [], False, True,
                           None, {}, routed=routed)  # fmt: skip

    got = per_trial_views([trial(0, True), trial(1, False)], [])
    assert got["similar"]["routed"] == [True, False]
    assert "routed" not in per_trial_views([trial(0, None)], [])["similar"]


def test_bad_routes_are_one_error_line_and_no_output(nets, tmp_path):
    d, stay, far = nets
    other = _fixed(tmp_path, "o.pt", 2, [0.0, 0.0, 0.0], CFG.model_copy(update={"heads": 4}))
    assert _route("--primary", stay, "--wall", far, "--out", tmp_path / "r.pt").exit_code == 0
    cases = [
        ((stay, stay), "the same weights as"),
        ((stay, other), "model_config"),
        ((tmp_path / "r.pt", far), "already a routed checkpoint"),
    ]
    res = _route("--primary", stay, "--wall", far, "--out", tmp_path / "bad.pt", "--on", "walls")
    assert res.exit_code != 0 and "--on 'walls': name one or more of" in res.output, res.output
    assert not (tmp_path / "bad.pt").exists()
    for (a, b), message in cases:
        out = tmp_path / "bad.pt"
        res = _route("--primary", a, "--wall", b, "--out", out)
        assert res.exit_code != 0 and message in res.output, res.output
        assert not out.exists()


def test_mvp_predict_refuses_a_routed_checkpoint(nets, tmp_path):
    d, stay, far = nets
    assert _route("--primary", stay, "--wall", far, "--out", tmp_path / "r.pt").exit_code == 0
    res = CliRunner().invoke(app, predict_args(tmp_path, tmp_path / "r.pt"))
    assert res.exit_code != 0 and "routed checkpoint" in res.output, res.output
