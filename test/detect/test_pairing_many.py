"""Several people before one mirror (issue 17's first room): every person paired with
their own reflection, from the geometry and tracks alone. Hand-built scenes: one synthetic
scene's body, copied beside itself in 3D (same camera, same mirror), each copy 17 frames
apart in its motion (people do not move in step), reflected in the mirror and projected,
3 px of noise."""

import numpy as np
import pytest

from mirror_pose_ros.detect.pairing import RoleTracker
from mirror_pose_ros.geometry.mirror import reflect_points
from mirror_pose_ros.geometry.roles import FLIP25
from mirror_pose_ros.synth.scene import NoiseConfig, make_scene, project_np


@pytest.fixture(scope='module')
def base(body_model):
    return make_scene(body_model, np.random.default_rng(4), frames=60)


def _views(scene, offsets, rng):
    """Per frame, per copy k: (person (25, 3), reflection (25, 3)) of the body moved by
    offsets[k](t) (metres, camera frame)."""
    out = []
    for t in range(scene.frames):
        frame = []
        for k, off in enumerate(offsets):
            s = (t + 17 * k) % scene.frames
            p3 = scene.kp3d[s] - scene.kp3d[s].mean(0) + scene.kp3d[t].mean(0) + off(t)
            m3 = reflect_points(p3, scene.plane_normal, scene.plane_offset)[FLIP25]
            views = []
            for pts in (p3, m3):
                uv = project_np(pts, scene.K) + rng.normal(0, 3.0, (25, 2))
                views.append(np.c_[uv, np.ones(25)])
            frame.append(tuple(views))
        out.append(frame)
    return out


def _along(scene):
    up, n = np.asarray(scene.up), np.asarray(scene.plane_normal)
    u = np.cross(n, up)
    return u / np.linalg.norm(u), n


def _run(frames, keep, rng):
    """Shuffle what is kept of each frame, track, and count right and wrong pairings.
    keep: which (copy, view) entries are in view. Returns (right, wrong, unpaired truths)."""
    tracker = RoleTracker()
    right = wrong = 0
    unpaired = []
    for frame in frames:
        items = [(k, v, frame[k][v]) for k, v in keep]
        order = rng.permutation(len(items))
        items = [items[i] for i in order]
        pairs = tracker.update([kp for _, _, kp in items])
        for p in pairs:
            (kr, vr, _), (km, vm, _) = items[p.real], items[p.mirror]
            ok = kr == km and vr == 0 and vm == 1
            right += ok
            wrong += not ok
        unpaired.append(sorted((items[i][0], items[i][1]) for i in tracker.unpaired))
    return right, wrong, unpaired


def test_two_people_two_reflections(base):
    rng = np.random.default_rng(0)
    u, n = _along(base)
    frames = _views(base, [lambda t: 0 * u, lambda t: 0.9 * u], rng)
    right, wrong, unpaired = _run(frames, [(0, 0), (0, 1), (1, 0), (1, 1)], rng)
    assert wrong == 0
    assert right >= 0.98 * 2 * base.frames
    assert all(not u for u in unpaired[2:])


def test_a_person_without_reflection_and_a_reflection_without_person(base):
    rng = np.random.default_rng(1)
    u, n = _along(base)
    frames = _views(base, [lambda t: 0 * u, lambda t: 0.9 * u, lambda t: -0.9 * u], rng)
    # copy 1's reflection is out of view, and copy 2's person
    right, wrong, unpaired = _run(frames, [(0, 0), (0, 1), (1, 0), (2, 1)], rng)
    assert wrong == 0 and right >= 0.98 * base.frames
    assert all(u == [(1, 0), (2, 1)] for u in unpaired[2:])  # reported, not dropped


