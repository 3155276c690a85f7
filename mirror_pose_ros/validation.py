"""Checks of input values at the boundary, one function per kind of input, ROS-free.

Each raises :class:`InputError` (a ValueError) whose message names the field and says
what is wrong, in one line; the caller refuses the input with that message (a WARN
diagnostic in the nodes, a skipped file in the CLI) and keeps its last good value.
"""

import numpy as np

# Focal lengths (px) outside [MIN, MAX] x the image's larger side are not a camera: a
# 170 deg fisheye is ~0.09 x, a 2.9 deg super-tele ~20 x.
FOCAL_FACTOR_RANGE = (0.05, 50.0)
MAX_IMAGE_SIDE = 100000
MAX_ABS_PIXEL = 1.0e5  # keypoint coordinates without a known image size
KEYPOINT_MARGIN = 0.5  # visible keypoints within this fraction of the image size outside it


class InputError(ValueError):
    """An input value refused at the boundary; ``field`` names it."""

    def __init__(self, field, problem):
        super().__init__(f'{field}: {problem}')
        self.field = field


def check_image_size(size, field='image size'):
    """size: (width, height) in px, each in [1, MAX_IMAGE_SIDE]."""
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        raise InputError(field, f'expected (width, height), got {size!r}') from None
    if not (0 < w <= MAX_IMAGE_SIDE and 0 < h <= MAX_IMAGE_SIDE):
        raise InputError(field, f'{w} x {h} px is not an image size')
    return w, h


def check_camera(K, size, field='camera'):
    """Pinhole intrinsics K (3, 3) of an image of ``size`` (width, height) px.

    Finite; focal lengths positive and within FOCAL_FACTOR_RANGE x the larger side; the
    principal point within the middle half of the image (a real camera's is near the
    centre: (0, 0) or a NaN is a broken calibration, not a lens); last row (0, 0, 1).
    Returns K as a float64 (3, 3) array.
    """
    w, h = check_image_size(size, f'{field} width/height')
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise InputError(f'{field} K', f'expected 3 x 3 values, got shape {K.shape}')
    if not np.all(np.isfinite(K)):
        raise InputError(f'{field} K', 'contains NaN or inf')
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    lo, hi = (f * max(w, h) for f in FOCAL_FACTOR_RANGE)
    for name, f in (('fx', fx), ('fy', fy)):
        if not lo <= f <= hi:
            raise InputError(f'{field} K {name}', f'focal {f:.4g} px outside [{lo:.0f}, '
                             f'{hi:.0f}] px for a {w} x {h} image')
    if not 0.5 <= fx / fy <= 2.0:
        raise InputError(f'{field} K', f'fx / fy = {fx / fy:.3g} (pixels this far from '
                         'square are not a camera)')
    if abs(cx - w / 2) > w / 4 or abs(cy - h / 2) > h / 4:
        raise InputError(f'{field} K principal point', f'({cx:.1f}, {cy:.1f}) px is outside '
                         f'the middle half of the {w} x {h} image')
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or abs(K[1, 0]) > 1e-9:
        raise InputError(f'{field} K', f'not an upper-triangular K with last row (0, 0, 1): '
                         f'{K.reshape(-1).round(4).tolist()}')
    return K


def normal_from_quaternion(q, field='orientation'):
    """The unit vector a quaternion (x, y, z, w) turns +Z onto. The quaternion must be
    finite and of norm 1 within 1% (a zero or garbage quaternion is refused, not read as
    the identity)."""
    q = np.asarray(q, dtype=np.float64).reshape(-1)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise InputError(field, 'quaternion contains NaN or inf')
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 0.01:
        raise InputError(field, f'quaternion norm {norm:.4g}, expected 1')
    x, y, z, w = q / norm
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


