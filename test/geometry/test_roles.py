import numpy as np
import pytest

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.geometry.roles import FLIP25, assign_roles, assign_roles_sequence, \
    mirror_in_detector_labels, pair_score, pair_scores_at
from mirror_pose_ros.geometry.vanishing import estimate_vanishing_point, mirror_correspondences
from mirror_pose_ros.synth.scene import make_scenes


@pytest.fixture(scope='module')
def scenes(body_model):
    return make_scenes(body_model, seed=21, sequences=4, frames=25)


def _swap_one_limb(kp, rng):
    kp = kp.copy()
    part = rng.choice(['wrist', 'elbow', 'knee', 'ankle'])
    a, b = kpfmt.BODY25.index('left_' + part), kpfmt.BODY25.index('right_' + part)
    kp[[a, b]] = kp[[b, a]]
    return kp


def _frames_with_swaps(s, rng):
    """Frames of a scene, shuffled, one detector swap in every third frame."""
    out = []
    for t in range(s.frames):
        real, mirror = s.kp2d[t], s.mirror_kp2d[t]
        if t % 3 == 0:
            if t % 2:
                real = _swap_one_limb(real, rng)
            else:
                mirror = _swap_one_limb(mirror, rng)
        order = rng.permutation(2)
        out.append((order, [[real, mirror][i] for i in order]))
    return out


def _correct(order, roles):
    return len(roles) == 1 and order[roles[0].real] == 0 and order[roles[0].mirror] == 1 \
        and not roles[0].mirror_relabelled


def test_roles_over_a_sequence_reach_99_percent(scenes):
    """Static camera and mirror: v0 from all frames, then every frame against it."""
    rng = np.random.default_rng(1)
    total = correct = 0
    for s in scenes:
        frames = _frames_with_swaps(s, rng)
        roles, v0 = assign_roles_sequence([people for _, people in frames])
        assert v0 is not None
        correct += sum(_correct(order, r) for (order, _), r in zip(frames, roles))
        total += len(frames)
    assert correct / total >= 0.99


@pytest.mark.parametrize('with_v0, floor', [(False, 0.7), (True, 0.99)])
def test_roles_on_constructed_scenes(scenes, with_v0, floor):
    """Frame by frame. Without any v0 (one image, nothing accumulated) the cues are weak:
    77-83% measured on these scenes; the pipeline accumulates v0 over frames."""
    rng = np.random.default_rng(0)
    total = correct = 0
    for s in scenes:
        v0 = None
        if with_v0:
            a, b, w = mirror_correspondences(s.kp2d, s.mirror_kp2d, kpfmt.FLIP['body25'])
            v0 = estimate_vanishing_point(a, b, w).v
        for t in range(s.frames):
            real, mirror = s.kp2d[t], s.mirror_kp2d[t]
            if t % 3 == 0:  # one detector swap in one of the two people
                if t % 2:
                    real = _swap_one_limb(real, rng)
                else:
                    mirror = _swap_one_limb(mirror, rng)
            people = [real, mirror]
            order = rng.permutation(2)
            shuffled = [people[i] for i in order]
            roles = assign_roles(shuffled, v0=v0)
            total += 1
            if len(roles) == 1 and order[roles[0].real] == 0 and order[roles[0].mirror] == 1 \
                    and not roles[0].mirror_relabelled:
                correct += 1
    assert correct / total >= floor


def test_unrelated_people_are_not_paired(scenes):
    """Against the mirror's v0, a person and another scene's reflection do not pair."""
    a, b = scenes[0], scenes[1]
    pa, pb, w = mirror_correspondences(a.kp2d, a.mirror_kp2d, kpfmt.FLIP['body25'])
    v0 = estimate_vanishing_point(pa, pb, w).v
    assert assign_roles([a.kp2d[5], b.mirror_kp2d[9]], v0=v0) == []
    assert len(assign_roles([a.kp2d[5], a.mirror_kp2d[5]], v0=v0)) == 1


def test_three_people_pairs_the_right_two(scenes):
    """With the mirror's v0 known, a third person (not reflected) is left unpaired."""
    s, other = scenes[2], scenes[3]
    a, b, w = mirror_correspondences(s.kp2d, s.mirror_kp2d, kpfmt.FLIP['body25'])
    v0 = estimate_vanishing_point(a, b, w).v
    people = [other.kp2d[4], s.mirror_kp2d[4], s.kp2d[4]]
    roles = assign_roles(people, v0=v0)
    assert len(roles) == 1 and (roles[0].real, roles[0].mirror) == (2, 1)


def test_relabelled_reflection_is_detected(scenes):
    s = scenes[0]
    # A reflection labelled like a real person (left/right as if seen from behind).
    relabelled = s.mirror_kp2d[7][kpfmt.FLIP['body25']]
    roles = assign_roles([s.kp2d[7], relabelled])
    assert len(roles) == 1 and roles[0].mirror_relabelled
    fixed = mirror_in_detector_labels(roles[0], [s.kp2d[7], relabelled])
    assert np.allclose(fixed, s.mirror_kp2d[7])


def test_every_pairs_score_at_once_is_each_pairs_score(scenes):
    """pair_scores_at (all pairs of a frame at one v0, vectorized) gives pair_score's
    number for each pair, inf for too few correspondences; the true pair scores lowest."""
    s, other = scenes[2], scenes[3]
    a, b, w = mirror_correspondences(s.kp2d, s.mirror_kp2d, kpfmt.FLIP['body25'])
    v0 = estimate_vanishing_point(a, b, w).v
    hidden = s.kp2d[4].copy()
    hidden[4:, 2] = 0  # 4 joints left: too few against a reflection seen by some of them
    people = [other.kp2d[4], s.mirror_kp2d[4], s.kp2d[4], hidden]
    at = pair_scores_at(people, FLIP25, v0)
    for i in range(4):
        for j in range(4):
            want = pair_score(people[i], people[j], FLIP25, v0)[0] if i < j else np.inf
            assert (np.isinf(want) and np.isinf(at[i, j])) or \
                abs(at[i, j] - want) < 1e-9 * max(want, 1.0), (i, j, at[i, j], want)
    assert np.isinf(at[1, 3])  # (the 4 joints left are not all seen in the reflection)
    assert at[1, 2] < 0.1 * min(at[0, 1], at[0, 2])
