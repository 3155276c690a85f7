import math

import numpy as np
import pytest
import torch

from mirror_pose_ros.body.lbs import batch_rodrigues
from mirror_pose_ros.geometry.mirror import householder, matrix_to_axis_angle, MirrorPlane, \
    reflect_points


def test_reflect_point_across_plane_x_equals_one():
    out = reflect_points(np.array([[3.0, 2.0, -1.0]]), np.array([1.0, 0.0, 0.0]), 1.0)
    assert np.allclose(out, [[-1.0, 2.0, -1.0]])


@pytest.mark.parametrize('batch', [1, 4])
def test_reflection_is_an_involution_torch(batch):
    pts = torch.randn(batch, 7, 3, dtype=torch.float64)
    n = torch.nn.functional.normalize(torch.randn(batch, 3, dtype=torch.float64), dim=-1)
    d = torch.randn(batch, dtype=torch.float64)
    once = reflect_points(pts, n, d)
    assert torch.allclose(reflect_points(once, n, d), pts, atol=1e-12)
    # Midpoints lie on the plane, segments are parallel to n.
    mid = 0.5 * (once + pts)
    assert torch.allclose((mid * n[:, None]).sum(-1), d[:, None].expand(-1, 7), atol=1e-12)


def test_householder_is_a_reflection():
    n = np.array([0.0, 0.6, 0.8])
    h = householder(n)
    assert np.allclose(h @ n, -n)
    # Vectors in the plane are kept (-I also flips n, but not these), and H is an involution.
    for v in ([1.0, 0.0, 0.0], [0.0, 0.8, -0.6]):
        assert np.allclose(h @ np.array(v), v)
    assert np.allclose(h @ h, np.eye(3))
    assert np.isclose(np.linalg.det(h), -1.0)


@pytest.mark.parametrize('angle', [0.0, 1e-5, 0.5, 2.0, math.pi - 1e-4, math.pi])
def test_matrix_to_axis_angle_inverts_rodrigues(angle):
    axis = torch.tensor([[0.3, -0.5, 0.81]], dtype=torch.float64)
    aa = torch.nn.functional.normalize(axis, dim=-1) * angle
    back = matrix_to_axis_angle(batch_rodrigues(aa))
    assert torch.allclose(batch_rodrigues(back), batch_rodrigues(aa), atol=1e-7)


def test_mirror_plane_validates_and_normalizes():
    plane = MirrorPlane([0.0, 0.0, -2.0], -3.0)  # -2 z = -3: the plane z = 1.5
    assert np.allclose(plane.normal, [0, 0, -1])
    assert np.isclose(plane.offset, -1.5)
    assert np.allclose(plane.reflect([[0.0, 0.0, 0.0]]), [[0.0, 0.0, 3.0]])
    with pytest.raises(ValueError, match='offset'):
        MirrorPlane([0.0, 0.0, 1.0], np.inf)
    with pytest.raises(ValueError, match='non-zero'):
        MirrorPlane([0.0, 0.0, 0.0], 1.0)
    with pytest.raises(ValueError, match='finite'):
        MirrorPlane([np.nan, 0.0, 1.0], 1.0)
