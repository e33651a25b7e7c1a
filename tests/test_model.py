"""MVPNet building blocks: shapes of every variant, ResNet-18 fidelity, naive vs fast ops."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.config import ModelConfig
from pipeline.errors import MvpError
from pipeline.model.mvpnet import (
    ENCODER_SETS,
    POINT_ENCODERS,
    build_model,
    count_parameters,
    sine_embedding_2d,
    token_count,
)
from pipeline.model.pointnet2 import (
    ball_query,
    ball_query_naive,
    ball_query_torch,
    farthest_point_sample,
    farthest_point_sample_naive,
    farthest_point_sample_torch,
    gather_points,
    grouped_sum,
    max_neighbours,
    pool_neighbours,
    shared_mlp,
    torch_argmax,
    torch_grouped_sum,
)
from pipeline.model.resnet import ResNet18, load_backbone

TINY = {"width": 16, "layers": 1, "heads": 2, "centroids": 4, "mask_base_width": 4}
B, P, M = 2, 64, 32
#: the cameras' world orientation (the default ``model.input_frame: world`` needs it)
CAM_Q = torch.nn.functional.normalize(
    torch.tensor([[0.5, -0.5, 0.5, -0.5], [0.6, -0.4, 0.5, -0.5]])
)


def _inputs(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    mask = (torch.rand(B, 1, M, M, generator=g) > 0.7).float()
    points = torch.randn(B, P, 3, generator=g) * 0.03 + torch.tensor([0.05, -0.02, 0.45])
    return mask, points


def test_resnet18_matches_torchvision_parameter_count():
    assert count_parameters(ResNet18(in_channels=3, base_width=64, num_classes=1000)) == 11_689_512


def test_resnet18_features_shape_and_keys():
    net = ResNet18(in_channels=1, base_width=8)
    assert net(torch.zeros(2, 1, 96, 96)).shape == (2, 64, 3, 3)
    keys = set(ResNet18(3, 64, 1000).state_dict())
    assert {
        "conv1.weight",
        "layer4.1.bn2.running_var",
        "layer2.0.downsample.0.weight",
        "fc.bias",
    } <= keys


def test_backbone_checkpoint_loads_rgb_weights_into_mask_stem(tmp_path):
    rgb = ResNet18(in_channels=3, base_width=8, num_classes=10)
    path = tmp_path / "r18.pt"
    torch.save(rgb.state_dict(), path)
    net = ResNet18(in_channels=1, base_width=8)
    load_backbone(net, path)
    assert torch.allclose(net.conv1.weight, rgb.conv1.weight.sum(1, keepdim=True))
    assert torch.equal(net.layer3[1].conv2.weight, rgb.layer3[1].conv2.weight)
    with pytest.raises(MvpError, match="mask_base_width"):
        load_backbone(ResNet18(in_channels=1, base_width=4), path)
    with pytest.raises(MvpError, match="does not exist"):
        load_backbone(net, tmp_path / "missing.pt")


def test_model_config_backbone_checkpoint_is_used(tmp_path):
    path = tmp_path / "r18.pt"
    src = ResNet18(in_channels=1, base_width=4)
    torch.nn.init.constant_(src.layer1[0].conv1.weight, 0.25)
    torch.save(src.state_dict(), path)
    net = build_model(ModelConfig(**TINY, backbone_checkpoint=str(path)))
    assert torch.all(net.mask_encoder.backbone.layer1[0].conv1.weight == 0.25)


VARIANTS = [("points_mask", enc, fus) for enc in ENCODER_SETS for fus in ("transformer", "mlp")]
VARIANTS += [
    (mod, "pointnext_pointnet2", fus)
    for mod in ("points", "mask")
    for fus in ("transformer", "mlp")
]


@pytest.mark.parametrize(("modalities", "encoders", "fusion"), VARIANTS)
def test_every_variant_outputs_delta_pose(modalities, encoders, fusion):
    torch.manual_seed(0)
    cfg = ModelConfig(**TINY, modalities=modalities, point_encoders=encoders, fusion=fusion)
    net = build_model(cfg)
    mask, points = _inputs()
    dt, dq = net(mask, points, CAM_Q)
    assert dt.shape == (B, 3) and dq.shape == (B, 4)
    assert torch.allclose(dq.norm(dim=-1), torch.ones(B), atol=1e-5)
    assert torch.isfinite(dt).all()
    (dt.sum() + dq.sum()).backward()
    assert all(p.grad is not None for p in net.parameters() if p.requires_grad)
    n_mask_cells = (M // 32) ** 2 if "mask" in modalities else 0
    n_pts = 0
    if "points" in modalities:
        n_pts = sum(1 if e == "dp3_mlp" else 4 for e in ENCODER_SETS[encoders]) + 1
    pose_token = modalities == "mask"  # the default world frame: a mask-only model's pose token
    assert token_count(net.cfg, M) == n_mask_cells + n_pts + pose_token


def test_model_sees_the_cloud_position():
    """The centroid token: shifting the cloud must change Δt (it is centred inside the model)."""
    torch.manual_seed(0)
    net = build_model(ModelConfig(**TINY)).eval()
    mask, points = _inputs()
    dt0, _ = net(mask, points, CAM_Q)
    dt1, _ = net(mask, points + torch.tensor([0.1, 0.0, 0.0]), CAM_Q)
    assert not torch.allclose(dt0, dt1)


@pytest.mark.parametrize("name", sorted(POINT_ENCODERS))
def test_point_encoder_registry_entry_builds_and_runs(name):
    enc = POINT_ENCODERS[name](16, 4)
    _, points = _inputs()
    tokens = enc(points / 0.1)
    assert tokens.shape == (B, enc.n_tokens, 16)


def test_fps_fast_agrees_with_naive():
    g = torch.Generator().manual_seed(1)
    xyz = torch.rand(3, 60, 3, generator=g)
    assert torch.equal(farthest_point_sample(xyz, 12), farthest_point_sample_naive(xyz, 12))
    assert torch.equal(farthest_point_sample_torch(xyz, 12), farthest_point_sample_naive(xyz, 12))


@pytest.mark.parametrize("threads", [1, 2])
def test_fps_is_fpsamples_exact_sequence_ties_included(threads):
    """The kernel returns fpsample's exact ``fps_sampling`` sequence (start 0, a tie to the
    highest index), which chose every trained checkpoint's centroids: on clouds with duplicate
    points and on grids full of equal distances, at batch 1 and in parallel over a batch."""
    import fpsample  # a locked dependency (preprocessing's bucket FPS): never skipped

    rng = np.random.default_rng(3)
    clouds = []
    for t in range(24):
        n_pts = int(rng.choice([40, 130, 600]))
        c = (rng.normal(size=(n_pts, 3)) * rng.uniform(0.05, 3.0)).astype(np.float32)
        if t % 3 == 0:
            c[rng.integers(n_pts, size=n_pts // 3)] = c[rng.integers(n_pts, size=n_pts // 3)]
        if t % 3 == 1:
            c = np.round(c * 2) / 2  # a grid: many exact ties
        clouds.append(c)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        for c in clouds:
            n = min(len(c), 33)
            want = fpsample.fps_sampling(c, n, start_idx=0).astype(np.int64)
            got = farthest_point_sample(torch.from_numpy(c)[None], n)[0].numpy()
            assert np.array_equal(got, want)
        batch = torch.from_numpy(np.stack([c[:40] for c in clouds]))  # (24, 40, 3)
        want = np.stack([fpsample.fps_sampling(c[:40], 17, start_idx=0) for c in clouds])
        assert np.array_equal(farthest_point_sample(batch, 17).numpy(), want.astype(np.int64))
    finally:
        torch.set_num_threads(before)


def test_fps_tie_rule_is_the_same_on_every_path():
    """On a grid (equal distances everywhere) the CPU kernel, the torch (GPU) path and the loop
    reference all give a tie to the highest index."""
    g = torch.Generator().manual_seed(4)
    grid = torch.stack(torch.meshgrid(*[torch.arange(4.0)] * 3, indexing="ij"), -1)
    xyz = grid.reshape(1, -1, 3)[:, torch.randperm(64, generator=g)]
    want = farthest_point_sample_naive(xyz, 20)
    assert torch.equal(farthest_point_sample(xyz, 20), want)
    assert torch.equal(farthest_point_sample_torch(xyz, 20), want)


def test_fps_picks_spread_points_first():
    xyz = torch.tensor([[[0.0, 0, 0], [0.01, 0, 0], [1.0, 0, 0], [0.5, 0, 0]]])
    assert farthest_point_sample(xyz, 3).tolist() == [[0, 2, 3]]


@pytest.mark.parametrize("query", [ball_query, ball_query_torch])
@pytest.mark.parametrize("radius", [0.15, 0.3, 2.0])
def test_ball_query_fast_agrees_with_naive(query, radius):
    g = torch.Generator().manual_seed(2)
    xyz = torch.rand(2, 50, 3, generator=g)
    centres = gather_points(xyz, farthest_point_sample(xyz, 7))
    fast = query(xyz, centres, radius, 8)
    assert torch.equal(fast, ball_query_naive(xyz, centres, radius, 8))


@pytest.mark.parametrize("query", [ball_query, ball_query_torch])
def test_ball_query_pads_with_first_neighbour_and_handles_k_above_n(query):
    xyz = torch.tensor([[[0.0, 0, 0], [5.0, 0, 0], [0.05, 0, 0]]])
    idx = query(xyz, xyz[:, :1], 0.1, 5)
    assert idx.tolist() == [[[0, 2, 0, 0, 0]]]
    assert torch.equal(idx, ball_query_naive(xyz, xyz[:, :1], 0.1, 5))


def test_ball_query_pruning_skips_no_point_of_a_ball():
    """A raster-ordered cloud above ``BALL_PRUNE_MIN_POINTS`` (the pruned path): centres on
    block boxes' faces and corners, radii a rounding away from them; the answer is the
    reference's, and the same with pruning switched off."""
    from pipeline.model import pointnet2

    g = torch.Generator().manual_seed(6)
    v, u = torch.meshgrid(torch.arange(24.0), torch.arange(40.0), indexing="ij")
    depth = 1.0 + 0.1 * torch.sin(u / 7) * torch.cos(v / 5)
    xyz = (torch.stack([u * 0.02, v * 0.02, depth], -1).reshape(1, -1, 3)).float()  # (1, 960, 3)
    assert xyz.shape[1] >= pointnet2.BALL_PRUNE_MIN_POINTS
    centres = torch.cat([xyz[:, :: pointnet2.BALL_BLOCK], xyz[:, 7::61] + 0.013], 1)
    centres = centres + torch.randn(centres.shape, generator=g) * 1e-4
    for radius in (0.02, 0.0200001, 0.05, 0.3):
        want = ball_query_naive(xyz, centres, radius, 12)
        assert torch.equal(ball_query(xyz, centres, radius, 12), want)
    before = pointnet2.BALL_PRUNE_MIN_POINTS
    pointnet2.BALL_PRUNE_MIN_POINTS = 10**9
    try:
        assert torch.equal(
            ball_query(xyz, centres, 0.05, 12), ball_query_naive(xyz, centres, 0.05, 12)
        )
    finally:
        pointnet2.BALL_PRUNE_MIN_POINTS = before