def test_two_people_crossing(base):
    """Copy 1 walks across copy 0, half a metre farther from the mirror's plane, from
    1.2 m on one side to 1.2 m on the other in 2 s: in the image they overlap midway."""
    rng = np.random.default_rng(2)
    u, n = _along(base)
    frames = _views(base, [lambda t: 0 * u,
                           lambda t: (1.2 - 2.4 * t / 59) * u + 0.5 * n], rng)
    right, wrong, _ = _run(frames, [(0, 0), (0, 1), (1, 0), (1, 1)], rng)
    assert wrong == 0
    assert right >= 0.9 * 2 * base.frames


def _few_joints(frames, k, joints):
    """Copy k's reflection seen by its ``joints`` (BODY_25 indices, detector labels) only:
    the others missed (confidence 0), in every frame."""
    out = []
    for frame in frames:
        frame = list(frame)
        person, mirror = frame[k]
        m = mirror.copy()
        hide = np.ones(25, bool)
        hide[joints] = False
        m[hide] = 0.0
        frame[k] = (person, m)
        out.append(frame)
    return out


def test_a_reflection_that_shares_three_joints_with_its_person_is_paired(base):
    """Copy 1's reflection shows 6 keypoints in every frame, 3 of them joints its person
    shows too (the reflection's right wrist, elbow and shoulder are the person's left
    ones; its left leg is the person's right, hidden): the geometric test needs 4 common
    joints, and the pair was never established (before: paired in no frame). With v0
    known (copy 0's pair), the 3 on their epipolar lines, on the v0 side of the person's,
    and no other person's, pair it; copy 0's pairing is untouched."""
    from mirror_pose_ros.body.keypoints import BODY25
    rng = np.random.default_rng(5)
    u, n = _along(base)
    frames = _views(base, [lambda t: 0 * u, lambda t: 1.0 * u], rng)
    arm = [BODY25.index(f'right_{j}') for j in ('wrist', 'elbow', 'shoulder')]
    legs = [BODY25.index(f'{side}_{j}') for side in ('left',) for j in ('knee', 'ankle',
                                                                         'heel')]
    frames = _few_joints(frames, 1, arm + legs)
    left_arm = [BODY25.index(f'left_{j}') for j in ('wrist', 'elbow', 'shoulder')]
    leftleg = [BODY25.index(f'right_{j}') for j in ('knee', 'ankle', 'heel')]
    for frame in frames:  # the person hides what the reflection shows but the arm
        person = frame[1][0]
        person[leftleg, 2] = 0.0
    common = ((frames[30][1][0][:, 2] > 0) & (frames[30][1][1][FLIP25][:, 2] > 0)).sum()
    assert common == 3
    assert all(j in left_arm for j in np.flatnonzero(
        (frames[30][1][0][:, 2] > 0) & (frames[30][1][1][FLIP25][:, 2] > 0)))
    tracker = RoleTracker()
    paired = []  # per frame from 15 on (v0 known by then): [(person, mirror) entries]
    for t, frame in enumerate(frames):
        items = [(k, v) for k in (0, 1) for v in (0, 1)]
        items = [items[i] for i in rng.permutation(4)]
        pairs = tracker.update([frame[k][v] for k, v in items])
        if t >= 15:
            paired.append({(items[p.real], items[p.mirror]) for p in pairs})
    assert all(p <= {((0, 0), (0, 1)), ((1, 0), (1, 1))} for p in paired)  # none wrong
    assert all(((0, 0), (0, 1)) in p for p in paired)
    assert sum(((1, 0), (1, 1)) in p for p in paired) >= 0.9 * len(paired)


