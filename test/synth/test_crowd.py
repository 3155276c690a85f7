"""Synthetic crowds (synth/crowd.py) and pairing several people in them without IDs."""

import numpy as np

from mirror_pose_ros.detect.pairing import RoleTracker
from mirror_pose_ros.geometry.roles import FLIP25
from mirror_pose_ros.synth.crowd import make_crowd, score_pairing
from mirror_pose_ros.synth.scene import project_np


def test_a_crowd_is_people_and_their_reflections_in_one_mirror(body_model):
    crowd = make_crowd(body_model, np.random.default_rng(2), people=3, frames=20)
    s = crowd.scene
    assert crowd.kp3d.shape == (3, 20, 25, 3) == crowd.mirror_kp3d.shape
    # Every reflection point is its person's point mirrored: the midpoint on the plane.
    mid = 0.5 * (crowd.kp3d + crowd.mirror_kp3d[:, :, FLIP25])
    assert np.allclose(mid @ s.plane_normal, s.plane_offset, atol=1e-6)
    # Everyone stands in front of the mirror, and each detection is near its projection.
    assert ((crowd.kp3d @ s.plane_normal) - s.plane_offset).min() > 0.25
    for t in (0, 10, 19):
        for (k, view), kp in zip(crowd.truth[t], crowd.frames[t]):
            body = (crowd.kp3d if view == 0 else crowd.mirror_kp3d)[k, t]
            ok = kp[:, 2] > 0
            err = np.linalg.norm(kp[ok, :2] - project_np(body, s.K)[ok], axis=1)
            assert np.median(err) < 25


def test_three_people_paired_without_ids(body_model):
    crowd = make_crowd(body_model, np.random.default_rng(1), people=3, frames=60)
    tracker = RoleTracker()
    answers = [[(q.real, q.mirror, q.real_track) for q in tracker.update(f)]
               for f in crowd.frames]
    score = score_pairing(crowd, answers)
    assert score['pairable'] >= 150
    assert score['accuracy'] >= 0.98 and score['wrong'] <= 0.01 * score['pairable']
    assert score['id_switches'] <= 1


def test_a_reflection_sharing_under_4_joints_with_its_person_is_not_geometry_pairable(
        body_model):
    """score_pairing's pairable_common: a person-frame counts there only where the person
    and the reflection share 4+ joints (after the flip). Reflection of person 0 in frame 0
    cut down to the 3 joints the person shows first: pairable, not pairable_common; and a
    right answer for it counts in right, not in right_common."""
    import dataclasses
    crowd = make_crowd(body_model, np.random.default_rng(2), people=2, frames=2,
                       noise=None)
    frames = [[kp.copy() for kp in f] for f in crowd.frames]
    index = {tv: i for i, tv in enumerate(crowd.truth[0])}
    real, mirror = frames[0][index[(0, 0)]], frames[0][index[(0, 1)]]
    keep = np.nonzero((real[:, 2] > 0) & (mirror[FLIP25, 2] > 0))[0][:3]
    hidden = np.ones(25, bool)
    hidden[FLIP25[keep]] = False
    mirror[hidden, 2] = 0.0
    cut = dataclasses.replace(crowd, frames=frames)
    answer = [(index[(0, 0)], index[(0, 1)], 7)]
    score = score_pairing(cut, [answer, []])
    full = score_pairing(crowd, [answer, []])
    assert score['pairable'] == full['pairable'] == full['pairable_common'] == 4
    assert score['pairable_common'] == 3
    assert score['right'] == full['right'] == full['right_common'] == 1
    assert score['right_common'] == 0
