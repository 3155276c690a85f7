"""Anatomical joint limits on SMPL axis-angle components (model frame: +X left, +Y up,
+Z forward). Approximate ranges of motion from the kinesiology literature, written for the
SMPL joint axes (e.g. hip flexion is a negative rotation about +X, knee flexion positive).
Used by the fitting prior (a hinge penalty outside the ranges) and to keep synthetic
motions plausible. They are limits, not a pose distribution.
"""

import numpy as np

from mirror_pose_ros.body.keypoints import SMPL24

_SYMMETRIC = {  # joint: ((x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi)) for the LEFT side
    'hip': ((-2.4, 0.7), (-0.9, 0.9), (-0.6, 1.3)),
    'knee': ((-0.1, 2.7), (-0.35, 0.35), (-0.25, 0.25)),
    'ankle': ((-0.9, 1.0), (-0.6, 0.6), (-0.5, 0.5)),
    'foot': ((-0.4, 0.6), (-0.3, 0.3), (-0.3, 0.3)),
    'collar': ((-0.5, 0.5), (-0.5, 0.5), (-0.5, 0.6)),
    'shoulder': ((-1.9, 1.9), (-2.0, 1.6), (-1.9, 1.8)),
    'elbow': ((-1.7, 1.7), (-2.7, 0.1), (-0.35, 0.35)),
    'wrist': ((-1.2, 1.2), (-1.2, 1.2), (-1.2, 1.2)),
    'hand': ((-0.6, 0.6), (-0.6, 0.6), (-0.6, 0.6)),
}
_CENTRAL = {
    'spine1': ((-0.6, 1.0), (-0.7, 0.7), (-0.5, 0.5)),
    'spine2': ((-0.5, 0.8), (-0.6, 0.6), (-0.5, 0.5)),
    'spine3': ((-0.5, 0.8), (-0.6, 0.6), (-0.5, 0.5)),
    'neck': ((-0.7, 0.9), (-1.0, 1.0), (-0.6, 0.6)),
    'head': ((-0.6, 0.7), (-0.8, 0.8), (-0.5, 0.5)),
}


def body_pose_limits():
    """Lower and upper limits of the 69 body-pose components (joints 1..23), radians."""
    lo = np.zeros((23, 3))
    hi = np.zeros((23, 3))
    for j, name in enumerate(SMPL24[1:]):
        if name in _CENTRAL:
            rng = np.array(_CENTRAL[name])
        else:
            side, base = name.split('_', 1)
            rng = np.array(_SYMMETRIC[base])
            if side == 'right':  # mirror: y and z ranges change sign
                rng = rng.copy()
                rng[1:] = -rng[1:, ::-1]
        lo[j], hi[j] = rng[:, 0], rng[:, 1]
    return lo.reshape(-1), hi.reshape(-1)


def neutral_body_pose():
    """A relaxed standing pose (arms ~30 degrees from the body, elbows slightly bent):
    the reference of the fitting's pose prior and the start of every cold fit. SMPL's zero
    pose (a T-pose) is a poor reference for people in gyms: their arms are mostly down.
    (69,) radians."""
    pose = np.zeros((24, 3))
    pose[SMPL24.index('left_shoulder')] = (0.0, 0.0, -1.0)
    pose[SMPL24.index('right_shoulder')] = (0.0, 0.0, 1.0)
    pose[SMPL24.index('left_elbow')] = (0.0, -0.2, 0.0)
    pose[SMPL24.index('right_elbow')] = (0.0, 0.2, 0.0)
    return pose[1:].reshape(-1)
