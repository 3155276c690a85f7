"""Closed-form limb inverse kinematics (fitting/ik.py): the cold start's first pose."""

import numpy as np
import pytest

from mirror_pose_ros.body.keypoints import BODY25, SMPL24
from mirror_pose_ros.fitting import fast, ik

LIMB_KEYPOINTS = [BODY25.index(n) for n in (
    'left_elbow', 'left_wrist', 'right_elbow', 'right_wrist', 'left_knee', 'left_ankle',
    'right_knee', 'right_ankle')]


@pytest.fixture(scope='module')
def kin(body_model):
    return fast.kinematics_of(body_model.double_precision())


def _posed(**joints):
    """(72,) a pose with the root upright before the camera and the given joints set."""
    pose = np.zeros((24, 3))
    pose[0] = (np.pi, 0.0, 0.0)  # model +Y up -> camera -Y, facing the camera
    for name, value in joints.items():
        pose[SMPL24.index(name)] = value
    return pose.reshape(-1)


def _keypoints(kin, pose, transl):
    return kin.forward(np.zeros((1, kin.num_betas)), pose[None], transl[None])['keypoints'][0]


def test_limbs_reach_their_keypoints(kin):
    """Bent knees, elbows, hips and shoulders and a bent spine: from the true root, every
    elbow, wrist, knee and ankle lands within 4 cm (the T-pose misses them by 9-52 cm),
    and the knees and elbows flex about their anatomical axes by about the true angle."""
    pose = _posed(left_knee=(1.0, 0, 0), right_knee=(0.4, 0, 0), left_hip=(-0.6, 0, 0.2),
                  right_hip=(-0.2, 0.1, -0.1), left_shoulder=(0.3, 0.2, -0.8),
                  right_shoulder=(0, 0, 1.0), left_elbow=(0, -1.2, 0),
                  right_elbow=(0, 0.9, 0), spine1=(0.3, 0, 0))
    transl = np.array([0.1, 0.2, 3.0])
    target = _keypoints(kin, pose, transl)
    body_pose = ik.limb_ik(kin, np.zeros(kin.num_betas), pose[:3], transl, target,
                           np.ones(25, dtype=bool))
    got = _keypoints(kin, np.concatenate([pose[:3], body_pose]), transl)
    tpose = _keypoints(kin, np.concatenate([pose[:3], np.zeros(69)]), transl)
    err = np.linalg.norm(got - target, axis=1)[LIMB_KEYPOINTS]
    assert err.max() < 0.04, err
    assert np.linalg.norm(tpose - target, axis=1)[LIMB_KEYPOINTS].min() > 0.08
    rows = body_pose.reshape(23, 3)
    assert rows[SMPL24.index('left_knee') - 1, 0] == pytest.approx(1.0, abs=0.1)
    assert rows[SMPL24.index('right_knee') - 1, 0] == pytest.approx(0.4, abs=0.1)
    assert rows[SMPL24.index('left_elbow') - 1, 1] == pytest.approx(-1.2, abs=0.1)
    assert rows[SMPL24.index('right_elbow') - 1, 1] == pytest.approx(0.9, abs=0.1)


def test_missing_keypoints_leave_their_limb_straight(kin):
    """A limb whose mid keypoint is not seen keeps the rest pose; the others are set."""
    pose = _posed(left_knee=(1.2, 0, 0), right_knee=(1.2, 0, 0))
    transl = np.array([0.0, 0.0, 3.0])
    target = _keypoints(kin, pose, transl)
    valid = np.ones(25, dtype=bool)
    valid[BODY25.index('left_knee')] = False
    rows = ik.limb_ik(kin, np.zeros(kin.num_betas), pose[:3], transl, target,
                      valid).reshape(23, 3)
    for name in ('left_hip', 'left_knee'):
        assert np.abs(rows[SMPL24.index(name) - 1]).max() < 1e-9
    assert rows[SMPL24.index('right_knee') - 1, 0] == pytest.approx(1.2, abs=0.1)


def test_straight_limb_needs_no_flexion(kin):
    """A straight arm raised sideways: the shoulder turns, the elbow stays about
    straight (no plane to bend in)."""
    pose = _posed(left_shoulder=(0, 0, -0.7))
    transl = np.array([0.0, 0.0, 3.0])
    target = _keypoints(kin, pose, transl)
    rows = ik.limb_ik(kin, np.zeros(kin.num_betas), pose[:3], transl, target,
                      np.ones(25, dtype=bool)).reshape(23, 3)
    assert rows[SMPL24.index('left_shoulder') - 1, 2] == pytest.approx(-0.7, abs=0.1)
    assert np.linalg.norm(rows[SMPL24.index('left_elbow') - 1]) < 0.15