def test_batched_distances_equal_the_pairwise_ones():
    """The associator's cost matrix in one go: the same numbers as keypoint_distance pair by
    pair, with missing joints, detections of fewer than 3 joints and of none."""
    from mirror_pose_ros.detect.pairing import keypoint_distance, keypoint_distances
    rng = np.random.default_rng(0)
    a = np.c_[rng.uniform(0, 500, (150, 2)), rng.uniform(0, 1, 150)].reshape(6, 25, 3)
    b = np.c_[rng.uniform(0, 500, (125, 2)), rng.uniform(0, 1, 125)].reshape(5, 25, 3)
    a[a[..., 2] < 0.4] = 0
    b[b[..., 2] < 0.3] = 0
    a[1, :, 2] = 0          # nothing seen
    a[2, 3:, 2] = 0         # three joints
    b[0, 2:, 2] = 0         # two joints
    b[4] = a[5] + np.r_[3.0, 4.0, 0.0]  # the same person, moved 5 px
    got = keypoint_distances(a, b)
    want = np.array([[keypoint_distance(x, y) for y in b] for x in a])
    assert np.array_equal(np.isinf(got), np.isinf(want)) and np.isinf(want[1]).all()
    fin = np.isfinite(want)
    assert np.allclose(got[fin], want[fin], rtol=1e-12, atol=1e-12)
    assert got[5, 4] < 0.05


def _angle_deg(a, b):
    return float(np.degrees(np.arccos(min(1.0, abs(a @ b) / np.linalg.norm(a) /
                                          np.linalg.norm(b)))))


def test_a_frames_v0_is_the_one_most_pairs_agree_on(body_model):
    """Crowd bench seed 3, frame 0: a person and someone else's reflection meet best (their
    own v0 14.6 deg off); the v0 under which every person pairs with their own wins."""
    from mirror_pose_ros.detect.pairing import frame_v0
    from mirror_pose_ros.geometry.roles import assign_roles, pair_score
    from mirror_pose_ros.synth.crowd import make_crowd
    # (unoccluded: the scene as written, before synth/occlusion.py)
    crowd = make_crowd(body_model, np.random.default_rng(3), people=3, frames=60,
                       noise=NoiseConfig(hidden_drop=0.0))
    people, truth = crowd.frames[0], crowd.truth[0]
    true_v0 = crowd.scene.K @ crowd.scene.plane_normal
    free = [pair_score(people[i], people[j], FLIP25, None)
            for i in range(len(people)) for j in range(i + 1, len(people))]
    best_single = min(free, key=lambda c: c[0])[1]
    assert _angle_deg(best_single, true_v0) > 5.0
    v0 = frame_v0(people)
    assert _angle_deg(v0, true_v0) < 1.0
    pairs = {(truth[r.real], truth[r.mirror]) for r in assign_roles(people, v0)}
    assert pairs == {((k, 0), (k, 1)) for k in range(3)}


@pytest.mark.parametrize('seed, people, most_wrong', [(7, 4, 4), (8, 3, 0)])
def test_crowds_whose_tracks_cross_or_start_noisy_stay_paired(body_model, seed, people,
                                                              most_wrong):
    """Seed 7: two people cross and their reflections' tracks swap; the old pairs' votes
    held the wrong pairing for 14 frames (29 of 240 person-frames wrong), now 4 (a pair
    the geometry contradicts loses half its votes a frame). Seed 8: frame 1's detections
    are too noisy for any pair's own v0 (1 wrong, 2 unpaired); frame 0's agreed v0 pairs
    it."""
    from mirror_pose_ros.synth.crowd import make_crowd, score_pairing
    crowd = make_crowd(body_model, np.random.default_rng(seed), people=people, frames=60)
    tracker = RoleTracker()
    answers = [[(p.real, p.mirror, p.real_track) for p in tracker.update(f)]
               for f in crowd.frames]
    score = score_pairing(crowd, answers)
    assert score['wrong'] <= most_wrong and score['accuracy'] >= 0.98, score


