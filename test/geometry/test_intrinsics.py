import numpy as np
import pytest

from mirror_pose_ros.geometry.intrinsics import DegenerateGeometry, \
    focal_from_orthogonal_vps, intrinsics_from_three_vps, normal_from_vp

K = np.array([[1400.0, 0, 950.0], [0, 1400.0, 530.0], [0, 0, 1]])


def _rotation(seed):
    q = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))[0]
    return q * np.sign(np.linalg.det(q))


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_focal_from_two_exact_orthogonal_vps(seed):
    r = _rotation(seed)
    v0, v1 = K @ r[:, 0], K @ r[:, 1]
    assert focal_from_orthogonal_vps(v0, v1, (950.0, 530.0)) == pytest.approx(1400.0, rel=1e-9)


@pytest.mark.parametrize('seed', [3, 4])
def test_K_from_three_exact_orthogonal_vps(seed):
    r = _rotation(seed)
    est = intrinsics_from_three_vps(*(K @ r[:, i] for i in range(3)))
    assert np.allclose(est, K, atol=1e-6)


def test_degenerate_configurations_are_refused():
    with pytest.raises(DegenerateGeometry, match='infinity'):
        focal_from_orthogonal_vps([1.0, 0.0, 0.0], K @ [0, 0.3, 1.0], (950, 530))
    # Two points on the same side of the centre: f^2 < 0.
    with pytest.raises(DegenerateGeometry, match='f\\^2'):
        focal_from_orthogonal_vps([2000.0, 530.0, 1.0], [3000.0, 530.0, 1.0], (950, 530))
    with pytest.raises(DegenerateGeometry, match='collinear'):
        intrinsics_from_three_vps([0, 0, 1.0], [100, 0, 1.0], [300, 0, 1.0])


def test_normal_from_vp_points_back_to_the_camera():
    n = np.array([0.5, 0.0, 0.8660254])
    est = normal_from_vp(K @ n, K)
    assert np.allclose(est, -n)
