import numpy as np
import pytest

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.geometry.mirror import reflect_points
from mirror_pose_ros.synth.motions import MOTIONS, motion_sequence
from mirror_pose_ros.synth.scene import make_scene, make_scenes, NoiseConfig, project_np, \
    stature
from mirror_pose_ros.body.limits import body_pose_limits


@pytest.fixture(scope='module')
def scenes(body_model):
    return make_scenes(body_model, seed=11, sequences=4, frames=20)


def test_projections_and_exact_reflection(scenes):
    for s in scenes:
        assert np.allclose(project_np(s.kp3d, s.K), s.clean2d)
        mirrored = reflect_points(s.kp3d, s.plane_normal, s.plane_offset)[:, kpfmt.FLIP['body25']]
        assert np.allclose(mirrored, s.mirror_kp3d)
        assert np.allclose(project_np(s.mirror_kp3d, s.K), s.mirror_clean2d)


def test_scene_geometry_is_in_the_specified_ranges(scenes):
    for s in scenes:
        assert 1000 <= s.K[0, 0] <= 2200
        angle = np.degrees(np.arccos(abs(s.plane_normal[2])))
        assert 18 <= angle <= 72  # 20-70 deg, plus the camera's small pitch
        depth = np.linalg.norm(s.kp3d.mean(1), axis=-1)
        assert (1.4 < depth).all() and (depth < 5.6).all()
        for uv in (s.clean2d, s.mirror_clean2d):
            assert uv[..., 0].min() > 0 and uv[..., 0].max() < 1920
            assert uv[..., 1].min() > 0 and uv[..., 1].max() < 1080
        # The person is in front of the mirror, the camera too.
        assert ((s.kp3d @ s.plane_normal - s.plane_offset) > 0).all() and s.plane_offset < 0


def test_statures_spread_and_match_the_body(body_model, scenes):
    heights = [s.stature for s in scenes]
    assert all(1.49 <= h <= 1.96 for h in heights)
    assert np.allclose(stature(body_model, np.stack([s.betas for s in scenes])), heights)


def test_noise_statistics(body_model):
    rng = np.random.default_rng(5)
    s = make_scene(body_model, rng, frames=60, noise=NoiseConfig(outliers=0.0, swap=0.0))
    conf = s.kp2d[..., 2]
    assert 0.05 < (conf == 0).mean() < 0.2  # ~10% dropped
    vis = conf > 0
    err = np.linalg.norm(s.kp2d[..., :2] - s.clean2d, axis=-1)[vis]
    size = np.ptp(s.clean2d[..., 1], axis=1).mean()
    assert np.median(err) == pytest.approx(5.0 * size / 540 * 1.1774, rel=0.25)  # Rayleigh
    # Confidence is correlated with the error.
    assert np.corrcoef(err, conf[vis])[0, 1] < -0.3


def test_motions_respect_joint_limits():
    lo, hi = body_pose_limits()
    rng = np.random.default_rng(0)
    for name in MOTIONS:
        pose, lift = motion_sequence(name, 90, 30.0, rng)
        assert pose.shape == (90, 69) and (pose >= lo - 1e-12).all() and (pose <= hi + 1e-12).all()
        assert np.abs(np.diff(pose, axis=0)).max() < 0.2  # smooth at 30 fps
        assert (lift >= 0).all()


def test_every_seed_places_its_scenes(body_model):
    """Seed 2 once failed to place a long-focal scene: placement now redraws the focal."""
    for seed in (2, 5):
        scenes = make_scenes(body_model, seed=seed, sequences=4, frames=4)
        assert len(scenes) == 4


def test_correlated_jitter_holds_over_frames_with_the_same_spread(body_model):
    quiet = dict(outliers=0.0, swap=0.0, drop=0.0, occluded_drop=0.0)
    white, held = (make_scene(body_model, np.random.default_rng(5), frames=200,
                              noise=NoiseConfig(corr=c, **quiet)) for c in (0.0, 0.9))
    e0, e1 = (s.kp2d[..., :2] - s.clean2d for s in (white, held))   # (T, 25, 2)
    # the same placement and draws: only the jitter's order in time differs
    assert np.allclose(white.clean2d, held.clean2d)
    assert np.allclose(e0[0], e1[0])

    def lag1(e):  # frame-to-frame correlation of each keypoint's x error, averaged
        x = e[..., 0]
        z = (x - x.mean(0)) / x.std(0)
        return float(np.mean((z[1:] * z[:-1]).mean(0)))
    assert abs(lag1(e0)) < 0.1 and lag1(e1) == pytest.approx(0.9, abs=0.06)
    assert e1.std() == pytest.approx(e0.std(), rel=0.2)