def test_a_lost_track_does_not_draw_a_moving_person_away_from_their_own():
    """Person A stands at x = 500 px for 5 frames and leaves; B walks left 30 px a frame
    (8 px detector jitter), passing 40 px below where A was. B keeps its id: a track lost
    for n frames may take a detection up to (1 + n) x max_distance away, but the nearest
    track still wins (the distance was divided by 1 + n: crowd seed 17's ids alternated)."""
    from mirror_pose_ros.detect.pairing import Associator
    rng = np.random.default_rng(0)
    body = np.zeros((25, 3))
    body[:, 0] = np.linspace(-50, 50, 25)[rng.permutation(25)]
    body[:, 1] = np.linspace(-200, 200, 25)
    body[:, 2] = 1.0

    def at(x, y, jitter=0.0):
        kp = body.copy()
        kp[:, 0] += x
        kp[:, 1] += y
        kp[:, :2] += rng.normal(0, jitter, (25, 2)) if jitter else 0.0
        return kp
    assoc = Associator()
    ids_b = []
    for t in range(20):
        people = [at(900 - 30 * t, 540, jitter=8.0)] + ([at(500, 500)] if t < 5 else [])
        ids = assoc(people)
        ids_b.append(ids[0])
    assert len(set(ids_b)) == 1                      # B: one id throughout


def test_a_person_half_hidden_behind_another_keeps_their_id():
    """A walks right 10 px a frame; for frames 5-14 only 4-6 of their joints are in view,
    a different part every frame (a crossing B hides the rest). Matched on the joints in
    view alone, in the height of that part, A took a new id (crowd seed 4 with occlusion);
    the track's memory of where each joint was keeps A's id, and B's."""
    from mirror_pose_ros.detect.pairing import Associator
    rng = np.random.default_rng(1)
    body = np.zeros((25, 3))
    body[:, 0] = np.linspace(-60, 60, 25)[rng.permutation(25)]
    body[:, 1] = np.linspace(-250, 250, 25)
    body[:, 2] = 1.0
    parts = [np.arange(0, 6), np.arange(19, 25), np.arange(9, 14), np.arange(2, 8)]
    assoc = Associator()
    ids_a, ids_b = [], []
    for t in range(20):
        a = body.copy()
        a[:, 0] += 400 + 10 * t
        a[:, :2] += rng.normal(0, 4.0, (25, 2))
        if 5 <= t < 15:
            hidden = np.setdiff1d(np.arange(25), parts[t % 4])
            a[hidden] = 0.0
        b = body.copy()
        b[:, 0] += 900 - 25 * t
        b[:, 1] += 60
        ids = assoc([b, a])
        ids_b.append(ids[0])
        ids_a.append(ids[1])
    assert len(set(ids_a)) == 1 and len(set(ids_b)) == 1
    assert ids_a[0] != ids_b[0]


def test_a_pair_off_the_known_v0_is_dropped_while_the_geometry_pairs_neither(body_model):
    """Two tracks paired before v0 was known (here: a person and a copy of them 150 px
    lower and 300 px aside, as "reflection") are kept by their votes while the geometry
    accepts no pair of theirs. Once v0 is known, a pair far off its epipolar lines (over 3x
    max_score) loses half its votes a frame and is soon no longer given out."""
    from mirror_pose_ros.geometry.roles import pair_score
    scene = make_scene(body_model, np.random.default_rng(1), frames=10)
    v0 = scene.K @ scene.plane_normal
    answers = {}
    for rejected in (3.0, np.inf):
        tracker = RoleTracker(rejected=rejected)
        tracker.pairs[(0, 1)] = {'votes': 3.0, 'relabel': False, 'seen': 3,
                                 'relabel_votes': 0.0}
        tracker.v0 = v0
        out = []
        for t in range(10):
            person = scene.kp2d[t]
            other = person.copy()
            other[:, :2] += [300.0, 150.0]
            out.append(tracker.update([person, other], track_ids=[0, 1]))
        answers[rejected] = out
    score, _ = pair_score(scene.kp2d[0], scene.kp2d[0] + [300.0, 150.0, 0.0],
                          FLIP25, v0)
    assert score > 3 * 25.0
    assert all(len(a) == 1 for a in answers[np.inf])          # kept by its votes
    assert len(answers[3.0][0]) == 1 and not any(answers[3.0][5:])  # dropped


