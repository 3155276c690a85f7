"""Keypoint formats: names, left/right permutations and how a body model makes them.

A detector labels a mirror image by how it looks, so the reflection of the real
left wrist is detected as a right wrist. ``FLIP[fmt]`` is the permutation that
relabels one into the other: ``kp_mirror_as_real = kp_mirror[FLIP[fmt]]``.
"""

SMPL24 = [
    'pelvis', 'left_hip', 'right_hip', 'spine1', 'left_knee', 'right_knee', 'spine2',
    'left_ankle', 'right_ankle', 'spine3', 'left_foot', 'right_foot', 'neck',
    'left_collar', 'right_collar', 'head', 'left_shoulder', 'right_shoulder',
    'left_elbow', 'right_elbow', 'left_wrist', 'right_wrist', 'left_hand', 'right_hand',
]
SMPL24_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19,
                  20, 21]

BODY25 = [
    'nose', 'neck', 'right_shoulder', 'right_elbow', 'right_wrist', 'left_shoulder',
    'left_elbow', 'left_wrist', 'mid_hip', 'right_hip', 'right_knee', 'right_ankle',
    'left_hip', 'left_knee', 'left_ankle', 'right_eye', 'left_eye', 'right_ear', 'left_ear',
    'left_big_toe', 'left_small_toe', 'left_heel', 'right_big_toe', 'right_small_toe',
    'right_heel',
]

COCO17 = [
    'nose', 'left_eye', 'right_eye', 'left_ear', 'right_ear', 'left_shoulder',
    'right_shoulder', 'left_elbow', 'right_elbow', 'left_wrist', 'right_wrist', 'left_hip',
    'right_hip', 'left_knee', 'right_knee', 'left_ankle', 'right_ankle',
]

FORMATS = {'smpl24': SMPL24, 'body25': BODY25, 'coco17': COCO17}

# BODY_15: the joints the metrics are computed on (Fang et al. 2021 evaluate these).
BODY15_NAMES = ['nose', 'neck', 'right_shoulder', 'right_elbow', 'right_wrist',
                'left_shoulder', 'left_elbow', 'left_wrist', 'mid_hip', 'right_hip',
                'right_knee', 'right_ankle', 'left_hip', 'left_knee', 'left_ankle']
BODY15_IN_BODY25 = [BODY25.index(n) for n in BODY15_NAMES]


def flip_name(name):
    """The name of the mirror-symmetric counterpart ('left_x' <-> 'right_x')."""
    if name.startswith('left_'):
        return 'right_' + name[5:]
    if name.startswith('right_'):
        return 'left_' + name[6:]
    return name


def flip_permutation(names):
    """Index of each name's left/right counterpart in the same list."""
    return [names.index(flip_name(n)) for n in names]


FLIP = {fmt: flip_permutation(names) for fmt, names in FORMATS.items()}

# Skeleton edges for drawing (pairs of names), per format.
BODY25_EDGES = [
    ('neck', 'nose'), ('neck', 'right_shoulder'), ('right_shoulder', 'right_elbow'),
    ('right_elbow', 'right_wrist'), ('neck', 'left_shoulder'), ('left_shoulder', 'left_elbow'),
    ('left_elbow', 'left_wrist'), ('neck', 'mid_hip'), ('mid_hip', 'right_hip'),
    ('right_hip', 'right_knee'), ('right_knee', 'right_ankle'), ('mid_hip', 'left_hip'),
    ('left_hip', 'left_knee'), ('left_knee', 'left_ankle'), ('nose', 'right_eye'),
    ('right_eye', 'right_ear'), ('nose', 'left_eye'), ('left_eye', 'left_ear'),
    ('left_ankle', 'left_heel'), ('left_ankle', 'left_big_toe'),
    ('left_big_toe', 'left_small_toe'), ('right_ankle', 'right_heel'),
    ('right_ankle', 'right_big_toe'), ('right_big_toe', 'right_small_toe'),
]


def edges(fmt):
    """Skeleton edges of a format as index pairs."""
    names = FORMATS[fmt]
    if fmt == 'body25':
        pairs = BODY25_EDGES
    elif fmt == 'smpl24':
        return [(SMPL24_PARENTS[i], i) for i in range(1, 24)]
    else:
        pairs = [p for p in BODY25_EDGES if p[0] in names and p[1] in names]
    return [(names.index(a), names.index(b)) for a, b in pairs]


def coco17_to_body25(kp):
    """Convert COCO-17 keypoints to BODY_25 (neck and mid-hip from their neighbours).

    Args:
        kp: (..., 17, 3) pixel x, y, confidence.
    Returns:
        (..., 25, 3); feet are zero (confidence 0); neck/mid-hip get the lower
        confidence of their two sources and zero when either is missing.
    """
    import numpy as np

    kp = np.asarray(kp, dtype=np.float64)
    if kp.shape[-2:] != (17, 3):
        raise ValueError(f'coco17_to_body25 expects (..., 17, 3), got {kp.shape}')
    out = np.zeros(kp.shape[:-2] + (25, 3))
    for i, name in enumerate(BODY25):
        if name in COCO17:
            out[..., i, :] = kp[..., COCO17.index(name), :]
    for name, (a, b) in (('neck', ('left_shoulder', 'right_shoulder')),
                         ('mid_hip', ('left_hip', 'right_hip'))):
        pa, pb = kp[..., COCO17.index(a), :], kp[..., COCO17.index(b), :]
        conf = np.minimum(pa[..., 2], pb[..., 2])
        i = BODY25.index(name)
        out[..., i, :2] = 0.5 * (pa[..., :2] + pb[..., :2])
        out[..., i, 2] = conf
        out[..., i, :2] *= (conf > 0)[..., None]
    return out
