"""The annotation-free focal length (fitting.focal): the focal at which one body explains
both views best."""

import numpy as np
import pytest

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.fitting.fitter import observations_from_scene
from mirror_pose_ros.fitting.focal import focal_by_fit
from mirror_pose_ros.geometry.vanishing import estimate_vanishing_point, mirror_correspondences
from mirror_pose_ros.synth.scene import make_scene, NoiseConfig

EXACT = NoiseConfig(sigma_px=0.0, drop=0.0, occluded_drop=0.0, outliers=0.0, swap=0.0)


@pytest.fixture(scope='module')
def exact_clip(body_model):
    s = make_scene(body_model, np.random.default_rng(11), frames=10, motion='squat',
                   noise=EXACT)
    a, b, w = mirror_correspondences(s.kp2d, s.mirror_kp2d, kpfmt.FLIP['body25'])
    return s, observations_from_scene(s), estimate_vanishing_point(a, b, w).v


def test_focal_from_a_warm_started_clip_fit(body_model, exact_clip):
    s, obs, v0 = exact_clip
    f, info = focal_by_fit(body_model, obs, v0)
    # Exact keypoints: the cost is lowest near the true focal (the grid's steps are 24 %
    # apart; the parabola lands within a few per cent).
    assert info['frames'] == 10 and info['sequence'] is True
    costs = np.array(info['grid'])
    true = s.K[0, 0]
    nearest = int(np.argmin(np.abs(np.log(costs[:, 0] / true))))
    assert abs(int(np.argmin(costs[:, 1])) - nearest) <= 1
    assert abs(f - true) / true < 0.05


def test_focal_from_unrelated_images_uses_cold_fits(body_model, exact_clip):
    s, obs, v0 = exact_clip
    f, info = focal_by_fit(body_model, obs, v0, frames=4, sequence=False,
                           grid=(0.5, 0.77, 1.18))
    assert info['frames'] == 4 and not info['sequence'] and len(info['grid']) == 3
    assert min(info['grid'], key=lambda g: g[1])[0] == pytest.approx(0.77 * 1920)
    with pytest.raises(ValueError, match='no observations'):
        focal_by_fit(body_model, [], v0)
