"""Keypoint layouts of pose detectors, mapped to BODY_25 (what the rest of the pipeline takes).

``to_body25(kp, layout)``: (..., K, 3) x, y, confidence in the layout's order -> (..., 25, 3);
joints the layout lacks get confidence 0; neck and mid-hip are the midpoints of the
shoulders and hips, with the lower of their two confidences (0 when either is missing).
"""

import numpy as np

from mirror_pose_ros.body.keypoints import BODY25, COCO17

# BlazePose (MediaPipe Pose): 33 landmarks.
BLAZEPOSE33 = [
    'nose', 'left_eye_inner', 'left_eye', 'left_eye_outer', 'right_eye_inner', 'right_eye',
    'right_eye_outer', 'left_ear', 'right_ear', 'mouth_left', 'mouth_right', 'left_shoulder',
    'right_shoulder', 'left_elbow', 'right_elbow', 'left_wrist', 'right_wrist', 'left_pinky',
    'right_pinky', 'left_index', 'right_index', 'left_thumb', 'right_thumb', 'left_hip',
    'right_hip', 'left_knee', 'right_knee', 'left_ankle', 'right_ankle', 'left_heel',
    'right_heel', 'left_foot_index', 'right_foot_index',
]
# COCO-WholeBody: COCO-17, then 6 foot points, then face (68) and hands (2 x 21).
WHOLEBODY_FEET = ['left_big_toe', 'left_small_toe', 'left_heel', 'right_big_toe',
                  'right_small_toe', 'right_heel']
COCO_WHOLEBODY = COCO17 + WHOLEBODY_FEET + [f'face_{i}' for i in range(68)] + \
    [f'{s}_hand_{i}' for s in ('left', 'right') for i in range(21)]

# Our name for a layout's point, where the names differ.
ALIASES = {'blazepose33': {'left_foot_index': 'left_big_toe',
                           'right_foot_index': 'right_big_toe'}}
LAYOUTS = {'body25': BODY25, 'coco17': COCO17, 'coco_wholebody': COCO_WHOLEBODY,
           'blazepose33': BLAZEPOSE33}
DERIVED = {'neck': ('left_shoulder', 'right_shoulder'), 'mid_hip': ('left_hip', 'right_hip')}


def _index(layout):
    names = LAYOUTS[layout]
    alias = ALIASES.get(layout, {})
    return {alias.get(n, n): i for i, n in enumerate(names)}


def to_body25(kp, layout):
    """(..., K, 3) keypoints of ``layout`` (a key of LAYOUTS) -> (..., 25, 3) BODY_25."""
    if layout not in LAYOUTS:
        raise ValueError(f'unknown keypoint layout {layout!r}; known: {sorted(LAYOUTS)}')
    kp = np.asarray(kp, dtype=np.float64)
    k = len(LAYOUTS[layout])
    if kp.shape[-2:] != (k, 3):
        raise ValueError(f'{layout} keypoints are (..., {k}, 3), got {kp.shape}')
    index = _index(layout)
    out = np.zeros(kp.shape[:-2] + (25, 3))
    for i, name in enumerate(BODY25):
        if name in index:
            out[..., i, :] = kp[..., index[name], :]
        elif name in DERIVED:
            a, b = (kp[..., index[n], :] for n in DERIVED[name])
            conf = np.minimum(a[..., 2], b[..., 2])
            out[..., i, :2] = 0.5 * (a[..., :2] + b[..., :2]) * (conf > 0)[..., None]
            out[..., i, 2] = conf
    return out