class Repairs:
    """Values repaired at the boundary, counted by kind, with the first example of each.

    Real tools write confidences a little above 1 (1.01-1.06: OpenPose, annotators) and -1
    for a point not labelled; these are clamped into [0, 1] (negative: 0, "not seen")
    rather than losing the frame. ``counts``: {kind: number of values}; ``examples``:
    {kind: the first one, unrounded, with where it was}.
    """

    KINDS = {'confidence > 1': 'clamped to 1', 'confidence < 0': 'set to 0 (not seen)'}

    def __init__(self):
        self.counts, self.examples = {}, {}

    def note(self, kind, n, example):
        """Count ``n`` repairs of ``kind``; ``example`` kept if it is the first."""
        if n:
            self.counts[kind] = self.counts.get(kind, 0) + int(n)
            self.examples.setdefault(kind, example)

    def merge(self, other):
        """Add another Repairs' counts (and first examples); returns self."""
        for kind, n in other.counts.items():
            self.note(kind, n, other.examples[kind])
        return self

    def __bool__(self):
        return bool(self.counts)

    def to_json(self):
        """{kind: {values, repair, first}} for summary.json."""
        return {kind: {'values': n, 'repair': self.KINDS[kind], 'first': self.examples[kind]}
                for kind, n in sorted(self.counts.items())}

    def line(self):
        """One line for a log: what was repaired, how often, the first of each."""
        return '; '.join(f'{n} {kind} {self.KINDS[kind]} (first: {self.examples[kind]})'
                         for kind, n in sorted(self.counts.items()))


def repair_confidences(kp, repairs=None, where=''):
    """Keypoints (..., 3) float64 with their confidences clamped into [0, 1] (a copy where any
    changed); each repair counted in ``repairs`` (a :class:`Repairs`), its first example
    named by ``where`` and the joint (index along the second-to-last axis)."""
    conf = kp[..., 2]
    high, low = conf > 1.0, conf < 0.0
    if not (high.any() or low.any()):
        return kp
    if repairs is not None:
        for kind, mask in (('confidence > 1', high), ('confidence < 0', low)):
            if mask.any():
                idx = np.argwhere(mask)[0]
                at = f' at joint {int(idx[-1])}' if kp.ndim >= 2 else ''
                repairs.note(kind, mask.sum(), f'confidence {conf[tuple(idx)]:.4f}{at}'
                             f'{" in " + where if where else ""}')
    kp = kp.copy()
    kp[..., 2] = np.clip(conf, 0.0, 1.0)
    return kp


def check_keypoints(kp, image_size=None, field='keypoints', repairs=None, where=''):
    """kp: (..., 3) pixel x, y, confidence. Finite; confidences clamped into [0, 1]
    (:func:`repair_confidences`, counted in ``repairs``); visible points (confidence > 0)
    within KEYPOINT_MARGIN of the image (or MAX_ABS_PIXEL without a size).
    Returns kp as float64."""
    kp = np.asarray(kp, dtype=np.float64)
    if kp.ndim < 1 or kp.shape[-1] != 3:
        raise InputError(field, f'expected (..., 3) x, y, confidence, got shape {kp.shape}')
    if not np.all(np.isfinite(kp)):
        bad = np.argwhere(~np.isfinite(kp))[0]
        raise InputError(field, f'contains NaN or inf ({kp[tuple(bad)]} at '
                         f'{"joint " + str(int(bad[-2])) + ", " if kp.ndim >= 2 else ""}'
                         f'{"xyc"[int(bad[-1])]})')
    kp = repair_confidences(kp, repairs, where)
    conf = kp[..., 2]
    xy = kp[..., :2][conf > 0]
    if not len(xy):
        return kp
    if image_size is None:
        if np.abs(xy).max() > MAX_ABS_PIXEL:
            raise InputError(f'{field} x/y', f'|coordinate| up to {np.abs(xy).max():.3g} px')
        return kp
    w, h = image_size
    m = KEYPOINT_MARGIN
    inside = (xy[:, 0] >= -m * w) & (xy[:, 0] <= (1 + m) * w) & \
        (xy[:, 1] >= -m * h) & (xy[:, 1] <= (1 + m) * h)
    if not inside.all():
        bad = xy[~inside][0]
        raise InputError(f'{field} x/y', f'{int((~inside).sum())} visible point(s) far '
                         f'outside the {w} x {h} image, e.g. ({bad[0]:.4g}, {bad[1]:.4g})')
    return kp