@pytest.mark.parametrize("threads", [1, 2])
def test_ball_query_kernel_is_exact_on_the_sphere_and_thread_independent(threads):
    """Points on a grid whose spacing puts many of them at (or a rounding away from) the radius:
    the CPU kernel decides each as the float64 reference does, whatever the thread count and
    batch size (one decision's batch of 1 runs serial, a training batch in parallel)."""
    g = torch.Generator().manual_seed(5)
    grid = torch.stack(torch.meshgrid(*[torch.arange(-4, 5) * 0.05] * 3, indexing="ij"), -1)
    cloud = grid.reshape(-1, 3)[torch.randperm(729, generator=g)]  # index order shuffled
    xyz = torch.stack([cloud, cloud.flip(0), cloud * 1.5])  # (3, 729, 3)
    centres = xyz[:, :40]
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        for radius in (0.1, 0.15, 0.2):
            want = ball_query_naive(xyz, centres, radius, 20)
            assert torch.equal(ball_query(xyz, centres, radius, 20), want)
            assert torch.equal(ball_query(xyz[1:2], centres[1:2], radius, 20), want[1:2])
    finally:
        torch.set_num_threads(before)


def _grouped_with_ties(dtype: torch.dtype) -> torch.Tensor:
    """A (3, 5, 16, 19) grouped tensor with what a ball's neighbours give: repeated rows (a ball
    query pads with its first neighbour), exact ties between other rows, ±inf, and NaN."""
    g = torch.Generator().manual_seed(8)
    x = torch.randn(3, 5, 16, 19, generator=g).to(dtype)
    x[:, :, 10:] = x[:, :, :1]  # padding: the first neighbour repeated
    x[0, 1, 7] = x[0, 1, 3]  # a tie between two neighbours
    x[1, 2, :, 4] = 0.5  # one channel constant over K
    x[2, 0, 5, 2] = float("inf")
    x[2, 0, 9, 2] = float("inf")
    x[2, 3, :, 6] = float("-inf")
    x[1, 4, 6, 8] = float("nan")
    x[1, 4, 12, 8] = float("nan")
    x[0, 0, 0, 0] = float("nan")
    return x


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_max_neighbours_is_torch_max_ties_and_nan_included(threads, dtype):
    """The compiled max over K gives torch.max(x, dim=2) exactly: its values, and its indices
    under ties (the first), infinities and NaN (the first NaN), whatever the thread count."""
    x = _grouped_with_ties(dtype)
    want = x.max(dim=2)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        values, indices = max_neighbours(x)
    finally:
        torch.set_num_threads(before)
    assert indices.dtype == torch.int64 and values.dtype == dtype
    assert torch.equal(indices, want.indices)
    assert torch.equal(values.nan_to_num(), want.values.nan_to_num())
    assert torch.equal(values.isnan(), want.values.isnan())
    with torch_argmax():  # the reference path is torch's own
        assert torch.equal(max_neighbours(x)[1], want.indices)


