"""Coordinate frames of a fitted body, for TF: its root and, on request, every joint.

Each frame is a position and an orientation (the root's in the camera frame, a joint's in
its parent joint's frame). Its axes are those
REP-103 gives a body (x forward, y left, z up), not SMPL's model axes (x left, y up,
z forward): a joint's frame is ``G_j @ REP103``, with ``G_j`` the joint's global rotation
(the product of the rotations from the root down the kinematic tree, ``global_orient``
first). At the rest pose with no global rotation a body faces +z of the camera (its
forward), its left is the camera's +x and its up the camera's +y.

Shapes: ``global_orient`` (3,), ``body_pose`` (69,) axis-angle; ``joints`` (24, 3) posed
joint positions (camera frame, metres); rotations (24, 3, 3); quaternions (..., 4) as
ROS orders them (x, y, z, w).
"""

from typing import List, Optional, Sequence, Tuple

import numpy as np

from mirror_pose_ros.body.keypoints import SMPL24, SMPL24_PARENTS
from mirror_pose_ros.body.kinematics import rodrigues

# Columns: the REP-103 body axes (x forward, y left, z up) in SMPL's model axes.
REP103 = np.array([[0.0, 1.0, 0.0],
                   [0.0, 0.0, 1.0],
                   [1.0, 0.0, 0.0]])


def global_rotations(global_orient, body_pose, parents: Sequence[int] = SMPL24_PARENTS):
    """(24, 3, 3) each joint's rotation in the camera frame (model axes)."""
    local = rodrigues(np.concatenate([np.asarray(global_orient, float).reshape(1, 3),
                                      np.asarray(body_pose, float).reshape(-1, 3)]))
    out = np.empty_like(local)
    done = np.zeros(len(local), bool)
    while not done.all():  # (parents first, whatever the tree's joint order)
        before = done.sum()
        for j, p in enumerate(parents):
            if not done[j] and (p < 0 or done[p]):
                out[j] = local[j] if p < 0 else out[p] @ local[j]
                done[j] = True
        if done.sum() == before:
            raise ValueError(f'global_rotations: parents {list(parents)} are not a tree')
    return out


def quaternion(R) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) (x, y, z, w), w >= 0."""
    R = np.asarray(R, float)
    m = R.reshape(-1, 3, 3)
    d0, d1, d2 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    # Shepperd: the largest of 4 w^2, 4 x^2, 4 y^2, 4 z^2 from the diagonal, the others
    # from the off-diagonal sums and differences (well conditioned at every angle)
    big = np.stack([1 + d0 - d1 - d2, 1 - d0 + d1 - d2, 1 - d0 - d1 + d2, 1 + d0 + d1 + d2],
                   -1)
    k = big.argmax(-1)
    s = np.sqrt(np.maximum(big[np.arange(len(m)), k], 1e-300))  # 2 |q_k|
    a, b, c = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]
    e, f, g = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
    cases = np.stack([np.stack([s * s, e, f, a], -1), np.stack([e, s * s, g, b], -1),
                      np.stack([f, g, s * s, c], -1), np.stack([a, b, c, s * s], -1)], 1)
    q = cases[np.arange(len(m)), k] / (2 * s)[:, None]  # (x, y, z, w), up to sign
    q = np.where(q[:, 3:] < 0, -q, q)
    return (q / np.linalg.norm(q, axis=-1, keepdims=True)).reshape(R.shape[:-2] + (4,))


def body_frames(name: str, global_orient, body_pose, joints, with_joints: bool = False
                ) -> List[Tuple[str, Optional[str], np.ndarray, np.ndarray]]:
    """A body's frames as [(frame, parent frame, position (3,), quaternion (4,))]: ``name``
    at its root (the pelvis joint), its parent None (the camera frame) and, ``with_joints``,
    ``<name>_<joint>`` at each other SMPL joint (23), the child of its parent joint's frame
    (the pelvis's is ``name``) and given relative to it, so TF holds the skeleton as a tree
    (RViz draws each bone as the link from a joint to its parent)."""
    joints = np.asarray(joints, float)
    if not with_joints:  # (the root's rotation is the global orientation)
        return [(name, None, joints[0], quaternion(rodrigues(
            np.asarray(global_orient, float).reshape(3)) @ REP103))]
    parents = SMPL24_PARENTS  # (the SMPL joints' tree, as their names)
    rot = global_rotations(global_orient, body_pose, parents) @ REP103   # (24, 3, 3)
    names = [name] + [f'{name}_{j}' for j in SMPL24[1:]]
    par = np.maximum(np.asarray(parents), 0)
    # each joint in its parent's frame: R_p^T (x_j - x_p), R_p^T R_j (the root: as it is)
    back = np.swapaxes(rot[par], -1, -2)
    t = np.einsum('nij,nj->ni', back, joints - joints[par])
    quat = quaternion(back @ rot)
    t[0], quat[0] = joints[0], quaternion(rot[0])
    return [(names[j], None if j == 0 else names[parents[j]], t[j], quat[j])
            for j in range(len(joints))]
