import numpy as np
import pytest

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.eval import metrics


def _pose(seed=0, frames=3):
    rng = np.random.default_rng(seed)
    kp = rng.normal(0, 0.3, size=(frames, 25, 3))
    kp[..., 2] += 3.0
    return kp


def test_mpjpe_of_one_displaced_joint_by_hand():
    gt = _pose()
    pred = gt.copy()
    pred[:, kpfmt.BODY25.index('left_wrist')] += [0.0, 0.015, 0.0]  # 15 mm, one of 15
    assert np.allclose(metrics.mpjpe(pred, gt), 1.0)


def test_mpjpe_ignores_root_translation_mrpe_measures_it():
    gt = _pose(1)
    pred = gt + [0.03, 0.0, 0.04]  # 50 mm
    assert np.allclose(metrics.mpjpe(pred, gt), 0.0, atol=1e-9)
    assert np.allclose(metrics.mrpe(pred, gt), 50.0)


def test_pa_mpjpe_ignores_similarity_transforms():
    gt = _pose(2)
    a = 0.4
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    pred = 1.3 * gt @ rot.T + [1.0, 2.0, 3.0]
    assert np.allclose(metrics.pa_mpjpe(pred, gt), 0.0, atol=1e-9)
    assert metrics.mpjpe(pred, gt).min() > 10.0


def test_scale_aligned_mrpe_removes_one_global_scale():
    gt = _pose(3, frames=5)
    pred = 0.9 * gt  # person, mirror and depth all scaled about the camera centre
    assert metrics.mrpe(pred, gt).mean() > 200.0
    assert np.allclose(metrics.scale_aligned_mrpe(pred, gt), 0.0, atol=1e-9)


def test_n_mpjpe_removes_one_scale_per_sequence_not_per_frame():
    gt = _pose(4, frames=4)
    pred = 0.9 * gt + [0.1, 0.0, 0.2]  # a short stature guess: every offset 10% shorter
    assert metrics.mpjpe(pred, gt).mean() > 20.0
    assert np.allclose(metrics.n_mpjpe(pred, gt), 0.0, atol=1e-9)
    # Two frames at different scales: one scale cannot fit both. By hand: root-aligned
    # offsets p and 2p against g = p give s = (1 + 2) / (1 + 4) = 0.6: errors 0.4 and 0.2
    # of the mean offset length.
    one = gt[:1]
    pred2 = np.concatenate([one, 2.0 * one - metrics.root_of(one)[:, None, :]])
    gt2 = np.concatenate([one, one])
    lengths = 1000.0 * np.linalg.norm(metrics.body15(one) - metrics.root_of(one)[:, None, :],
                                      axis=-1).mean()
    assert np.allclose(metrics.n_mpjpe(pred2, gt2), [0.4 * lengths, 0.2 * lengths])


def test_normal_angle_and_offset():
    assert metrics.normal_angle_deg([1, 0, 0], [0, 1, 0]) == pytest.approx(90.0)
    assert metrics.normal_angle_deg([1, 0, 0], [-1, 0, 0]) == pytest.approx(0.0)
    assert metrics.normal_angle_deg([1, 1, 0], [1, 0, 0]) == pytest.approx(45.0)
    assert metrics.plane_offset_mm([0, 0, -1], 2.0, [0, 0, 1], -2.01) == pytest.approx(10.0)


def test_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match='equal'):
        metrics.mpjpe(np.zeros((2, 25, 3)), np.zeros((3, 25, 3)))
