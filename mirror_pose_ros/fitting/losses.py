"""Pure loss terms of the fitting objectives (Fang et al. 2021, Sec. 3; SMPLify).

All take batched tensors and return a (B,) tensor, so a batch of frames or of
hypotheses is scored at once.
"""

import torch


def gmof(x, sigma):
    """Geman-McClure robust penalty sigma^2 x^2 / (sigma^2 + x^2), elementwise."""
    x2 = x * x
    return sigma * sigma * x2 / (sigma * sigma + x2)


def reprojection_loss(pred, observed, scale, sigma):
    """Confidence-weighted robust reprojection error (L_2d).

    Args:
        pred: (B, K, 2) projected pixels; observed: (B, K, 3) pixels and confidence.
        scale: (B,) pixels per unit (e.g. the person's box height / 1000), so the term
            does not depend on how large the person appears; sigma: gmof scale, same units.
    Returns:
        (B,) sum over keypoints of conf * gmof(residual / scale) over x and y.
    """
    res = (pred - observed[..., :2]) / scale[:, None, None]
    return (observed[..., 2:3] * gmof(res, sigma)).sum(dim=(1, 2))


def joint_limit_loss(body_pose, lower, upper):
    """Squared hinge outside the anatomical limits. body_pose: (B, 69); lower/upper: (69,)."""
    return (torch.relu(lower - body_pose) ** 2 + torch.relu(body_pose - upper) ** 2).sum(-1)


def l2_prior(value, reference):
    """||value - reference||^2 per batch row. (B, D), (B, D) or (D,) -> (B,)."""
    return ((value - reference) ** 2).sum(-1)


def mirror_symmetry_loss(joints, mirror_joints, weights=None):
    """L_s: all joint-to-reflection segments parallel, all midpoints on one plane.

    L_s = sum_{i,j} ||n_i x n_j|| + |n_i . (p_j - p_i)|, with n_i the unit direction from
    joint i to its mirrored counterpart and p_i their midpoint (Eq. 4 of Fang et al.).

    Args:
        joints, mirror_joints: (B, N, 3); mirror_joints[:, i] is the counterpart of joint i.
        weights: (B, N) or None, e.g. keypoint visibility.
    Returns:
        (B,) mean over pairs.
    """
    seg = mirror_joints - joints
    n = seg / seg.norm(dim=-1, keepdim=True).clamp_min(1e-8)  # (B, N, 3)
    p = 0.5 * (mirror_joints + joints)
    # sqrt(. + eps): the norm's gradient is undefined at exactly parallel segments.
    pair = torch.cross(n[:, :, None].expand(-1, -1, n.shape[1], -1),
                       n[:, None, :].expand(-1, n.shape[1], -1, -1), dim=-1)
    cross = torch.sqrt((pair ** 2).sum(-1) + 1e-12)  # (B, N, N)
    coplanar = ((p[:, None, :] - p[:, :, None]) * n[:, :, None]).sum(-1).abs()  # (B, N, N)
    w = torch.ones(joints.shape[:2], dtype=joints.dtype) if weights is None else weights
    ww = w[:, :, None] * w[:, None, :]
    return ((cross + coplanar) * ww).sum((1, 2)) / ww.sum((1, 2)).clamp_min(1e-8)


def mirror_normal_loss(normal, joints, mirror_joints, weights=None):
    """L_n = sum_i ||n x n_i||: segments parallel to the known mirror normal.

    Args:
        normal: (3,) or (B, 3) unit; joints, mirror_joints: (B, N, 3).
    Returns:
        (B,) mean over joints.
    """
    seg = mirror_joints - joints
    ni = seg / seg.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    nn_ = normal if normal.ndim == 2 else normal[None]
    c = torch.cross(nn_[:, None].expand_as(ni), ni, dim=-1)
    val = torch.sqrt((c ** 2).sum(-1) + 1e-12)
    w = torch.ones(joints.shape[:2], dtype=joints.dtype) if weights is None else weights
    return (val * w).sum(-1) / w.sum(-1).clamp_min(1e-8)
