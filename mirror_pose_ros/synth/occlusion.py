"""Which keypoints the bodies in front hide, in the image.

A body's silhouette is approximated by capsules round its bones and a quadrilateral for
its torso, projected with the camera (radii in metres, scaled by the bone's depth). A
keypoint is hidden when it falls inside the silhouette of a body nearer the camera:

- a person hides any reflection (every real body is on the camera's side of the mirror,
  so in front of the mirror surface every reflected ray crosses);
- between people, and between reflections (the mirror world keeps the depth order, by
  virtual depth), the nearer body, by the mean depth of its torso, hides the farther.

This is what the detections of the synthetic scenes lacked: a reflection almost straight
behind its person (the two views then barely triangulate) was seen in full.

Shapes: ``kp3d`` (B, T, 25, 3) camera-frame keypoints of B bodies (reflections as a
detector labels them), ``real`` (B,) bool; returns (B, T, 25) bool, True where hidden.
"""

import numpy as np

from mirror_pose_ros.body import keypoints as kpfmt

_I = kpfmt.BODY25.index
# (a, b, radius m): arms, legs, neck and head.
BONES = [(_I(s + a), _I(s + b), r) for s in ('left_', 'right_') for a, b, r in (
    ('shoulder', 'elbow', 0.055), ('elbow', 'wrist', 0.045), ('hip', 'knee', 0.08),
    ('knee', 'ankle', 0.06), ('ankle', 'big_toe', 0.045), ('ankle', 'heel', 0.045))] + [
    (_I('neck'), _I('nose'), 0.09), (_I('neck'), _I('mid_hip'), 0.15)]
TORSO = [_I('right_shoulder'), _I('left_shoulder'), _I('left_hip'), _I('right_hip')]
TORSO_IDS = TORSO + [_I('neck'), _I('mid_hip')]


def _segment_distance(p, a, b):
    """Distances from points p (..., N, 2) to segments a-b (..., S, 2): (..., N, S)."""
    ab = b - a                                                   # (..., S, 2)
    ap = p[..., :, None, :] - a[..., None, :, :]                 # (..., N, S, 2)
    den = np.maximum((ab * ab).sum(-1), 1e-9)[..., None, :]
    t = np.clip((ap * ab[..., None, :, :]).sum(-1) / den, 0.0, 1.0)
    closest = a[..., None, :, :] + t[..., None] * ab[..., None, :, :]
    return np.linalg.norm(p[..., :, None, :] - closest, axis=-1)


def _inside_quad(p, quad):
    """Points p (T, N, 2) inside the quadrilaterals quad (T, 4, 2) (either winding, convex
    or not: the even-odd rule): (T, N) bool."""
    inside = np.zeros(p.shape[:2], bool)
    x, y = p[..., 0], p[..., 1]
    for i in range(4):
        x1, y1 = quad[:, i, 0, None], quad[:, i, 1, None]
        x2, y2 = quad[:, (i + 1) % 4, 0, None], quad[:, (i + 1) % 4, 1, None]
        crosses = (y1 > y) != (y2 > y)
        xs = x1 + (y - y1) * (x2 - x1) / np.where(y2 == y1, 1e-9, y2 - y1)
        inside ^= crosses & (x < xs)
    return inside


def _project(points, K):
    """(..., 3) camera-frame points -> pixels (..., 2) and depths (...,), clamped at 1 mm."""
    z = np.maximum(points[..., 2], 1e-3)
    return points[..., :2] / z[..., None] * K[[0, 1], [0, 1]] + K[:2, 2], z


_BONE_A = np.array([i for i, _, _ in BONES])
_BONE_B = np.array([j for _, j, _ in BONES])
_BONE_R = np.array([r for _, _, r in BONES])


def covered(points, uv, z, focal):
    """Points (T, N, 2) px inside the silhouette of a body projected at uv (T, 25, 2), its
    keypoints' depths z (T, 25), focal px: (T, N) bool."""
    px = focal * _BONE_R / (0.5 * (z[:, _BONE_A] + z[:, _BONE_B]))  # (T, S)
    dist = _segment_distance(points, uv[:, _BONE_A], uv[:, _BONE_B])  # (T, N, S)
    return (dist < px[:, None, :]).any(-1) | _inside_quad(points, uv[:, TORSO])


def hidden(kp3d, real, K):
    """(B, T, 25) True where a keypoint of body b is hidden by a nearer body."""
    kp3d = np.asarray(kp3d, float)
    real = np.asarray(real, bool)
    uv, z = _project(kp3d, K)                                    # (B, T, 25, 2), (B, T, 25)
    depth = kp3d[:, :, TORSO_IDS, 2].mean(-1)                    # (B, T)
    out = np.zeros(kp3d.shape[:3], bool)
    for b in range(len(kp3d)):
        for o in range(len(kp3d)):
            if o == b or (real[b] and not real[o]):
                continue  # a reflection never hides a person
            # a person hides any reflection; otherwise the nearer body the farther
            front = np.ones(len(depth[o]), bool) if real[o] and not real[b] else \
                depth[o] < depth[b]                              # (T,)
            if front.any():
                out[b] |= covered(uv[b], uv[o], z[o], K[0, 0]) & front[:, None]
    return out