def test_pool_neighbours_has_torch_max_values_and_gradient_bit_for_bit():
    x = _grouped_with_ties(torch.float32).nan_to_num(posinf=3.0, neginf=-3.0).requires_grad_()
    w = torch.randn(3, 5, 19, generator=torch.Generator().manual_seed(9))
    y = pool_neighbours(x)
    (grad,) = torch.autograd.grad((y * w).sum(), x)
    y_ref = x.max(dim=2).values
    (grad_ref,) = torch.autograd.grad((y_ref * w).sum(), x)
    assert torch.equal(y, y_ref) and torch.equal(grad, grad_ref)


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("uses", ["sum", "both", "gathered"])
def test_grouped_sum_gradient_is_autograds_bit_for_bit(threads, dtype, uses):
    """The compiled grouped sum's backward adds in index_add_'s order: with a ball query's
    padding (one neighbour repeated) and neighbourhoods that overlap, so that many additions
    meet in one row, its gradient equals autograd's to the last bit: the sum's gradient alone,
    with the gathered tensor's own added, or the gathered tensor's alone, whatever the thread
    count."""
    g = torch.Generator().manual_seed(11)
    B, N, S, K, C = 3, 40, 7, 16, 5
    x = (torch.randn(B, N, C, generator=g) * 1e3).to(dtype).requires_grad_()
    nbr = torch.randint(0, 12, (B, S, K), generator=g)  # 12 of 40 points: rows collide
    nbr[:, :, 9:] = nbr[:, :, :1]
    w_sum = torch.randn(B, S, C, generator=g).to(dtype) * 1e-3
    w_all = torch.randn(B, S, K, C, generator=g).to(dtype)
    w_all = w_all * 10 ** (3 * torch.randn(B, S, K, C, generator=g).to(dtype))  # many scales

    def grad(f):
        q, gathered = f(x, nbr)
        loss = (q * w_sum).sum() if uses != "gathered" else 0
        loss = loss + ((gathered * w_all).sum() if uses != "sum" else 0)
        return q, torch.autograd.grad(loss, x)[0]

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        q, got = grad(grouped_sum)
        with torch_grouped_sum():  # the reference: autograd through index_select
            q_ref, want = grad(grouped_sum)
    finally:
        torch.set_num_threads(before)
    assert torch.equal(q, q_ref) and got.dtype == dtype
    assert torch.equal(got, want)
    # the reference is the plain gather and sum
    q_plain = gather_points(x, nbr).sum(2)
    assert torch.equal(q_ref, q_plain)


