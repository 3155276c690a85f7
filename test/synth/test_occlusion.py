"""Bodies in front hide keypoints (synth/occlusion.py), and crowds' detections miss them."""

import numpy as np
import torch

from mirror_pose_ros.synth import occlusion

K = np.array([[1000.0, 0, 960], [0, 1000.0, 540], [0, 0, 1]])


def _standing(body_model, at):
    """(1, 25, 3) a body in its rest pose, its mid hip at ``at`` (camera frame, metres),
    upright in the image (+Y down) and facing the camera."""
    with torch.no_grad():
        kp = body_model(betas=torch.zeros(1, body_model.num_betas)).keypoints[0].numpy()
    kp = kp.astype(float) * [1.0, -1.0, -1.0]  # model Y up, Z forward -> camera
    return (kp - kp[8] + at)[None]


def test_a_body_straight_behind_another_is_hidden_and_one_beside_it_is_not(body_model):
    front = _standing(body_model, [0.0, 0.0, 3.0])
    behind = _standing(body_model, [0.05, 0.0, 5.0])   # 5 cm to the side, 2 m farther
    beside = _standing(body_model, [1.5, 0.0, 5.0])    # 1.5 m to the side: ~300 px off
    bodies = np.stack([front, behind, beside])
    hide = occlusion.hidden(bodies, [True, True, True], K)[:, 0]
    assert not hide[0].any()           # nothing is in front of the nearest body
    assert not hide[2].any()
    # The torso and head behind are covered; the hands, out at the sides, are not all
    # (the rest pose's arms are spread wider, at 5 m, than the nearer body's).
    for name in ('neck', 'mid_hip', 'nose', 'left_hip', 'right_shoulder'):
        assert hide[1, occlusion.kpfmt.BODY25.index(name)], name
    assert hide[1].sum() < 25


def test_a_person_hides_a_reflection_but_a_reflection_never_a_person(body_model):
    person = _standing(body_model, [0.0, 0.0, 5.0])
    reflection = _standing(body_model, [0.0, 0.0, 3.0])  # nearer by depth, but virtual
    hide = occlusion.hidden(np.stack([person, reflection]), [True, False], K)[:, 0]
    assert not hide[0].any()
    assert hide[1, occlusion.kpfmt.BODY25.index('mid_hip')]


def test_crowd_detections_miss_what_is_hidden(body_model):
    from mirror_pose_ros.synth.crowd import make_crowd
    from mirror_pose_ros.synth.scene import NoiseConfig
    seen = {}
    for drop in (0.0, 1.0):
        crowd = make_crowd(body_model, np.random.default_rng(13), people=4, frames=20,
                           noise=NoiseConfig(hidden_drop=drop))
        bodies = np.concatenate([crowd.kp3d, crowd.mirror_kp3d])
        hide = occlusion.hidden(bodies, np.arange(8) < 4, crowd.scene.K)
        visible_hidden = total_hidden = 0
        for t, (dets, truth) in enumerate(zip(crowd.frames, crowd.truth)):
            for kp, (k, view) in zip(dets, truth):
                h = hide[k + 4 * view, t]
                total_hidden += h.sum()
                visible_hidden += (kp[h, 2] > 0).sum()
        seen[drop] = (visible_hidden, total_hidden)
    # This scene has a reflection almost straight behind its person: many hidden points.
    assert seen[1.0][1] > 100
    assert seen[1.0][0] == 0                      # all of them missed
    assert seen[0.0][0] > 0.7 * seen[0.0][1]      # without occlusion, most are detected


def test_a_person_alone_in_the_room_sees_what_the_crowd_hid(body_model):
    """A crowd's ``solo`` detections: each person and reflection as if no one else were in
    the room. The same noise draws, so without occlusion they are the crowd's detections
    to the bit; with it, a body is hidden only by its own person (every other body's cover
    comes off), and only where the crowd hid it."""
    from mirror_pose_ros.synth.crowd import make_crowd
    from mirror_pose_ros.synth.scene import NoiseConfig
    for drop in (0.0, 1.0):
        crowd = make_crowd(body_model, np.random.default_rng(13), people=4, frames=20,
                           noise=NoiseConfig(hidden_drop=drop))
        bodies = np.concatenate([crowd.kp3d, crowd.mirror_kp3d])
        hide_all = occlusion.hidden(bodies, np.arange(8) < 4, crowd.scene.K)
        freed = 0
        for t, (dets, truth) in enumerate(zip(crowd.frames, crowd.truth)):
            for kp, (k, view) in zip(dets, truth):
                alone = crowd.solo[k][view][t]
                if drop == 0.0:
                    assert np.array_equal(alone, kp)
                    continue
                own = occlusion.hidden(np.stack([crowd.kp3d[k], crowd.mirror_kp3d[k]]),
                                       [True, False], crowd.scene.K)[view, t]
                assert not (alone[own, 2] > 0).any()          # hidden by themselves
                assert np.array_equal(alone[~hide_all[k + 4 * view, t]],
                                      kp[~hide_all[k + 4 * view, t]])
                freed += ((alone[:, 2] > 0) & (kp[:, 2] == 0)).sum()
        if drop == 1.0:
            assert freed > 200  # (361 here: people cover others' reflections)
