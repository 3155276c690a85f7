import math

import pytest
import torch

from mirror_pose_ros.fitting import losses
from mirror_pose_ros.fitting import residuals
from mirror_pose_ros.geometry.mirror import reflect_points


def test_gmof_known_values():
    x = torch.tensor([0.0, 2.0, 1e6])
    out = losses.gmof(x, 2.0)
    assert out[0] == 0.0
    assert out[1] == pytest.approx(2.0)  # sigma^2 x^2 / (2 sigma^2) = sigma^2 / 2
    assert out[2] == pytest.approx(4.0, rel=1e-6)  # saturates at sigma^2


def test_reprojection_loss_by_hand():
    pred = torch.tensor([[[10.0, 0.0], [0.0, 0.0]]])
    obs = torch.tensor([[[13.0, 4.0, 0.5], [100.0, 100.0, 0.0]]])
    # residual (3, 4) px, scale 1, sigma 1e6 (quadratic): 0.5 * (9 + 16); the second
    # keypoint has confidence 0.
    val = losses.reprojection_loss(pred, obs, torch.tensor([1.0]), 1e6)
    assert val.item() == pytest.approx(12.5, rel=1e-5)


def test_joint_limit_loss_by_hand():
    pose = torch.tensor([[0.5, -2.0, 0.0]])
    lo, hi = torch.tensor([-1.0, -1.0, -1.0]), torch.tensor([0.2, 1.0, 1.0])
    assert losses.joint_limit_loss(pose, lo, hi).item() == pytest.approx(0.3 ** 2 + 1.0)


def _exact_reflection(seed=0):
    g = torch.Generator().manual_seed(seed)
    joints = torch.randn(2, 24, 3, generator=g, dtype=torch.float64) * 0.4
    joints[..., 2] += 3.0
    n = torch.tensor([0.6, 0.0, -0.8], dtype=torch.float64)
    return joints, reflect_points(joints, n, -2.0), n


def test_mirror_symmetry_loss_zero_for_exact_reflection_positive_when_perturbed():
    joints, mirrored, _ = _exact_reflection()
    assert losses.mirror_symmetry_loss(joints, mirrored).max() < 1e-5  # eps of the norm
    bent = mirrored.clone()
    bent[:, 5] += torch.tensor([0.0, 0.1, 0.0], dtype=torch.float64)
    assert (losses.mirror_symmetry_loss(joints, bent) > 1e-3).all()


def test_mirror_symmetry_loss_two_segments_by_hand():
    # Two segments along x and along y, midpoints both at the origin plane x = 0...
    joints = torch.tensor([[[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]], dtype=torch.float64)
    mirrored = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]], dtype=torch.float64)
    # pairs (0,1), (1,0): |n0 x n1| = 1, coplanarity 0; diagonal 0; mean over 4 entries.
    assert losses.mirror_symmetry_loss(joints, mirrored).item() == pytest.approx(0.5, abs=1e-5)


def test_mirror_normal_loss():
    joints, mirrored, n = _exact_reflection(1)
    assert losses.mirror_normal_loss(n, joints, mirrored).max() < 1e-5
    perpendicular = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    assert losses.mirror_normal_loss(perpendicular, joints, mirrored).min() == \
        pytest.approx(1.0, abs=1e-5)


def test_residual_forms_square_to_the_losses():
    joints, mirrored, n = _exact_reflection(2)
    mirrored = mirrored + 0.05 * torch.randn_like(mirrored)
    r = residuals.mirror_symmetry(joints, mirrored, 7.0)
    expected = 7.0 * losses.mirror_symmetry_loss(joints, mirrored)
    assert (r ** 2).sum(1) == pytest.approx(expected, rel=1e-3)
    r = residuals.mirror_normal(n, joints, mirrored, 3.0)
    expected = 3.0 * losses.mirror_normal_loss(n, joints, mirrored)
    assert (r ** 2).sum(1) == pytest.approx(expected, rel=1e-3)
    pred = torch.randn(2, 25, 2, dtype=torch.float64) * 50
    obs = torch.cat([torch.randn(2, 25, 2, dtype=torch.float64) * 50,
                     torch.rand(2, 25, 1, dtype=torch.float64)], -1)
    scale = torch.tensor([0.5, 2.0], dtype=torch.float64)
    r = residuals.reprojection(pred, obs, scale, 30.0)
    expected = losses.reprojection_loss(pred, obs, scale, 30.0)
    assert (r ** 2).sum(1) == pytest.approx(expected, rel=1e-9)


def test_mirror_symmetry_loss_gradcheck():
    joints, mirrored, _ = _exact_reflection(3)
    mirrored = (mirrored + 0.1 * torch.randn_like(mirrored)).requires_grad_()
    assert torch.autograd.gradcheck(lambda m: losses.mirror_symmetry_loss(joints[:, :6],
                                                                          m[:, :6]),
                                    (mirrored,), eps=1e-6, atol=1e-4)


@pytest.mark.parametrize('batch', [1, 3])
def test_losses_are_batched(batch):
    joints = torch.randn(batch, 10, 3, dtype=torch.float64)
    mirrored = joints + torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    assert losses.mirror_symmetry_loss(joints, mirrored).shape == (batch,)
    n = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    assert losses.mirror_normal_loss(n, joints, mirrored).shape == (batch,)
    assert math.isclose(float(losses.mirror_normal_loss(n, joints, mirrored).max()), 0.0,
                        abs_tol=1e-5)
