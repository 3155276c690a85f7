"""The crowd bench's per person-frame splits: by the angle between a person's and their
reflection's rays (eval/crowd.py ray_angles), by the reflection's detected keypoints
(mirror_seen)."""

import types

import numpy as np


def test_ray_angles_of_a_reflection_straight_behind_and_of_one_aside(body_model):
    """Seed 15's scene puts its person almost in line with their reflection (the rays to
    the two mid hips 1.0 deg apart), seed 1's not (17.5 deg, 10 frames); fits equal to the truth
    score 0 mm PA-MPJPE. One row per fitted person-frame; a person-frame without a fit
    has none."""
    from mirror_pose_ros.detect.pairing import RoleTracker
    from mirror_pose_ros.eval.crowd import ray_angles
    from mirror_pose_ros.synth.crowd import make_crowd
    for seed, angle in ((15, 1.0), (1, 17.5)):
        crowd = make_crowd(body_model, np.random.default_rng(seed), people=1, frames=10)
        tracker = RoleTracker()
        pairings = [tracker.update(f) for f in crowd.frames]
        fits = [{p.real_track: types.SimpleNamespace(keypoints=crowd.kp3d[0, t])
                 for p in answer} for t, answer in enumerate(pairings)]
        fits[-1] = {}
        rows = ray_angles(crowd, pairings, fits)
        assert len(rows) == sum(len(a) for a in pairings[:-1]) > 0
        assert np.allclose(rows[:, 0], angle, atol=0.1) and np.allclose(rows[:, 1], 0, atol=1e-6)


def test_mirror_seen_counts_the_reflections_detected_keypoints(body_model):
    """Seed 15 (one person, its reflection almost straight behind it): with occlusion its
    reflection is seen by a few keypoints, unoccluded by nearly all; fits equal to the
    truth score 0 mm."""
    from mirror_pose_ros.detect.pairing import RoleTracker
    from mirror_pose_ros.eval.crowd import mirror_seen
    from mirror_pose_ros.synth.crowd import make_crowd
    from mirror_pose_ros.synth.scene import NoiseConfig
    seen = {}
    for drop in (0.0, 1.0):
        crowd = make_crowd(body_model, np.random.default_rng(15), people=1, frames=10,
                           noise=NoiseConfig(hidden_drop=drop))
        tracker = RoleTracker()
        pairings = [tracker.update(f) for f in crowd.frames]
        fits = [{p.real_track: types.SimpleNamespace(keypoints=crowd.kp3d[0, t])
                 for p in answer} for t, answer in enumerate(pairings)]
        rows = mirror_seen(crowd, pairings, fits)
        assert len(rows) == sum(len(a) for a in pairings) > 0
        assert np.allclose(rows[:, 1], 0, atol=1e-6)
        seen[drop] = rows[:, 0].mean()
    assert seen[0.0] > 20 and seen[1.0] < 15


def test_layout_removes_one_scale_for_the_scene_not_one_per_person(body_model):
    """layout_mm: every person fitted exactly but the whole scene scaled by 1.2 about the
    camera centre (what one camera cannot see) scores 0; one person scaled by 1.2 and the
    other not scores the hips' misplacement (each ~0.6 m at 3-5 m: over 100 mm)."""
    from mirror_pose_ros.detect.pairing import RoleTracker
    from mirror_pose_ros.eval.crowd import score_crowd
    from mirror_pose_ros.synth.crowd import make_crowd
    from mirror_pose_ros.synth.scene import NoiseConfig
    crowd = make_crowd(body_model, np.random.default_rng(2), people=2, frames=10,
                       noise=NoiseConfig(hidden_drop=0.0))
    tracker = RoleTracker()
    pairings = [tracker.update(f) for f in crowd.frames]

    def fits(scales):
        return [{p.real_track: types.SimpleNamespace(
            keypoints=scales[crowd.truth[t][p.real][0]] * crowd.kp3d[
                crowd.truth[t][p.real][0], t],
            extras={}, plane_normal=crowd.scene.plane_normal) for p in answer}
            for t, answer in enumerate(pairings)]
    whole = score_crowd(crowd, pairings, fits({0: 1.2, 1: 1.2}))
    one = score_crowd(crowd, pairings, fits({0: 1.0, 1: 1.2}))
    assert whole['tracks'] == one['tracks'] == 2
    assert whole['layout_mm'] < 1e-6 and whole['mpjpe_mm'] > 10.0  # (bodies 20% too big)
    assert one['layout_mm'] > 100.0


def test_offline_crowd_fits_are_smoothed_and_closer(body_model):
    """run_crowd(offline=True): the same pairing, every track smoothed (fitting/smoother.py);
    per-person PA-MPJPE lower than the live pass's on a 3-person crowd."""
    from mirror_pose_ros.eval.crowd import run_crowd, score_crowd
    from mirror_pose_ros.synth.crowd import make_crowd
    crowd = make_crowd(body_model, np.random.default_rng(0), people=3, frames=30)
    live = run_crowd(body_model, crowd)
    offline = run_crowd(body_model, crowd, offline=True)
    assert [[(p.real, p.mirror) for p in a] for a in live[0]] == \
        [[(p.real, p.mirror) for p in a] for a in offline[0]]
    assert all(set(a) == set(b) for a, b in zip(live[1], offline[1]))
    # (a frame whose track has no neighbouring frame is left as fitted)
    assert np.mean([r.extras.get('smoothed', False) for f in offline[1]
                    for r in f.values()]) > 0.9
    pa_live = score_crowd(crowd, live[0], live[1])['pa_mpjpe_mm']
    pa_off = score_crowd(crowd, offline[0], offline[1])['pa_mpjpe_mm']
    assert pa_off < 0.9 * pa_live, (pa_live, pa_off)
