"""Body frames for TF (body/frames.py): quaternions, the REP-103 axes, the kinematic tree."""

import numpy as np
import pytest
import torch

from mirror_pose_ros.body.frames import body_frames, global_rotations, quaternion, REP103
from mirror_pose_ros.body.keypoints import SMPL24, SMPL24_PARENTS
from mirror_pose_ros.body.kinematics import rodrigues


def _matrix(q):
    """(x, y, z, w) -> rotation matrix, the textbook formula."""
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_quaternions_round_trip_at_every_angle():
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(200, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi, 190), np.full(10, np.pi)])  # 180 deg too
    axes[-3:] = [[1, -1, 0], [0, 1, -1], [-1, 0, 1]] / np.sqrt(2)
    R = rodrigues(axes * angles[:, None])
    q = quaternion(R)
    assert q.shape == (200, 4) and (q[:, 3] >= 0).all()
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert max(np.abs(_matrix(qi) - Ri).max() for qi, Ri in zip(q, R)) < 1e-12
    # 90 deg about z: (0, 0, sin 45, cos 45)
    assert np.allclose(quaternion(rodrigues(np.array([0, 0, np.pi / 2]))),
                       [0, 0, np.sqrt(0.5), np.sqrt(0.5)])


def test_a_body_at_rest_faces_the_cameras_z_with_rep103_axes():
    joints = np.zeros((24, 3))
    joints[0] = [0.1, 0.2, 3.0]
    out = body_frames('body_b2', np.zeros(3), np.zeros(69), joints)
    assert [f[:2] for f in out] == [('body_b2', None)] and np.allclose(out[0][2], joints[0])
    R = _matrix(out[0][3])
    assert np.allclose(R @ [1, 0, 0], [0, 0, 1])  # forward: the body's +z (model frame)
    assert np.allclose(R @ [0, 1, 0], [1, 0, 0])  # left: the model's +x
    assert np.allclose(R @ [0, 0, 1], [0, 1, 0])  # up: the model's +y
    # a half turn about the camera's y: the body faces the camera (forward -z)
    turned = body_frames('b', np.array([0, np.pi, 0]), np.zeros(69), joints)[0][3]
    assert np.allclose(_matrix(turned) @ [1, 0, 0], [0, 0, -1])


def test_joint_frames_follow_the_kinematic_tree(body_model):
    """Each posed bone is its parent's global rotation applied to the rest-pose bone (LBS's
    chain), and each joint's frame is that rotation in REP-103 axes."""
    rng = np.random.default_rng(3)
    f32 = torch.float32
    betas = torch.as_tensor(rng.normal(0, 0.5, (1, body_model.num_betas)), dtype=f32)
    pose = rng.normal(0, 0.3, 69)
    orient = np.array([0.3, -2.0, 0.4])
    with torch.no_grad():
        rest = body_model(betas=betas, body_pose=torch.zeros(1, 69),
                          global_orient=torch.zeros(1, 3)).joints[0]
        posed = body_model(betas=betas, body_pose=torch.as_tensor(pose, dtype=f32)[None],
                           global_orient=torch.as_tensor(orient, dtype=f32)[None],
                           transl=torch.tensor([[0.2, 0.1, 2.5]])).joints[0]
    rest, posed = rest.double().numpy()[:24], posed.double().numpy()[:24]
    G = global_rotations(orient, pose)
    for j in range(1, 24):
        p = SMPL24_PARENTS[j]
        assert np.allclose(posed[j] - posed[p], G[p] @ (rest[j] - rest[p]), atol=2e-5), j
    out = body_frames('body_b0', orient, pose, posed, with_joints=True)
    names = ['body_b0'] + [f'body_b0_{n}' for n in SMPL24[1:]]
    assert [f[0] for f in out] == names
    assert [f[1] for f in out] == [None] + [names[SMPL24_PARENTS[j]] for j in range(1, 24)]
    assert out[4][:2] == ('body_b0_left_knee', 'body_b0_left_hip')
    # composed down the tree (as TF does), each frame is the joint's, in the camera frame
    pose_of = {}
    for name, parent, t, q in out:
        R, x = _matrix(q), np.asarray(t)
        if parent is not None:
            Rp, xp = pose_of[parent]
            R, x = Rp @ R, xp + Rp @ x
        pose_of[name] = (R, x)
    for i, name in enumerate(names):
        assert np.allclose(pose_of[name][1], posed[i], atol=1e-9)
        assert np.allclose(pose_of[name][0], G[i] @ REP103, atol=1e-12)
    # a tree listed out of order gives the same rotations
    order = np.r_[0, np.arange(23, 0, -1)]
    back = {int(o): k for k, o in enumerate(order)}
    parents = [-1 if SMPL24_PARENTS[o] < 0 else back[SMPL24_PARENTS[o]] for o in order]
    local = np.concatenate([orient, pose]).reshape(24, 3)[order]
    G2 = global_rotations(local[0], local[1:].reshape(-1), parents)
    assert np.allclose(G2, G[order], atol=1e-12)
    with pytest.raises(ValueError, match='not a tree'):
        global_rotations(orient, pose, [-1, 2, 1] + SMPL24_PARENTS[3:])  # 1 <-> 2: a loop
