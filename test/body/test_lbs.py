import math

import pytest
import torch

from mirror_pose_ros.body.lbs import batch_rigid_transform, batch_rodrigues, skin_points


def test_rodrigues_quarter_turn_about_z():
    r = batch_rodrigues(torch.tensor([[0.0, 0.0, math.pi / 2]], dtype=torch.float64))[0]
    expected = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
                            dtype=torch.float64)
    assert torch.allclose(r, expected, atol=1e-7)


def test_rodrigues_zero_is_identity():
    r = batch_rodrigues(torch.zeros(2, 3))
    assert torch.allclose(r, torch.eye(3).expand(2, 3, 3), atol=1e-6)


@pytest.mark.parametrize('batch', [1, 5])
def test_rodrigues_batch_is_orthonormal(batch):
    torch.manual_seed(batch)
    r = batch_rodrigues(2.0 * torch.randn(batch, 3, dtype=torch.float64))
    eye = torch.eye(3, dtype=torch.float64).expand(batch, 3, 3)
    assert r.shape == (batch, 3, 3)
    assert torch.allclose(r @ r.transpose(1, 2), eye, atol=1e-10)
    assert torch.allclose(torch.linalg.det(r), torch.ones(batch, dtype=torch.float64))


def test_rodrigues_rejects_bad_shape():
    with pytest.raises(ValueError, match=r'\(N, 3\)'):
        batch_rodrigues(torch.zeros(3))


def test_rodrigues_gradcheck():
    x = (0.7 * torch.randn(3, 3, dtype=torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(batch_rodrigues, (x,))


def test_rigid_transform_two_bone_arm_by_hand():
    # Shoulder at origin, elbow 1 m along +x; rotating the shoulder 90 deg about z puts
    # the elbow at (0, 1, 0), and a rest point at (2, 0, 0) skinned to the elbow at (0, 2, 0).
    joints = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]], dtype=torch.float64)
    rots = batch_rodrigues(torch.tensor([[0.0, 0.0, math.pi / 2], [0.0, 0.0, 0.0]],
                                        dtype=torch.float64)).view(1, 2, 3, 3)
    posed, rel = batch_rigid_transform(rots, joints, [-1, 0])
    assert torch.allclose(posed[0, 1], torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64),
                          atol=1e-7)
    pts = torch.tensor([[[2.0, 0.0, 0.0]]], dtype=torch.float64)
    out = skin_points(pts, torch.tensor([[0.0, 1.0]], dtype=torch.float64), rel)
    assert torch.allclose(out[0, 0], torch.tensor([0.0, 2.0, 0.0], dtype=torch.float64),
                          atol=1e-7)
