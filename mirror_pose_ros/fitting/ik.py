"""Closed-form inverse kinematics: a body pose that points the limbs at 3D keypoints.

How the reflect cold start (:mod:`.cold_start`) tells its root hypotheses apart. With the
root placed (a Kabsch fit of the torso or legs), the spine is swung towards the neck,
then every two-bone limb (hip-knee-ankle, shoulder-elbow-wrist) is set in one go:

* the upper joint's rotation maps the bone's current direction u onto the target's u' and
  the mid joint's flexion axis onto the target plane's normal n' = u' x v' (v' the lower
  bone's target direction): the TRIAD alignment of two vector pairs;
* the mid joint flexes about its anatomical axis (knee +x, left elbow -y, right elbow +y in
  SMPL's joint frames, :mod:`~mirror_pose_ros.body.limits`) by the angle between u' and v'.

A nearly straight limb has no plane: its upper joint takes the shortest rotation (swing)
and the mid joint stays straight. A last pass swings the mid joints onto the end keypoints
(the rest limbs are not straight, the keypoints not on the joints). A limb whose mid
keypoint is not triangulated keeps the rest pose; one whose end is not is swung straight
onto its mid keypoint (its end's depth is for the fit's 2D terms to find). Four forwards
of the keypoint kinematics, no iterations.

The cold start uses it to tell its root hypotheses apart before any fit (config
``hypothesis_select: closed-form``, the default): the IK stage then runs from one
hypothesis, not from each of two. It starts from the rest pose, not from this pose: from
this pose, more starts ended in a wrong basin (a limb bent the wrong way in depth) that a
warm-started stream keeps (docs/benchmarks.md).

Rotations compose in world coordinates: a joint whose world rotation is G and parent's
G_p gets the local update R <- G_p^T D G_p R for a world rotation D about its position.
"""

import cv2
import numpy as np

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.fitting.fast import cross3

_K = kpfmt.BODY25.index
_J = kpfmt.SMPL24.index
# (upper joint, mid joint, keypoints upper / mid / end, the mid joint's flexion axis in
# its own frame: positive rotations about it bend the limb within the joint limits)
LIMBS = [
    (_J('left_hip'), _J('left_knee'), _K('left_hip'), _K('left_knee'), _K('left_ankle'),
     (1.0, 0.0, 0.0)),
    (_J('right_hip'), _J('right_knee'), _K('right_hip'), _K('right_knee'), _K('right_ankle'),
     (1.0, 0.0, 0.0)),
    (_J('left_shoulder'), _J('left_elbow'), _K('left_shoulder'), _K('left_elbow'),
     _K('left_wrist'), (0.0, -1.0, 0.0)),
    (_J('right_shoulder'), _J('right_elbow'), _K('right_shoulder'), _K('right_elbow'),
     _K('right_wrist'), (0.0, 1.0, 0.0)),
]
SPINE = [_J('spine1'), _J('spine2'), _J('spine3')]
NECK, MID_HIP = _K('neck'), _K('mid_hip')
STRAIGHT = np.sin(np.radians(8.0))  # |u' x v'| below this: a straight limb (no plane)


def _unit(v):
    n = np.linalg.norm(v)
    return v / n if n > 1e-9 else None


def _axis_angle_matrix(axis, angle):
    """The rotation (3, 3) by ``angle`` about the unit ``axis`` (OpenCV's Rodrigues)."""
    return cv2.Rodrigues(np.asarray(axis, dtype=np.float64).reshape(3, 1) * angle)[0]


def _swing(u, v):
    """The shortest rotation (3, 3) taking direction u onto v."""
    u, v = _unit(u), _unit(v)
    if u is None or v is None:
        return np.eye(3)
    axis = cross3(u, v)
    s, c = np.linalg.norm(axis), float(np.clip(u @ v, -1.0, 1.0))
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        other = np.eye(3)[np.argmin(np.abs(u))]  # half a turn about any perpendicular
        return _axis_angle_matrix(_unit(cross3(u, other)), np.pi)
    return _axis_angle_matrix(axis / s, np.arctan2(s, c))