def test_a_pairs_own_v0_survives_an_outlier(body_model):
    """A person and their reflection with one keypoint of the reflection 150 px off: the
    least-squares point of the correspondence lines is pulled away and the true pair
    scores several times its score at the true v0; the reweighted one stays near it."""
    from mirror_pose_ros.geometry.roles import pair_score
    scene = make_scene(body_model, np.random.default_rng(4), frames=1)
    real, mirror = scene.kp2d[0].copy(), scene.mirror_kp2d[0].copy()
    first = int(np.flatnonzero(mirror[:, 2] > 0)[0])
    mirror[first, :2] += [0.0, 150.0]
    v0 = scene.K @ scene.plane_normal
    at_true, _ = pair_score(real, mirror, FLIP25, v0)
    plain, _ = pair_score(real, mirror, FLIP25, None)
    robust, _ = pair_score(real, mirror, FLIP25, None, robust=True)
    assert plain > 2 * at_true and robust < 1.5 * at_true


def test_a_fragment_keeps_its_id_through_its_well_seen_reflection(body_model, monkeypatch):
    """Crowd seed 69, 4 people within 130 px: persons 0 and 2 are seen by 4-8 joints, their
    reflections by 21-24. On frame 5 person 2 is missed and person 0's fragment lies nearer
    person 2's remembered joints than its own; it took person 2's id, and the two swapped
    4 times in 5 frames. A fragment may not take a track whose well seen partner is matched
    to a reflection the fragment does not pair with (off v0): no switch. Without the veto
    the switches come back."""
    from mirror_pose_ros.detect.pairing import RoleTracker
    from mirror_pose_ros.synth.crowd import make_crowd, score_pairing
    crowd = make_crowd(body_model, np.random.default_rng(69), people=4, frames=60)
    frames = 12

    def run():
        tracker = RoleTracker()
        answers = [[(q.real, q.mirror, q.real_track) for q in tracker.update(f)]
                   for f in crowd.frames[:frames]]
        return score_pairing(crowd, answers + [[]] * (crowd.scene.frames - frames))
    score = run()
    assert score['id_switches'] == 0 and score['wrong'] == 0
    monkeypatch.setattr(RoleTracker, '_mirror_veto', lambda self, people: None)
    assert run()['id_switches'] >= 3


def test_one_pair_among_several_people_sets_v0_before_it_is_known(body_model, monkeypatch):
    """Crowd seed 29, 4 people with occlusion: for its first 19 frames the mirror shows one
    reflection (person 0's, 9-13 keypoints) beside four people. Frame 0's best-meeting pair
    was that reflection with person 2, and its votes held it for 19 frames (with two people
    paired as person and reflection beside it) until the correspondences gave v0. The
    right pair's own v0 stays put frame after frame, the wrong pairs' do not: from frame 3
    on, the v0 that 3 of the last frames agree on pairs person 0 with their reflection and
    nobody else. Without it, every one of frames 3-11 has a wrong pair."""
    from mirror_pose_ros.detect.pairing import RoleTracker
    from mirror_pose_ros.synth.crowd import make_crowd
    crowd = make_crowd(body_model, np.random.default_rng(29), people=4, frames=60)

    def run():
        tracker = RoleTracker()
        wrong, right0 = [], []
        for t, f in enumerate(crowd.frames[:12]):
            pairs = [(crowd.truth[t][q.real], crowd.truth[t][q.mirror])
                     for q in tracker.update(f)]
            wrong.append(sum(1 for (kr, vr), (km, vm) in pairs
                             if not (kr == km and (vr, vm) == (0, 1))))
            right0.append(((0, 0), (0, 1)) in pairs)
        return wrong, right0
    wrong, right0 = run()
    assert sum(wrong[3:]) == 0 and all(right0[3:])
    monkeypatch.setattr(RoleTracker, '_early_v0', lambda self, people, free: None)
    wrong, right0 = run()
    assert all(w >= 1 for w in wrong[3:]) and not any(right0[3:])