@pytest.mark.parametrize("reference", [torch_argmax, torch_grouped_sum])
def test_training_step_is_the_same_with_torchs_own_ops(reference):
    """The compiled kernels change no bit of training: three AdamW steps of the default network
    on a batch of 4 give the same weights and BatchNorm statistics as with torch's max over the
    neighbours (``torch_argmax``) or autograd's grouped-sum gradient (``torch_grouped_sum``)."""
    import copy

    from pipeline.model.loss import mvp_loss

    g = torch.Generator().manual_seed(3)
    mask = (torch.rand(4, 1, 96, 96, generator=g) > 0.8).float()
    points = torch.randn(4, 1024, 3, generator=g) * 0.03 + torch.tensor([0.0, 0.0, 0.45])
    cam_q = CAM_Q[:1].expand(4, 4)
    dt_true = torch.randn(4, 3, generator=g) * 0.1
    dq_true = torch.nn.functional.normalize(torch.randn(4, 4, generator=g), dim=-1)
    torch.manual_seed(0)
    net = build_model(ModelConfig()).train()
    ref = copy.deepcopy(net)

    def train(m):
        opt = torch.optim.AdamW(m.parameters(), lr=1e-3)
        for _ in range(3):
            dt, dq = m(mask, points, cam_q)
            loss, _ = mvp_loss(dt, dq, dt_true, dq_true, 0.1)
            opt.zero_grad()
            loss.backward()
            opt.step()
        return m.state_dict()

    got = train(net)
    with reference():
        want = train(ref)
    for name, t in want.items():
        assert torch.equal(got[name], t), name


