"""Pinhole projection. Convention: camera optical frame, metres -> pixels."""

import torch


def project(points, K, eps=1e-6):
    """Project camera-frame points to pixels.

    Args:
        points: (B, N, 3) metres, z forward.
        K: (3, 3) or (B, 3, 3) intrinsics.
    Returns:
        (B, N, 2) pixels. Depth is clamped at eps (points behind the camera get
        large but finite coordinates, so losses stay finite).
    """
    if points.shape[-1] != 3:
        raise ValueError(f'project expects (..., 3) points, got {tuple(points.shape)}')
    z = points[..., 2:3].clamp_min(eps)
    xy = points[..., :2] / z
    if K.ndim == 2:
        return xy * torch.stack([K[0, 0], K[1, 1]]) + torch.stack([K[0, 2], K[1, 2]])
    f = torch.stack([K[:, 0, 0], K[:, 1, 1]], -1)[:, None]
    c = torch.stack([K[:, 0, 2], K[:, 1, 2]], -1)[:, None]
    return xy * f + c
