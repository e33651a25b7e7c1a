"""Loss of paper Eq. 3: sign invariance, exact zero, finite gradients at the clamp."""

from __future__ import annotations

import math

import torch

from pipeline.model.loss import geodesic_angle, mvp_loss, rotation_loss, translation_loss


def _rand_quats(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.nn.functional.normalize(
        torch.randn(n, 4, generator=g, dtype=torch.float64), dim=-1
    )


def test_loss_zero_for_equal_and_opposite_sign_quaternions():
    q = _rand_quats(5)
    t = torch.randn(5, 3, dtype=torch.float64)
    for q_hat in (q, -q):
        loss, parts = mvp_loss(t.clone(), q_hat, t, q, lambda_rot=1.0)
        assert abs(float(loss)) < 1e-9
        assert parts["loss_trans"] == 0.0


def test_rotation_loss_is_the_geodesic_angle():
    q = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    q90 = torch.tensor(
        [[math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]], dtype=torch.float64
    )
    assert math.isclose(float(geodesic_angle(q90, q)), math.pi / 2, rel_tol=1e-9)
    assert math.isclose(float(rotation_loss(q90, q)), math.pi / 2, abs_tol=3e-3)
    assert math.isclose(float(rotation_loss(-q90, q)), float(rotation_loss(q90, q)), rel_tol=1e-12)


def test_translation_loss_is_mean_squared_norm():
    t_hat = torch.tensor([[1.0, 2.0, 2.0], [0.0, 0.0, 0.0]])
    assert float(translation_loss(t_hat, torch.zeros(2, 3))) == 4.5


def test_gradient_finite_at_and_near_the_clamp():
    q = _rand_quats(4, seed=1)
    near = torch.nn.functional.normalize(q + 1e-4 * _rand_quats(4, seed=2), dim=-1)
    for start in (q.clone(), -q.clone(), near):
        q_hat = start.clone().requires_grad_(True)
        rotation_loss(q_hat, q).backward()
        assert torch.isfinite(q_hat.grad).all()


def test_gradient_points_toward_the_target():
    q = _rand_quats(3, seed=3)
    q_hat = _rand_quats(3, seed=4).requires_grad_(True)
    before = rotation_loss(q_hat, q)
    before.backward()
    with torch.no_grad():
        stepped = torch.nn.functional.normalize(q_hat - 1e-2 * q_hat.grad, dim=-1)
    assert float(rotation_loss(stepped, q)) < float(before.detach())