def test_sine_embedding_distinguishes_cells():
    e = sine_embedding_2d(3, 3, 16)
    assert e.shape == (9, 16)
    assert torch.cdist(e, e).add(torch.eye(9)).min() > 1e-3


# --- the CPU fast paths against their plain forms ----------------------------------------------


def _seq_channels_first(mlp, x):
    """Reference: the modules as a plain channels-first nn.Sequential, x channels-last."""
    perm = (0, x.ndim - 1, *range(1, x.ndim - 1))
    back = (0, *range(2, x.ndim), 1)
    return torch.nn.Sequential.forward(mlp, x.permute(*perm)).permute(*back)


def _randomise_bn(module, seed=0):
    g = torch.Generator().manual_seed(seed)
    for m in module.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.3)
            m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
            m.weight.data.copy_(torch.randn(m.num_features, generator=g))  # some negative scales
            m.bias.data.copy_(torch.randn(m.num_features, generator=g) * 0.1)


@pytest.mark.parametrize("train", [True, False])
def test_pointwise_mlp_equals_channels_first_modules(train):
    import copy

    mlp = shared_mlp([7, 16, 8])
    _randomise_bn(mlp)
    ref = copy.deepcopy(mlp)
    mlp.train(train), ref.train(train)
    x = torch.randn(2, 5, 4, 7, generator=torch.Generator().manual_seed(3))
    assert torch.allclose(mlp(x), _seq_channels_first(ref, x), atol=1e-5)
    for a, b in zip(mlp.state_dict().values(), ref.state_dict().values(), strict=True):
        assert torch.allclose(a.float(), b.float(), atol=1e-6)  # running stats updated alike


