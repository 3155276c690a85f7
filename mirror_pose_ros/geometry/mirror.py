"""Mirror planes and reflections.

A plane is {x : n . x = d} with unit normal n (3,) and offset d (metres), in the
camera optical frame (REP-103: +X right, +Y down, +Z forward). The reflection of
a point is x' = (I - 2 n n^T) x + 2 d n (Fang et al. 2021; our ``reflect``
formulation generates the mirrored body this way).
"""

from dataclasses import dataclass, field

import numpy as np
import torch

from mirror_pose_ros.body.lbs import batch_rodrigues


@dataclass
class MirrorPlane:
    """Unit normal (3,), offset d (metres) with n . x = d; how it was obtained."""

    normal: np.ndarray
    offset: float
    source: str = 'unknown'
    extras: dict = field(default_factory=dict)

    def __post_init__(self):
        n = np.asarray(self.normal, dtype=np.float64).reshape(-1)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-9:
            raise ValueError(f'mirror normal must be a finite non-zero (3,) vector, got {n}')
        d = float(self.offset)
        if not np.isfinite(d):
            raise ValueError(f'mirror offset must be finite, got {d!r}')
        # n . x = d holds for the same points after dividing both sides by |n|.
        norm = np.linalg.norm(n)
        self.normal = n / norm
        self.offset = d / norm

    def reflect(self, points):
        """Reflect points (..., 3) across the plane."""
        return reflect_points(np.asarray(points, dtype=np.float64), self.normal, self.offset)


def householder(normal):
    """I - 2 n n^T. normal: (..., 3) unit -> (..., 3, 3)."""
    eye = torch.eye(3, dtype=normal.dtype, device=normal.device) if torch.is_tensor(normal) \
        else np.eye(3)
    outer = normal[..., :, None] * normal[..., None, :]
    return eye - 2.0 * outer


def reflect_points(points, normal, offset):
    """Reflect points across the plane n . x = d.

    Args:
        points: (B, N, 3) or (N, 3); normal: (B, 3) or (3,) unit; offset: (B,) or scalar.
    Returns:
        Same shape as points. Works on numpy arrays and (differentiably) on tensors.
    """
    if points.shape[-1] != 3:
        raise ValueError(f'points must be (..., 3), got {tuple(points.shape)}')
    if torch.is_tensor(points):
        n = normal if normal.ndim == 1 else normal[:, None, :]
        d = offset if not torch.is_tensor(offset) or offset.ndim == 0 else offset[:, None, None]
        signed = (points * n).sum(-1, keepdim=True) - d
        return points - 2.0 * signed * n
    n = np.asarray(normal, dtype=np.float64)
    signed = points @ n - offset if n.ndim == 1 else np.einsum('bnc,bc->bn', points, n) - \
        np.asarray(offset)[:, None]
    nn_ = n if n.ndim == 1 else n[:, None, :]
    return points - 2.0 * signed[..., None] * nn_


def matrix_to_axis_angle(rot):
    """Axis-angle of rotation matrices, stable near 0 and pi.

    Args:
        rot: (N, 3, 3).
    Returns:
        (N, 3) radians.
    """
    # Via the quaternion (Shepperd's method picks the best-conditioned branch).
    m = rot
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    cands = torch.stack([
        torch.stack([1 + tr, m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0],
                     m[:, 1, 0] - m[:, 0, 1]], -1),
        torch.stack([m[:, 2, 1] - m[:, 1, 2], 1 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2],
                     m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0]], -1),
        torch.stack([m[:, 0, 2] - m[:, 2, 0], m[:, 0, 1] + m[:, 1, 0],
                     1 - m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2], m[:, 1, 2] + m[:, 2, 1]], -1),
        torch.stack([m[:, 1, 0] - m[:, 0, 1], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1],
                     1 - m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2]], -1),
    ], dim=1)  # (N, 4, 4): row k is 4 q_k q (unnormalized)
    diag = torch.stack([1 + tr, 1 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2],
                        1 - m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2],
                        1 - m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2]], -1)
    best = diag.argmax(-1)
    q = cands[torch.arange(len(m)), best]
    q = q / q.norm(dim=-1, keepdim=True)
    q = torch.where(q[:, :1] < 0, -q, q)  # w >= 0: angle in [0, pi]
    sin_half = q[:, 1:].norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(sin_half, q[:, :1])
    scale = torch.where(sin_half > 1e-8, angle / sin_half.clamp_min(1e-12),
                        2.0 * torch.ones_like(sin_half))
    return q[:, 1:] * scale


def reflect_body_params(global_orient, body_pose, transl, rest_root, normal, offset):
    """SMPL parameters of a body's mirror image across the plane n . x = d.

    The reflected body is posed with S(theta) (left/right swapped, y/z negated) and a
    root rotation H R0 M (H = I - 2nn^T, M = diag(-1, 1, 1)), and translated so its
    pelvis lands on the reflected pelvis. Exact for a left/right symmetric model.

    Args:
        global_orient: (B, 3); body_pose: (B, 69); transl: (B, 3);
        rest_root: (B, 3) pelvis joint of the shaped rest body (BodyOutput.rest_root);
        normal: (3,) or (B, 3) unit; offset: scalar or (B,).
    Returns:
        (global_orient', body_pose', transl'), each of the input shape.
    """
    from mirror_pose_ros.body.model import flip_pose

    b = global_orient.shape[0]
    n = torch.as_tensor(normal, dtype=global_orient.dtype).expand(b, 3)
    d = torch.as_tensor(offset, dtype=global_orient.dtype).expand(b)
    h = householder(n)  # (B, 3, 3)
    flip_x = torch.diag(global_orient.new_tensor([-1.0, 1.0, 1.0]))
    r0 = batch_rodrigues(global_orient)
    orient = matrix_to_axis_angle(h @ r0 @ flip_x)
    pose = flip_pose(body_pose)
    root = rest_root + transl
    root_reflected = reflect_points(root[:, None], n, d)[:, 0]
    # Same betas, so the mirrored body rotates about the same rest pelvis.
    return orient, pose, root_reflected - rest_root
