import numpy as np
import pytest

from mirror_pose_ros.fitting import init as finit
from mirror_pose_ros.geometry.mirror import reflect_points

K = np.array([[1500.0, 0, 960], [0, 1500.0, 540], [0, 0, 1]])


def _project(p):
    uvw = p @ K.T
    return uvw[:, :2] / uvw[:, 2:]


def _scene(seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.normal(0, 0.4, size=(20, 3)) + [0.2, 0.1, 3.0]
    n = np.array([0.5, 0.1, -0.86])
    n /= np.linalg.norm(n)
    d = float((pts @ n).min() - 0.8)
    return pts, reflect_points(pts, n, d), n, d


def test_triangulation_with_mirror_is_exact_up_to_scale():
    pts, refl, n, d = _scene()
    X, d_est, residual = finit.triangulate_with_mirror(_project(pts), _project(refl), K, n)
    s = np.median(pts[:, 2]) / np.median(X[:, 2])
    assert np.allclose(s * X, pts, atol=1e-9)
    assert s * d_est == pytest.approx(d, abs=1e-9)
    assert residual < 1e-9


def test_vanishing_point_of_correspondences_gives_the_normal():
    pts, refl, n, _ = _scene(1)
    from mirror_pose_ros.geometry.intrinsics import normal_from_vp
    from mirror_pose_ros.geometry.vanishing import correspondence_lines, vanishing_point
    v0 = vanishing_point(correspondence_lines(_project(pts), _project(refl)))
    est = normal_from_vp(v0, K)
    assert abs(abs(est @ n) - 1.0) < 1e-9


def test_kabsch_recovers_a_rigid_motion():
    rng = np.random.default_rng(2)
    src = rng.normal(size=(8, 3))
    angle = 0.7
    rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0],
                    [0, 0, 1]])
    dst = src @ rot.T + [1.0, -2.0, 3.0]
    r, t = finit.kabsch(src, dst)
    assert np.allclose(r, rot, atol=1e-10) and np.allclose(t, [1.0, -2.0, 3.0], atol=1e-10)


def test_upright_hypotheses_face_the_camera_first():
    hyp = finit.upright_root_hypotheses()
    assert hyp.shape == (4, 3, 3)
    # Model +Y (up) maps to camera -Y; model +Z (forward) to camera -Z for yaw 0.
    assert np.allclose(hyp[0] @ [0, 1, 0], [0, -1, 0])
    assert np.allclose(hyp[0] @ [0, 0, 1], [0, 0, -1])
