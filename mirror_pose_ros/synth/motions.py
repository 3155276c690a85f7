"""Gym and dance motions from keyframes with smooth interpolation and joint limits.

Each motion is a rest key and one or two peak keys (dicts of SMPL joint -> axis-angle in
the model frame: +X left, +Y up, +Z forward) plus a vertical lift; a cycle eases from rest
to a peak and back with a raised-cosine profile (C1-continuous).
"""

import numpy as np

from mirror_pose_ros.body.keypoints import SMPL24
from mirror_pose_ros.body.limits import body_pose_limits

# Arms relaxed at the sides, elbows slightly bent.
REST = {'left_shoulder': (0.0, 0.0, -1.25), 'right_shoulder': (0.0, 0.0, 1.25),
        'left_elbow': (0.0, -0.25, 0.0), 'right_elbow': (0.0, 0.25, 0.0)}
ARMS_FORWARD = {'left_shoulder': (0.0, -1.35, 0.0), 'right_shoulder': (0.0, 1.35, 0.0),
                'left_elbow': (0.0, -0.1, 0.0), 'right_elbow': (0.0, 0.1, 0.0)}
ARMS_UP = {'left_shoulder': (0.0, 0.0, 1.2), 'right_shoulder': (0.0, 0.0, -1.2),
           'left_elbow': (0.0, -0.1, 0.0), 'right_elbow': (0.0, 0.1, 0.0)}
ARMS_FOLDED = {'left_shoulder': (0.0, -0.5, -1.1), 'right_shoulder': (0.0, 0.5, 1.1),
               'left_elbow': (0.0, -2.1, 0.0), 'right_elbow': (0.0, 2.1, 0.0)}


def _merge(*keys):
    out = {}
    for k in keys:
        out.update(k)
    return out


MOTIONS = {
    'squat': [_merge(ARMS_FORWARD, {
        'left_hip': (-1.45, 0.0, 0.15), 'right_hip': (-1.45, 0.0, -0.15),
        'left_knee': (2.0, 0.0, 0.0), 'right_knee': (2.0, 0.0, 0.0),
        'left_ankle': (-0.45, 0.0, 0.0), 'right_ankle': (-0.45, 0.0, 0.0),
        'spine1': (0.35, 0.0, 0.0)})],
    'lunge': [
        {'left_hip': (-1.25, 0.0, 0.0), 'left_knee': (1.5, 0.0, 0.0),
         'right_hip': (0.35, 0.0, 0.0), 'right_knee': (1.3, 0.0, 0.0),
         'right_ankle': (0.4, 0.0, 0.0), 'left_ankle': (-0.2, 0.0, 0.0)},
        {'right_hip': (-1.25, 0.0, 0.0), 'right_knee': (1.5, 0.0, 0.0),
         'left_hip': (0.35, 0.0, 0.0), 'left_knee': (1.3, 0.0, 0.0),
         'left_ankle': (0.4, 0.0, 0.0), 'right_ankle': (-0.2, 0.0, 0.0)}],
    'jumping_jack': [_merge(ARMS_UP, {'left_hip': (0.0, 0.0, 0.4),
                                      'right_hip': (0.0, 0.0, -0.4)})],
    'arm_raises': [ARMS_FORWARD, ARMS_UP],
    'torso_twist': [
        _merge(ARMS_FOLDED, {'spine1': (0.0, 0.3, 0.0), 'spine2': (0.0, 0.3, 0.0),
                             'spine3': (0.0, 0.3, 0.0), 'neck': (0.0, -0.3, 0.0)}),
        _merge(ARMS_FOLDED, {'spine1': (0.0, -0.3, 0.0), 'spine2': (0.0, -0.3, 0.0),
                             'spine3': (0.0, -0.3, 0.0), 'neck': (0.0, 0.3, 0.0)})],
    'bending': [{'spine1': (0.45, 0.0, 0.0), 'spine2': (0.4, 0.0, 0.0),
                 'spine3': (0.35, 0.0, 0.0), 'left_hip': (-0.9, 0.0, 0.0),
                 'right_hip': (-0.9, 0.0, 0.0), 'neck': (-0.3, 0.0, 0.0)}],
    'jump': [_merge(ARMS_UP, {'left_ankle': (0.5, 0.0, 0.0), 'right_ankle': (0.5, 0.0, 0.0),
                              'left_knee': (0.4, 0.0, 0.0), 'right_knee': (0.4, 0.0, 0.0)})],
}
# Vertical lift of the root at the peak of each key (metres; the jumps leave the floor).
LIFT = {'jumping_jack': 0.08, 'jump': 0.35}


def _key_vector(key):
    v = np.zeros((24, 3))
    for name, aa in key.items():
        v[SMPL24.index(name)] = aa
    return v[1:].reshape(-1)


def motion_sequence(name, frames, fps, rng, amplitude=None, period_s=None, noise=0.08):
    """Body poses of one motion clip.

    Args:
        name: a key of MOTIONS; frames: count; fps: frame rate; rng: numpy Generator.
        amplitude: scale of the peak (default random 0.7-1.1); period_s: seconds per
        cycle (default random 1.2-2.2); noise: std of a smooth per-joint wobble (rad).
    Returns:
        body_pose (frames, 69) radians within the joint limits, lift (frames,) metres.
    """
    if name not in MOTIONS:
        raise ValueError(f'unknown motion {name!r}; choose from {sorted(MOTIONS)}')
    amplitude = rng.uniform(0.7, 1.1) if amplitude is None else amplitude
    period_s = rng.uniform(1.2, 2.2) if period_s is None else period_s
    rest = _key_vector(REST)
    peaks = [_key_vector(_merge(REST, k)) for k in MOTIONS[name]]
    t = np.arange(frames) / fps
    phase = (t / period_s + rng.uniform(0, 1)) % len(peaks)
    which = np.floor(phase).astype(int)
    w = 0.5 - 0.5 * np.cos(2 * np.pi * (phase - which))  # 0 -> 1 -> 0 per key
    peak = np.stack([peaks[i] for i in which])
    pose = rest + amplitude * w[:, None] * (peak - rest)
    # Smooth wobble: a few low-frequency sinusoids per component.
    for _ in range(3):
        freq = rng.uniform(0.1, 0.6, size=69)
        ph = rng.uniform(0, 2 * np.pi, size=69)
        pose += (noise / np.sqrt(3)) * np.sin(2 * np.pi * freq * t[:, None] + ph)
    lo, hi = body_pose_limits()
    pose = np.clip(pose, lo, hi)
    lift = LIFT.get(name, 0.0) * amplitude * w
    return pose, lift
