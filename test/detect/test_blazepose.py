"""The shipped BlazePose backend on real pixels: a photograph, the photograph beside its own
mirror image, a rotated one, and renders of the body model with its reflection."""

import cv2
import numpy as np
import pytest

from mirror_pose_ros.body.keypoints import BODY15_IN_BODY25, BODY25
from mirror_pose_ros.detect.blazepose import BlazePose, Roi, ssd_anchors
from mirror_pose_ros.detect.pairing import RoleTracker

B = BODY25.index


def test_anchor_grid_is_mediapipes():
    a = ssd_anchors()
    assert a.shape == (2254, 2)                       # 28*28*2 + 14*14*2 + 7*7*6
    assert np.allclose(a[0], [0.5 / 28, 0.5 / 28]) and np.allclose(a[1], a[0])
    assert np.allclose(a[-1], [6.5 / 7, 6.5 / 7])


def test_roi_of_an_upright_and_a_lying_person():
    up = Roi.from_alignment((100, 200), (100, 100))   # scale point straight above the hips
    assert up.angle == pytest.approx(0.0) and up.side == pytest.approx(250.0)
    lying = Roi.from_alignment((100, 200), (200, 200))  # head to the right
    assert lying.angle == pytest.approx(np.pi / 2)
    # The crop's top centre maps to the head side of the image.
    a = lying.crop_to_image(256)
    top = a @ np.array([128, 0, 1.0])
    assert top == pytest.approx([225.0, 200.0])


def test_keypoints_of_the_astronaut_photograph(astronaut):
    people = BlazePose(max_people=1)(astronaut)
    assert len(people) == 1
    kp = people[0].body25
    # Read off the 512 x 512 image by eye: nose tip ~(221, 128), eyes ~(197, 102) and
    # ~(248, 106), her right shoulder on the image's left.
    assert np.linalg.norm(kp[B('nose'), :2] - [221, 128]) < 10
    assert np.linalg.norm(kp[B('right_eye'), :2] - [197, 102]) < 10
    assert np.linalg.norm(kp[B('left_eye'), :2] - [248, 106]) < 10
    assert kp[B('right_shoulder'), 0] < 160 < 280 < kp[B('left_shoulder'), 0]
    assert kp[B('nose'), 2] > 0.9


def test_the_photograph_beside_its_mirror_image_gives_two_mirrored_people(astronaut):
    both = np.ascontiguousarray(np.concatenate([astronaut, astronaut[:, ::-1]], 1))
    people = BlazePose(max_people=2)(both)
    assert len(people) == 2
    left, right = sorted(people, key=lambda p: p.body25[B('nose'), 0])
    # The copy's nose is the original's mirrored about x = 511.5 ...
    assert abs(right.body25[B('nose'), 0] - (1023 - left.body25[B('nose'), 0])) < 8
    # ... and the detector labels it by its looks: its 'right' shoulder is the original's
    # left one, mirrored (so the image's left side again).
    assert right.body25[B('right_shoulder'), 0] < right.body25[B('left_shoulder'), 0]
    assert abs(right.body25[B('right_shoulder'), 0] -
               (1023 - left.body25[B('left_shoulder'), 0])) < 15


def test_a_person_lying_on_their_side_is_found(astronaut):
    rotated = np.ascontiguousarray(np.rot90(astronaut))  # head to the left
    people = BlazePose(max_people=1)(rotated)
    assert len(people) == 1
    nose = people[0].body25[B('nose'), :2]
    # rot90 (counter-clockwise) takes (x, y) to (y, 511 - x).
    assert np.linalg.norm(nose - [128, 511 - 221]) < 12


def test_body_model_renders_person_and_reflection_found_and_told_apart(rendered):
    scene, frames, _ = rendered
    det, roles = BlazePose(max_people=2), RoleTracker()
    within, right_roles = [], 0
    for t, img in enumerate(frames):
        people = det(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
        assert len(people) == 2, t
        pair = roles([p.body25 for p in people], [p.track_id for p in people])
        assert pair is not None, t
        real, mirror = people[pair.real].body25, pair.mirror_kp
        for kp, truth in ((real, scene.clean2d[t]), (mirror, scene.mirror_clean2d[t])):
            err = np.linalg.norm(kp[BODY15_IN_BODY25, :2] - truth[BODY15_IN_BODY25], axis=1)
            within.append(np.mean(err < 0.1 * np.ptp(truth[:, 1])))
        right_roles += np.median(np.linalg.norm(real[:15, :2] - scene.clean2d[t][:15], 1)) < \
            np.median(np.linalg.norm(real[:15, :2] - scene.mirror_clean2d[t][:15], 1))
    assert right_roles == len(frames)
    assert np.mean(within) >= 0.9    # BODY_15 joints within 10% of the body's height
    assert det.tracks[0].track_id == 0 and det.tracks[1].track_id == 1  # tracked throughout


def test_a_corrupt_model_file_is_one_clear_error(tmp_path):
    from mirror_pose_ros.detect.blazepose import DETECTOR_FILE, LANDMARK_FILE
    for name in (DETECTOR_FILE, LANDMARK_FILE):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(b'not a model' * 100)
    with pytest.raises(RuntimeError, match='not a readable TFLite model'):
        BlazePose(folder=str(tmp_path))


def test_a_cartwheel_is_followed_upside_down(body_model):
    """A full turn a second about the body's forward axis (upside down at frame 15): the
    tracked regions turn with the body (constant-velocity rotation), so both stay found
    and told apart, and most joints stay within 10% of the body's height."""
    from mirror_pose_ros.synth.render import render_scene
    from mirror_pose_ros.synth.scene import make_scene
    scene = make_scene(body_model, np.random.default_rng(3), frames=30, cartwheel_dps=360)
    det, roles = BlazePose(max_people=2), RoleTracker()
    found = paired = right = 0
    within = []
    for t, img in render_scene(body_model, scene):
        people = det(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
        found += len(people) >= 2
        pair = roles([p.body25 for p in people], [p.track_id for p in people])
        if pair is None:
            continue
        paired += 1
        real = people[pair.real].body25
        right += np.median(np.linalg.norm(real[:15, :2] - scene.clean2d[t][:15], 1)) < \
            np.median(np.linalg.norm(real[:15, :2] - scene.mirror_clean2d[t][:15], 1))
        for kp, truth in ((real, scene.clean2d[t]), (pair.mirror_kp, scene.mirror_clean2d[t])):
            err = np.linalg.norm(kp[BODY15_IN_BODY25, :2] - truth[BODY15_IN_BODY25], axis=1)
            within.append(np.mean(err < 0.1 * np.ptp(truth[:, 1])))
    assert found >= 27 and paired >= 27 and right == paired
    assert np.mean(within) >= 0.8   # 0.90 measured; 0.42 before the rotation was predicted


def test_returned_people_do_not_change_with_the_next_frame(rendered):
    _, frames, _ = rendered
    det = BlazePose(max_people=2)
    first = det(cv2.cvtColor(frames[0], cv2.COLOR_BGR2RGB))
    kept = [p.body25.copy() for p in first]
    det(cv2.cvtColor(frames[6], cv2.COLOR_BGR2RGB))
    assert all(np.array_equal(p.body25, k) for p, k in zip(first, kept))
