"""Small typed values handed from one stage to the next (observations -> calibration ->
fitting -> outputs). numpy arrays; shapes in the field docs.

Convention: pixels for 2D (x right, y down), metres in the camera optical frame
(REP-103: +X right, +Y down, +Z forward) for 3D, axis-angle radians.
"""

from dataclasses import dataclass, field
from typing import Optional

import numpy as np


def _array(value, shape, name, dtype=np.float64):
    arr = np.asarray(value, dtype=dtype)
    if arr.shape != shape:
        raise ValueError(f'{name} must be {shape}, got {arr.shape}')
    return arr


@dataclass
class Observation:
    """2D keypoints of the real person and of the reflection in one image.

    real, mirror: (25, 3) BODY_25 pixel x, y, confidence (0 = missing). ``mirror``
    keeps the labels a detector gives the reflection (its "left wrist" is the
    reflection of the real right wrist). image_size: (width, height). stamp: seconds.
    """

    real: np.ndarray
    mirror: Optional[np.ndarray]
    image_size: tuple
    stamp: float = 0.0
    frame: str = ''

    def __post_init__(self):
        self.real = _array(self.real, (25, 3), 'Observation.real')
        if self.mirror is not None:
            self.mirror = _array(self.mirror, (25, 3), 'Observation.mirror')
        for name, kp in (('real', self.real), ('mirror', self.mirror)):
            if kp is not None and not np.all(np.isfinite(kp)):
                raise ValueError(f'Observation.{name} has NaN or inf values')
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))


@dataclass
class Camera:
    """Pinhole intrinsics K (3, 3); how they were obtained ('given', 'edges', 'auto', ...)."""

    K: np.ndarray
    source: str = 'given'

    def __post_init__(self):
        self.K = _array(self.K, (3, 3), 'Camera.K')
        if not (self.K[0, 0] > 0 and self.K[1, 1] > 0):
            raise ValueError(f'Camera.K must have positive focal lengths, got {self.K[0, 0]}, '
                             f'{self.K[1, 1]}')

    @property
    def focal(self):
        """Mean of fx and fy (px)."""
        return float(0.5 * (self.K[0, 0] + self.K[1, 1]))

    @staticmethod
    def from_focal(focal, image_size, source='given'):
        """A Camera of focal ``focal`` px, principal point at the image centre."""
        w, h = image_size
        return Camera(np.array([[focal, 0.0, w / 2.0], [0.0, focal, h / 2.0],
                                [0.0, 0.0, 1.0]]), source)


@dataclass
class BodyParams:
    """SMPL parameters: betas (10,), global_orient (3,), body_pose (69,), transl (3,)."""

    betas: np.ndarray
    global_orient: np.ndarray
    body_pose: np.ndarray
    transl: np.ndarray

    def __post_init__(self):
        self.betas = np.asarray(self.betas, dtype=np.float64).reshape(-1)
        self.global_orient = _array(self.global_orient, (3,), 'BodyParams.global_orient')
        self.body_pose = _array(self.body_pose, (69,), 'BodyParams.body_pose')
        self.transl = _array(self.transl, (3,), 'BodyParams.transl')


@dataclass
class FitResult:
    """One fitted frame.

    real, mirror: BodyParams of the real body and of its reflection (the reflection's
    parameters are those of the mirrored body, posed with S(theta)).
    plane_normal (3,), plane_offset: the mirror plane n . x = d (camera frame, metres).
    joints / mirror_joints: (24, 3); keypoints / mirror_keypoints: (25, 3) BODY_25,
    camera frame (mirror keypoints labelled as a detector labels the reflection).
    reproj_px_real / reproj_px_mirror: median reprojection error of the visible keypoints.
    """

    real: BodyParams
    mirror: Optional[BodyParams]
    plane_normal: Optional[np.ndarray]
    plane_offset: Optional[float]
    joints: np.ndarray
    keypoints: np.ndarray
    mirror_joints: Optional[np.ndarray]
    mirror_keypoints: Optional[np.ndarray]
    reproj_px_real: float
    reproj_px_mirror: Optional[float]
    iterations: int
    time_ms: float
    method: str
    extras: dict = field(default_factory=dict)
