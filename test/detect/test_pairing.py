"""Roles over time without IDs: order shuffled every frame, bursts of frames where a
detector fails as it does in fast motion and flips (heavy jitter, 40% of joints missed,
the whole body labelled left/right swapped)."""

import numpy as np
import pytest

from mirror_pose_ros.detect.pairing import Associator, RoleTracker, pair_clip
from mirror_pose_ros.geometry.roles import FLIP25, assign_roles
from mirror_pose_ros.synth.scene import NoiseConfig, make_scene

BURSTS = [(20, 40), (60, 72)]


def _corrupt(kp, rng):
    kp = kp.copy()
    h = np.ptp(kp[kp[:, 2] > 0, 1])
    kp[:, :2] += rng.normal(0, 0.06 * h, (25, 2))
    kp[rng.random(25) < 0.4, 2] = 0.0
    return kp[FLIP25] if rng.random() < 0.5 else kp


def _clip(body_model, seed):
    rng = np.random.default_rng(seed)
    scene = make_scene(body_model, rng, frames=90)
    frames, real_index = [], []
    for t in range(scene.frames):
        people = [scene.kp2d[t], scene.mirror_kp2d[t]]
        if any(a <= t < b for a, b in BURSTS):
            people = [_corrupt(p, rng) for p in people]
        order = rng.permutation(2)
        frames.append([people[i] for i in order])
        real_index.append(int(np.flatnonzero(order == 0)[0]))
    return frames, real_index


@pytest.mark.parametrize('seed', [0, 1, 5])
def test_roles_survive_bursts_that_break_single_frames(body_model, seed):
    frames, real = _clip(body_model, seed)
    # Frame by frame, the geometry alone pairs them in about half of the bursts' frames
    # (15-18 of 32; all 58 others) ...
    burst = [t for t in range(len(frames)) if any(a <= t < b for a, b in BURSTS)]
    single = sum(bool(r) and r[0].real == real[t]
                 for t, r in ((t, assign_roles(frames[t])) for t in burst))
    assert single < 0.75 * len(burst)
    # ... tracks and votes in all but a few (and never the wrong way round).
    out = pair_clip(frames)
    right = sum(p is not None and p.real == real[t] for t, p in enumerate(out))
    wrong = sum(p is not None and p.real != real[t] for t, p in enumerate(out))
    assert wrong == 0
    assert right >= 0.97 * len(frames)
    assert {p.cue for p in out if p is not None} == {'geometry', 'tracks'}


def test_live_tracker_with_the_detectors_track_ids(body_model):
    frames, real = _clip(body_model, 2)
    tracker = RoleTracker()
    ids = [[0, 1] if real[t] == 0 else [1, 0] for t in range(len(frames))]  # true tracks
    out = [tracker(f, i) for f, i in zip(frames, ids)]
    assert all(p is not None and p.real == real[t] for t, p in enumerate(out) if t >= 1)
    assert out[0] is not None and out[0].real == real[0]  # the first frame's geometry starts it


def test_a_wrong_start_is_voted_out(body_model):
    frames, real = _clip(body_model, 3)
    ids = [[0, 1] if real[t] == 0 else [1, 0] for t in range(len(frames))]
    tracker = RoleTracker()
    tracker.pairs[(0, 1)] = {'votes': -3.0, 'relabel': False, 'seen': 3}  # track 1 "real"
    out = [tracker(f, i) for f, i in zip(frames[:20], ids[:20])]
    assert out[0].real_track == 1                 # the prior holds a moment ...
    assert all(p.real_track == 0 for p in out[5:])  # ... until the frames outvote it


def test_associator_follows_people_through_a_swap_of_the_list():
    a = np.zeros((25, 3))
    a[:, 0], a[:, 1], a[:, 2] = np.arange(25) * 4.0, np.linspace(0, 400, 25), 1.0
    b = a.copy()
    b[:, 0] += 1000
    assoc = Associator()
    assert assoc([a, b]) == [0, 1]
    moved = [b + [15, 0, 0], a + [15, 0, 0]]
    assert assoc(moved) == [1, 0]
    assert assoc([moved[1] + [5000, 0, 0]]) == [2]  # far away: someone new


def test_one_ambiguous_frame_does_not_relabel_the_reflection(body_model):
    """A side-on squat (crowd seed 0, its first person alone): its first frame fits the
    whole-body relabelled reflection better than the detector's labels, though the
    generator never relabels. Taken as is, that cold start held a wrong basin for 40 frames
    (146 mm); until v0 is known the relabelling needs several frames' evidence."""
    from mirror_pose_ros.eval.crowd import alone
    from mirror_pose_ros.synth.crowd import make_crowd
    # (unoccluded: the scene as written, before synth/occlusion.py)
    crowd = alone(make_crowd(body_model, np.random.default_rng(0), people=3, frames=60,
                             noise=NoiseConfig(hidden_drop=0.0)), 0)
    first = assign_roles(crowd.frames[0])
    assert len(first) == 1 and first[0].mirror_relabelled  # the frame alone: relabelled
    tracker = RoleTracker()
    for t, frame in enumerate(crowd.frames):
        for p in tracker.update(frame):
            assert crowd.truth[t][p.real] == (0, 0) and crowd.truth[t][p.mirror] == (0, 1)
            assert np.array_equal(p.mirror_kp, frame[p.mirror]), t  # the detector's labels