def test_swing_and_triad():
    """The helper rotations: the swing takes u onto v (also for opposite vectors); the
    TRIAD takes u onto u2 and w's normal part onto w2."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        u, v = rng.normal(size=3), rng.normal(size=3)
        r = ik._swing(u, v)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.allclose(r @ (u / np.linalg.norm(u)), v / np.linalg.norm(v), atol=1e-9)
        w2 = np.cross(v, rng.normal(size=3))
        t = ik._triad(u, rng.normal(size=3), v, w2)
        assert np.allclose(t @ (u / np.linalg.norm(u)), v / np.linalg.norm(v), atol=1e-9)
        assert np.linalg.det(t) == pytest.approx(1.0)
    u = np.array([0.0, 1.0, 0.0])
    assert np.allclose(ik._swing(u, -u) @ u, -u, atol=1e-12)
    for aa in (np.array([0.3, -0.2, 0.5]), np.array([0.0, 0.0, 3.0]), np.zeros(3)):
        angle = np.linalg.norm(aa)
        rot = ik._axis_angle_matrix(aa / angle if angle else np.array([1.0, 0, 0]), angle)
        assert np.allclose(ik._to_axis_angle(rot), aa, atol=1e-6)
    axis = np.array([0.6, -0.8, 0.0])  # half a turn: either sign of the axis
    got = ik._to_axis_angle(ik._axis_angle_matrix(axis, np.pi))
    assert np.allclose(np.abs(got), np.pi * np.abs(axis), atol=1e-6)
    assert got[0] * got[1] < 0


def test_closed_form_limbs_tell_the_root_hypotheses_apart(body_model):
    """In the reflect cold start, the closed-form limbs cost less than the rest pose on the
    triangulated keypoints (by at least a third, the torso hypothesis of frames of three
    motions), and choosing the hypothesis by that cost (one IK run) gives cold fits as
    accurate as fitting both (within 10% on 9 frames)."""
    import cv2
    import torch

    from mirror_pose_ros.eval import metrics
    from mirror_pose_ros.fitting.cold_start import TORSO_MASK
    from mirror_pose_ros.fitting.fitter import load_config, MirrorFitter, \
        observations_from_scene
    from mirror_pose_ros.fitting.formulations import REFLECT
    from mirror_pose_ros.fitting.init import robust_kabsch
    from mirror_pose_ros.fitting.state import Data
    from mirror_pose_ros.synth.scene import make_scene
    from mirror_pose_ros.types import Camera
    errs = {'closed-form': [], 'fit-each': []}
    for seed, motion in ((0, 'squat'), (1, 'jumping_jack'), (2, 'bending')):
        scene = make_scene(body_model, np.random.default_rng(seed), frames=12, motion=motion)
        obs = observations_from_scene(scene)
        for select in errs:
            cfg = load_config()
            cfg['hypothesis_select'] = select
            f = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                             normal_prior=scene.plane_normal, config=cfg)
            for t in (0, 6, 11):
                f.reset()
                res = f.fit_frame(obs[t])
                errs[select].append(metrics.mpjpe(res.keypoints[None], scene.kp3d[t:t + 1]))
        o = obs[6]
        data = Data.of(o)
        full, valid, d = f._triangulate(o, data, scene.plane_normal, f.rest_kp)
        part = valid & TORSO_MASK
        rot, tr = robust_kabsch(f.rest_kp[part], full[part])
        hyp = f._new_state(cv2.Rodrigues(rot)[0].reshape(3),
                           tr + rot @ f.rest_root - f.rest_root)
        plane = torch.tensor([[*scene.plane_normal, d]], dtype=torch.float32)
        closed_cost = f._closed_form_cost(hyp, plane, data, full, valid, REFLECT)
        rest = dict(hyp, plane=plane)
        rest_cost = float(f._objective(rest, data, {'data3d': True}, None, form=REFLECT)[0][0])
        assert closed_cost < rest_cost / 1.5, (motion, closed_cost, rest_cost)
    one, both = np.mean(errs['closed-form']), np.mean(errs['fit-each'])
    assert one < 1.1 * both, (one, both)
