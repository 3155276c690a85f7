"""Initialization from keypoints alone (no CNN): mirror triangulation and single-view
root hypotheses.

The reflection is a second, virtual view. Lines joining a real keypoint to its reflected
counterpart all meet at the vanishing point v0 of the mirror normal, n ~ K^-1 v0. With n
known, each correspondence gives a real point X = lam * r and its reflection
H X + 2 d n = mu * r' (H = I - 2 n n^T), linear and homogeneous in (lam, mu, d): the
body is triangulated up to one global scale, which the body's proportions fix.
"""

import math

import numpy as np

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.geometry.vanishing import homogeneous

TORSO = [kpfmt.BODY25.index(n) for n in ('neck', 'right_shoulder', 'left_shoulder', 'mid_hip',
                                         'right_hip', 'left_hip')]
LEGS = [kpfmt.BODY25.index(n) for n in ('mid_hip', 'right_hip', 'left_hip', 'right_knee',
                                        'left_knee', 'right_ankle', 'left_ankle')]
# Segments whose length fixes the scale of a triangulated body.
SCALE_SEGMENTS = [(kpfmt.BODY25.index(a), kpfmt.BODY25.index(b)) for a, b in (
    ('neck', 'mid_hip'), ('right_shoulder', 'left_shoulder'), ('right_hip', 'left_hip'),
    ('right_hip', 'right_knee'), ('left_hip', 'left_knee'), ('right_knee', 'right_ankle'),
    ('left_knee', 'left_ankle'), ('right_shoulder', 'right_elbow'),
    ('left_shoulder', 'left_elbow'), ('neck', 'nose'))]


def triangulate_with_mirror(real_xy, mirror_xy, K, normal, weights=None):
    """3D points from a real view and its mirror view, up to scale.

    Args:
        real_xy: (N, 2) pixels of real keypoints; mirror_xy: (N, 2) pixels of their
        reflections (in the real body's labelling); K: (3, 3); normal: (3,) unit.
    Returns:
        X: (N, 3) real points, d: plane offset (n . x = d), both up to one positive scale
        (normalized so that the median depth is 1); residual of the linear system.
    """
    n_pts = len(real_xy)
    kinv = np.linalg.inv(K)
    r = homogeneous(real_xy) @ kinv.T
    rm = homogeneous(mirror_xy) @ kinv.T
    h = np.eye(3) - 2.0 * np.outer(normal, normal)
    w = np.ones(n_pts) if weights is None else np.sqrt(np.asarray(weights, dtype=np.float64))
    # point i's three rows: w_i (lambda_i H r_i - mu_i r'_i + 2 d n) = 0
    a = np.zeros((3 * n_pts, 2 * n_pts + 1))
    rows, point = np.arange(3 * n_pts), np.repeat(np.arange(n_pts), 3)
    a[rows, point] = ((r @ h.T) * w[:, None]).reshape(-1)
    a[rows, n_pts + point] = (-rm * w[:, None]).reshape(-1)
    a[:, -1] = (w[:, None] * (2.0 * normal)).reshape(-1)
    # the least singular vector of A, as the least eigenvector of A^T A (2N + 1 square:
    # half an SVD's time; the same vector to 1e-12 while the two least singular values
    # are not within 1e-4 of the largest)
    ev, vec = np.linalg.eigh(a.T @ a)
    sol = vec[:, 0]
    # (the least singular value as |A v|: its square root of the eigenvalue has lost half
    # the digits)
    sv = (math.sqrt(max(float(ev[-1]), 0.0)), float(np.linalg.norm(a @ sol)))
    lam = sol[:n_pts]
    if np.median(lam) < 0:
        sol = -sol
        lam = -lam
    scale = np.median(lam)
    X = r * (lam / scale)[:, None]
    return X, sol[-1] / scale, sv[1] / max(sv[0], 1e-12)


def body_scale(X, reference, valid):
    """Scale s with s * X matching the reference body's segment lengths (median ratio).

    X, reference: (25, 3); valid: (25,) bool.
    """
    ratios = []
    for a, b in SCALE_SEGMENTS:
        if valid[a] and valid[b]:
            la = np.linalg.norm(X[a] - X[b])
            if la > 1e-9:
                ratios.append(np.linalg.norm(reference[a] - reference[b]) / la)
    if not ratios:
        raise ValueError('no body segment visible in both views: cannot fix the scale')
    return float(np.median(ratios))


def kabsch(src, dst, weights=None):
    """Rotation R and translation t minimizing sum w |R src + t - dst|^2. (N, 3) x2."""
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    cs, cd = w @ src, w @ dst
    cov = ((dst - cd) * w[:, None]).T @ (src - cs)
    u, _, vt = np.linalg.svd(cov)
    s = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rot = u @ s @ vt
    return rot, cd - rot @ cs


def robust_kabsch(src, dst, weights=None):
    """Kabsch that survives one wrong point: the best leave-one-out fit by median residual.

    src, dst: (N, 3). Returns R (3, 3), t (3,).
    """
    n = len(src)
    best, best_err = kabsch(src, dst, weights), None
    subsets = [np.arange(n)] + ([np.delete(np.arange(n), i) for i in range(n)] if n >= 4
                                else [])
    for keep in subsets:
        w = None if weights is None else np.asarray(weights)[keep]
        rot, t = kabsch(src[keep], dst[keep], w)
        err = np.median(np.linalg.norm(src @ rot.T + t - dst, axis=1))
        if best_err is None or err < best_err - 1e-12:
            best, best_err = (rot, t), err
    return best


def upright_root_hypotheses(yaws=(0.0, 90.0, 180.0, 270.0), pitch=0.0):
    """Root rotations of a standing body (model +Y up -> camera -Y) facing several ways.

    Returns (H, 3, 3); yaw 0 faces the camera.
    """
    out = []
    for yaw in np.radians(yaws):
        c, s = np.cos(yaw), np.sin(yaw)
        ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        cp, sp = np.cos(pitch), np.sin(pitch)
        rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
        out.append(rx @ ry @ np.diag([1.0, -1.0, -1.0]))
    return np.stack(out)


def depth_from_torso(kp, K, torso_length_m):
    """Rough depth of a person from the pixel length of neck - mid-hip. kp: (25, 3)."""
    neck, hip = kpfmt.BODY25.index('neck'), kpfmt.BODY25.index('mid_hip')
    if kp[neck, 2] > 0 and kp[hip, 2] > 0:
        px = np.linalg.norm(kp[neck, :2] - kp[hip, :2])
    else:
        vis = kp[kp[:, 2] > 0, :2]
        if len(vis) < 2:
            raise ValueError('fewer than two visible keypoints')
        px = np.ptp(vis[:, 1]) / 3.0  # torso ~ a third of the visible height
    return K[0, 0] * torso_length_m / max(px, 1.0)
