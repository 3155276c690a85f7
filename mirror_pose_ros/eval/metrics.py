"""Accuracy metrics on the BODY_15 joints, in millimetres (Fang et al. 2021 protocol).

Convention: inputs in metres, camera frame; root = mid-point of the two hips.
"""

import numpy as np

from mirror_pose_ros.body import keypoints as kpfmt

R_HIP, L_HIP = kpfmt.BODY25.index('right_hip'), kpfmt.BODY25.index('left_hip')


def body15(kp25):
    """(..., 25, 3) BODY_25 -> (..., 15, 3) BODY_15."""
    return np.asarray(kp25)[..., kpfmt.BODY15_IN_BODY25, :]


def root_of(kp25):
    """(..., 25, 3) -> (..., 3): mid-point of the hips."""
    kp25 = np.asarray(kp25)
    return 0.5 * (kp25[..., R_HIP, :] + kp25[..., L_HIP, :])


def _check(pred, gt):
    pred, gt = np.asarray(pred, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape or pred.shape[-1] != 3:
        raise ValueError(f'pred and gt must be equal (..., N, 3), got {pred.shape}, {gt.shape}')
    return pred, gt


def mpjpe(pred, gt):
    """Mean joint error after root alignment. pred, gt: (T, 25, 3) -> (T,) mm."""
    pred, gt = _check(pred, gt)
    p = body15(pred) - root_of(pred)[..., None, :]
    g = body15(gt) - root_of(gt)[..., None, :]
    return 1000.0 * np.linalg.norm(p - g, axis=-1).mean(-1)


def n_mpjpe(pred, gt):
    """MPJPE after one least-squares scale of the root-aligned joints for the whole sequence.

    Stature is not observable from the images, so a wrong guess scales every joint offset
    of a clip alike; one scale per sequence (not per frame, unlike PA-MPJPE's) removes that
    and keeps everything else. (T, 25, 3) -> (T,) mm.
    """
    pred, gt = _check(pred, gt)
    p = body15(pred) - root_of(pred)[..., None, :]
    g = body15(gt) - root_of(gt)[..., None, :]
    s = float((p * g).sum() / max((p * p).sum(), 1e-12))
    return 1000.0 * np.linalg.norm(s * p - g, axis=-1).mean(-1)


def procrustes_align(pred, gt):
    """Similarity transform (s, R, t) of pred onto gt, applied. (N, 3) x2 -> (N, 3)."""
    mp, mg = pred.mean(0), gt.mean(0)
    p, g = pred - mp, gt - mg
    u, s, vt = np.linalg.svd(g.T @ p)
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rot = u @ d @ vt
    scale = np.trace(np.diag(s) @ d) / max((p ** 2).sum(), 1e-12)
    return scale * p @ rot.T + mg


def pa_mpjpe(pred, gt):
    """Mean joint error after similarity Procrustes alignment. (T, 25, 3) -> (T,) mm."""
    pred, gt = _check(pred, gt)
    p, g = body15(pred), body15(gt)
    return np.array([1000.0 * np.linalg.norm(procrustes_align(a, b) - b, axis=-1).mean()
                     for a, b in zip(p.reshape(-1, 15, 3), g.reshape(-1, 15, 3))])


def mrpe(pred, gt):
    """Root position error in camera coordinates. (T, 25, 3) -> (T,) mm."""
    pred, gt = _check(pred, gt)
    return 1000.0 * np.linalg.norm(root_of(pred) - root_of(gt), axis=-1)


def scale_aligned_mrpe(pred, gt):
    """MRPE after one least-squares scale of the predicted roots about the camera centre.

    The absolute scale is not observable from images (scaling the person, the mirror
    distance and the reflection together leaves every image point in place), so this
    separates depth structure from stature guessing. (T, 25, 3) -> (T,) mm, one scale.
    """
    pred, gt = _check(pred, gt)
    rp, rg = root_of(pred).reshape(-1, 3), root_of(gt).reshape(-1, 3)
    s = float((rp * rg).sum() / max((rp * rp).sum(), 1e-12))
    return 1000.0 * np.linalg.norm(s * rp - rg, axis=-1)


def normal_angle_deg(pred, gt):
    """Angle between two plane normals in degrees, sign-insensitive. (3,) x2 -> float."""
    pred, gt = np.asarray(pred, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    c = abs(pred @ gt) / (np.linalg.norm(pred) * np.linalg.norm(gt))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def plane_offset_mm(pred_normal, pred_offset, gt_normal, gt_offset):
    """Offset error (mm) with the normals' signs made to agree."""
    sign = 1.0 if np.dot(pred_normal, gt_normal) >= 0 else -1.0
    return 1000.0 * abs(sign * pred_offset - gt_offset)
