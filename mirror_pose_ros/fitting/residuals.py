"""Residual terms of the fitting objectives, pure and batched (B rows).

Each returns residuals r (B, M) whose squares sum to the corresponding cost of
:mod:`~mirror_pose_ros.fitting.losses` (times its weight), so Levenberg-Marquardt can
minimise them: robust terms use r * sigma / sqrt(sigma^2 + r^2), whose square is exactly
Geman-McClure; norm terms (L_s, L_n) use (|x|^2 + eps)^(1/4), whose square is |x|.
"""

import math

import torch


def _check_last(name, t, size):
    if t.shape[-1] != size:
        raise ValueError(f'{name}: last dimension {size} expected, got shape '
                         f'{tuple(t.shape)}')


def robust(r, sigma):
    """Residual whose square is Geman-McClure: r * sigma / sqrt(sigma^2 + r^2)."""
    return r * sigma / torch.sqrt(sigma * sigma + r * r)


def reprojection(pred, observed, scale, sigma):
    """sqrt(confidence)-weighted robust reprojection residuals (L_2d).

    Args:
        pred: (B, K, 2) projected pixels; observed: (B, K, 3) pixels and confidence.
        scale: (B,) the person's height in px / 1000 (residuals in px per 1000 px of it).
        sigma: Geman-McClure scale, in the same units.
    Returns:
        (B, 2K); squares sum to :func:`~mirror_pose_ros.fitting.losses.reprojection_loss`.
    """
    _check_last('reprojection pred', pred, 2)
    _check_last('reprojection observed', observed, 3)
    res = (pred - observed[..., :2]) / scale[:, None, None]
    out = robust(res, sigma) * torch.sqrt(observed[..., 2:3])
    return out.reshape(out.shape[0], -1)


def sqrt_norm(v, eps=1e-10):
    """(|v|^2 + eps)^(1/4) over the last dimension: its square is the norm |v| (smooth at
    0). (..., D) -> (...)."""
    return ((v ** 2).sum(-1) + eps) ** 0.25


def mirror_symmetry(joints, counterpart, weight):
    """L_s (Fang et al. Eq. 4) as residuals: all joint-to-counterpart segments parallel,
    all their midpoints on one plane.

    Args:
        joints, counterpart: (B, N, 3); counterpart[:, i] is the reflection of joint i.
    Returns:
        (B, 2 N^2); squares sum to weight * losses.mirror_symmetry_loss.
    """
    _check_last('mirror_symmetry joints', joints, 3)
    seg = counterpart - joints
    n = seg / seg.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    p = 0.5 * (counterpart + joints)
    nj = n.shape[1]
    cross = torch.cross(n[:, :, None].expand(-1, -1, nj, -1),
                        n[:, None, :].expand(-1, nj, -1, -1), dim=-1)
    coplanar = ((p[:, None, :] - p[:, :, None]) * n[:, :, None]).sum(-1, keepdim=True)
    scale = math.sqrt(weight / (nj * nj))
    b = joints.shape[0]
    return scale * torch.cat([sqrt_norm(cross).reshape(b, -1),
                              sqrt_norm(coplanar).reshape(b, -1)], dim=1)


def mirror_normal(normal, joints, counterpart, weight):
    """L_n (Fang et al. Eq. 5) as residuals: every joint-to-counterpart segment along the
    mirror normal. normal: (3,); joints, counterpart: (B, N, 3). Returns (B, N); squares
    sum to weight * losses.mirror_normal_loss."""
    _check_last('mirror_normal normal', normal, 3)
    seg = counterpart - joints
    ni = seg / seg.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    c = torch.cross(normal.to(ni.dtype).expand_as(ni), ni, dim=-1)
    return math.sqrt(weight / ni.shape[1]) * sqrt_norm(c)


def normal_prior(n, prior, weight):
    """Pull of a unit normal n (B, 3) towards the prior (3,): sqrt(weight) * n x prior,
    (B, 3) (its square is weight * sin^2 of the angle)."""
    _check_last('normal_prior n', n, 3)
    return math.sqrt(weight) * torch.cross(n, prior.to(n.dtype).expand_as(n), dim=-1)


def joint_limits(pose, lower, upper, weight):
    """Hinge outside the anatomical limits: pose (B, 69), lower/upper (69,) -> (B, 69);
    squares sum to weight * losses.joint_limit_loss."""
    return math.sqrt(weight) * (torch.relu(lower - pose) + torch.relu(pose - upper))


def l2(value, reference, weight):
    """sqrt(weight) (value - reference): (B, D) and (B, D) or (D,) -> (B, D)."""
    return math.sqrt(weight) * (value - reference)