@pytest.mark.parametrize("train", [True, False])
@pytest.mark.parametrize("channels", [[3 + 6, 12], [3 + 6, 12, 10], [3, 12]])
def test_pool_grouped_equals_pooling_the_grouped_tensor(train, channels):
    g = torch.Generator().manual_seed(4)
    mlp = shared_mlp(channels)
    _randomise_bn(mlp, 1)
    mlp.train(train)
    xyz = torch.rand(2, 30, 3, generator=g)
    centres = gather_points(xyz, farthest_point_sample(xyz, 6))
    feats = torch.randn(2, 30, channels[0] - 3, generator=g) if channels[0] > 3 else None
    nbr = ball_query(xyz, centres, 0.4, 5)
    rel = (gather_points(xyz, nbr) - centres.unsqueeze(2)) / 0.4
    grouped = rel if feats is None else torch.cat([rel, gather_points(feats, nbr)], -1)
    ref = _seq_channels_first(mlp, grouped).amax(dim=2)
    assert torch.allclose(mlp.pool_grouped(xyz, centres, 0.4, feats, nbr), ref, atol=1e-5)


def test_gather_points_matches_torch_gather():
    g = torch.Generator().manual_seed(5)
    x = torch.randn(3, 10, 4, generator=g)
    idx = torch.randint(0, 10, (3, 6, 2), generator=g)
    ref = torch.stack([x[b][idx[b]] for b in range(3)])
    assert torch.equal(gather_points(x, idx), ref)


@pytest.mark.parametrize("encoders", sorted(ENCODER_SETS))
def test_inference_copy_gives_the_eval_outputs(encoders):
    torch.manual_seed(0)
    net = build_model(ModelConfig(**TINY, point_encoders=encoders))
    _randomise_bn(net, 2)
    net.eval()
    fast = net.for_inference()
    mask, points = _inputs(1)
    with torch.no_grad():
        for a, b in zip(fast(mask, points, CAM_Q), net(mask, points, CAM_Q), strict=True):
            assert torch.allclose(a, b, atol=1e-5)
    # the original keeps its BatchNorms (it may still be trained); the copy has none left, in
    # the mask ResNet or the point encoders' MLPs
    bn = torch.nn.modules.batchnorm._BatchNorm
    assert any(isinstance(m, bn) for m in net.mask_encoder.modules())
    assert any(isinstance(m, bn) for m in net.point_encoders.modules())
    assert not any(isinstance(m, bn) for m in fast.modules())


def test_mask_resnet_trains_channels_first_and_decides_channels_last():
    """oneDNN's channels-last convolution backward was nondeterministic and corrupted the heap
    on an AVX2 CPU (docs/architecture.md, "Training speed"): training keeps torch's default
    layout; only the forward-only inference copy is channels-last."""
    net = build_model(ModelConfig(**TINY))
    conv = net.mask_encoder.backbone.layer1[0].conv1.weight  # (w, w, 3, 3): layouts differ
    assert not net.mask_encoder.channels_last and conv.is_contiguous()
    assert not conv.is_contiguous(memory_format=torch.channels_last)
    fast = net.eval().for_inference().mask_encoder
    assert fast.channels_last
    assert fast.backbone.layer1[0].conv1.weight.is_contiguous(memory_format=torch.channels_last)


def _grads(net, mask, points, cam_q):
    net.zero_grad(set_to_none=True)
    dt, dq = net(mask, points, cam_q)
    (dt.square().sum() + (dq * torch.arange(1.0, 5.0)).sum()).backward()
    return (dt, dq), {n: p.grad.clone() for n, p in net.named_parameters() if p.grad is not None}


