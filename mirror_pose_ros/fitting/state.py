"""Per-frame observation tensors of the fitter, a frame in the fitting, and small helpers
on keypoints."""

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class Data:
    """Observation tensors of one frame (B = 1), or of one frame per batch row."""

    real: torch.Tensor          # (B, 25, 3) pixels x, y and confidence
    mirror: torch.Tensor        # (B, 25, 3) detector labels, or None
    scale_real: torch.Tensor    # (B,) person height in px / 1000
    scale_mirror: torch.Tensor  # (B,)
    X3d: torch.Tensor = None    # (B, 25, 3) triangulated keypoints (reflect init), metres
    w3d: torch.Tensor = None    # (B, 25) their weights
    # (B = 1, from :meth:`of`: real (25, 3), mirror (25, 3) or None, scale_real and
    # scale_mirror as float64 numpy, which the analytic path reads without converting)
    arrays: tuple = None

    def take(self, rows):
        """The observations of batch rows ``rows`` (N,) long, one per row (B = N)."""
        def pick(t):
            return None if t is None else t[rows] if t.shape[0] > 1 else t
        return Data(pick(self.real), pick(self.mirror), pick(self.scale_real),
                    pick(self.scale_mirror), pick(self.X3d), pick(self.w3d))

    @classmethod
    def of(cls, obs):
        """From an :class:`~mirror_pose_ros.types.Observation` (float64, B = 1)."""
        real_np = np.array(obs.real, dtype=np.float64)
        mirror_np = None if obs.mirror is None else np.array(obs.mirror, dtype=np.float64)
        sr = person_scale(real_np)
        sm = person_scale(mirror_np) if mirror_np is not None else 1.0
        return cls(real=torch.from_numpy(real_np)[None],
                   mirror=None if mirror_np is None else torch.from_numpy(mirror_np)[None],
                   scale_real=torch.tensor([sr], dtype=torch.float64),
                   scale_mirror=torch.tensor([sm], dtype=torch.float64),
                   arrays=(real_np, mirror_np, sr, sm))


@dataclass
class Frame:
    """One frame between the fitter's begin_frame, its solve and end_frame."""

    raw: object                  # the Observation as given
    obs: object                  # ... its left/right swaps corrected
    data: Data
    previous: dict = None        # the warm start's state, or None: a cold start
    jumped: bool = False         # the views were far from the warm start's (cold)
    swaps: int = 0
    applied: bool = False        # a shape window's beta applied before the solve
    spent: float = 0.0           # seconds of this frame's own work so far
    shared: bool = False         # some of its solve ran stacked with other bodies' (spent
                                 # holds a share of it: not a cold start's time alone)
    solved: tuple = None         # (state, evaluations, cost) once solved


BODY_KEYS = ('betas', 'global_orient', 'body_pose', 'transl')


def body_key(state):
    """Bytes that tell row 0 of a state's body apart (its betas, pose and translation as
    stored): a cached body of the same key is this body."""
    return b''.join(state[k].detach()[0].numpy().tobytes() for k in BODY_KEYS)


def person_scale(kp):
    """The person's apparent size (px / 1000): the larger extent of the visible keypoints
    (at least 50 px); 0.3 with fewer than 2 visible. kp: (25, 3)."""
    vis = kp[kp[:, 2] > 0, :2]
    if len(vis) < 2:
        return 0.3
    return max(float((vis.max(0) - vis.min(0)).max()), 50.0) / 1000.0