def _triad(u, w, u2, w2):
    """The rotation taking u onto u2 and w's part normal to u onto w2's normal to u2."""
    def frame(a, b):
        e1 = _unit(a)
        e2 = _unit(b - (b @ e1) * e1)
        return None if e2 is None else np.stack([e1, e2, cross3(e1, e2)], 1)
    f1, f2 = frame(u, w), frame(u2, w2)
    if f1 is None or f2 is None:
        return _swing(u, u2)
    return f2 @ f1.T


def _to_axis_angle(rot):
    """Axis-angle (3,) of a rotation matrix (OpenCV's Rodrigues: angle in [0, pi])."""
    return cv2.Rodrigues(np.ascontiguousarray(rot, dtype=np.float64))[0].reshape(3)


def _local_update(world, parents, j, delta, pose):
    """Pose row j <- its local rotation after the world rotation ``delta`` about it."""
    gp = world[parents[j]] if parents[j] >= 0 else np.eye(3)
    local = cv2.Rodrigues(pose[3 * j:3 * j + 3].reshape(3, 1))[0]
    pose[3 * j:3 * j + 3] = _to_axis_angle(gp.T @ delta @ gp @ local)


def limb_ik(kin, betas, orient, transl, target, valid):
    """A pose whose spine and limbs point at ``target``.

    Args:
        kin: :class:`~mirror_pose_ros.body.kinematics.KeypointKinematics`.
        betas: (S,); orient: (3,) root axis-angle; transl: (3,) (both kept).
        target: (25, 3) BODY_25 keypoints (camera frame, metres); valid: (25,) bool.
    Returns:
        body_pose (69,) float64 (the root's rotation is not changed).
    """
    pose = np.zeros(72)
    pose[:3] = orient
    b, t = np.asarray(betas, dtype=np.float64)[None], np.asarray(transl, dtype=np.float64)[None]
    parents = kin.parents

    def forward():
        out = kin.forward(b, pose[None], t)
        # keypoints (25, 3), joints (24, 3), world rotations (24, 3, 3)
        return out['keypoints'][0], out['joints'][0], out['cache'][0][0]

    kp, joints, world = forward()
    if valid[NECK] and valid[MID_HIP]:
        # the spine: the neck swung about the lowest spine joint, a third of the rotation
        # at each of the three (twice: the upper joints' pivots are higher, so one pass
        # turns the neck by less than the angle)
        for _ in range(2):
            pivot = joints[SPINE[0]]
            delta = _swing(kp[NECK] - pivot, target[NECK] - target[MID_HIP] +
                           kp[MID_HIP] - pivot)
            third = cv2.Rodrigues((_to_axis_angle(delta) / 3.0).reshape(3, 1))[0]
            for j in SPINE:
                _local_update(world, parents, j, third, pose)
            kp, joints, world = forward()
    for upper, mid, ku, km, ke, axis in LIMBS:
        if not (valid[ku] and valid[km]):
            continue
        u, u2 = kp[km] - kp[ku], target[km] - target[ku]
        delta, bend = _swing(u, u2), 0.0
        if valid[ke]:
            v2 = target[ke] - target[km]
            normal = cross3(_unit(u2), _unit(v2)) if _unit(v2) is not None else None
            if normal is not None and np.linalg.norm(normal) > STRAIGHT:
                # the flexion axis in world coordinates (the mid joint is straight here)
                w = world[mid] @ np.asarray(axis)
                delta = _triad(u, w, u2, normal / np.linalg.norm(normal))
                bend = float(np.arctan2(np.linalg.norm(cross3(u2, v2)), u2 @ v2))
        _local_update(world, parents, upper, delta, pose)
        pose[3 * mid:3 * mid + 3] = np.asarray(axis) * bend
    # the lower bones' residual swing (the rest limbs are not straight, the keypoints not
    # on the joints): a small correction at the mid joints
    kp, joints, world = forward()
    for _, mid, ku, km, ke, _ in LIMBS:
        if valid[ku] and valid[km] and valid[ke]:
            delta = _swing(kp[ke] - kp[km], target[ke] - target[km])
            _local_update(world, parents, mid, delta, pose)
    return pose[3:]