@pytest.mark.parametrize("encoders", sorted(ENCODER_SETS))
def test_fused_training_batchnorm_is_plain_batchnorm_in_float64(encoders):
    """The training-mode moment paths (pointnet2.linear_bn_train, grouped_moments, the max before
    the affine) compute torch's Conv -> BatchNorm -> ReLU -> max: in float64 the outputs, every
    parameter's gradient and the running statistics agree to rounding."""
    import copy

    from pipeline.model.pointnet2 import plain_batchnorm

    torch.manual_seed(0)
    net = build_model(ModelConfig(**TINY, point_encoders=encoders))
    _randomise_bn(net, 3)  # negative BatchNorm weights: those channels pool their minimum
    net = net.double().train()
    ref = copy.deepcopy(net)
    mask, points = (t.double() for t in _inputs(2))
    out, grads = _grads(net, mask, points, CAM_Q.double())
    with plain_batchnorm():
        out_ref, grads_ref = _grads(ref, mask, points, CAM_Q.double())
    for a, b in zip(out, out_ref, strict=True):
        assert torch.allclose(a, b, atol=1e-10)
    assert grads.keys() == grads_ref.keys()
    for name, g in grads.items():
        assert torch.allclose(g, grads_ref[name], atol=1e-9), name
    for (name, a), b in zip(net.state_dict().items(), ref.state_dict().values(), strict=True):
        assert torch.allclose(a.double(), b.double(), atol=1e-10), name


def test_fused_training_batchnorm_is_as_accurate_as_torch_batchnorm():
    """In float32, at the default model size on an object-like cloud, the fused paths' gradients
    are as close to the float64 truth as torch's own BatchNorm's (the one-pass moments could
    lose digits where a channel's mean dwarfs its spread; within 2x of torch's error, they do
    not)."""
    import copy

    from pipeline.model.pointnet2 import plain_batchnorm

    g = torch.Generator().manual_seed(0)
    n = 8
    mask = (torch.rand(n, 1, 96, 96, generator=g) > 0.8).float()
    box = torch.tensor([0.06, 0.04, 0.03])
    points = torch.rand(n, 1024, 3, generator=g) * box + torch.tensor([0.0, 0.0, 0.45])
    cam_q = CAM_Q[:1].expand(n, 4)
    torch.manual_seed(0)
    net = build_model(ModelConfig()).train()
    with plain_batchnorm():
        _, truth = _grads(
            copy.deepcopy(net).double(), mask.double(), points.double(), cam_q.double()
        )
        _, plain = _grads(copy.deepcopy(net), mask, points, cam_q)
    _, fused = _grads(net, mask, points, cam_q)
    for name, t in truth.items():
        scale = t.abs().max()
        err_fused = (fused[name].double() - t).abs().max() / scale
        err_plain = (plain[name].double() - t).abs().max() / scale
        assert err_fused <= 2 * err_plain + 1e-5, (name, float(err_fused), float(err_plain))


@pytest.mark.parametrize("channels", [[3 + 6, 12], [3 + 6, 12, 10, 14], [3, 12, 16]])
def test_fused_pool_grouped_gradients_match_the_grouped_tensor(channels):
    import copy

    from pipeline.model.pointnet2 import plain_batchnorm

    g = torch.Generator().manual_seed(6)
    mlp = shared_mlp(channels)
    _randomise_bn(mlp, 4)
    ref = copy.deepcopy(mlp)
    xyz = torch.rand(2, 40, 3, generator=g).requires_grad_()
    centres = gather_points(xyz.detach(), farthest_point_sample(xyz.detach(), 8))
    c = channels[0] - 3
    feats = torch.randn(2, 40, c, generator=g).requires_grad_() if c else None
    nbr = ball_query(xyz.detach(), centres, 0.4, 6)
    weights = torch.randn(2, 8, channels[-1], generator=g)
    inputs = [xyz] + ([feats] if c else [])

    def run(m):
        y = m.pool_grouped(xyz, centres, 0.4, feats, nbr)
        return y, torch.autograd.grad((y * weights).sum(), inputs + list(m.parameters()))

    y, grads = run(mlp)
    with plain_batchnorm():
        y_ref, grads_ref = run(ref)
    assert torch.allclose(y, y_ref, atol=1e-5)
    for a, b in zip(grads, grads_ref, strict=True):
        assert torch.allclose(a, b, atol=1e-4 * b.abs().max().clamp_min(1e-3))
