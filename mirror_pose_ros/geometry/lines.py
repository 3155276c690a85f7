"""Scene lines from an image: the mirror-edge segments ``calibrate`` takes, found by
OpenCV's line segment detector instead of drawn by hand.

A gym's floor seams, wall edges and mirror frames run parallel and perpendicular to the
mirror. Lines perpendicular to it meet at v0 (known from the keypoints); the strongest
other vanishing point of the non-vertical segments whose focal with v0 is plausible is v1
(parallel to the mirror, orthogonal to its normal), which gives the focal length:
f^2 = -(v0 - c) . (v1 - c) (:func:`~mirror_pose_ros.geometry.intrinsics.
focal_from_orthogonal_vps`). The people's boxes are masked out first (a body's outline
gives many segments, none of them a scene direction).

Shapes: image (H, W, 3) uint8 RGB or (H, W) gray; segments (N, 2, 2) pixels.
"""

import cv2
import numpy as np

from mirror_pose_ros.geometry import intrinsics as intr
from mirror_pose_ros.geometry.vanishing import estimate_vanishing_point, segment_errors


def detect_segments(image, min_length=0.03, boxes=()):
    """Line segments of an image at least ``min_length`` x its diagonal long, none with a
    point inside one of ``boxes`` ([x0, y0, x1, y1], e.g. the people)."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    found = cv2.createLineSegmentDetector().detect(gray)[0]
    if found is None:
        return np.zeros((0, 2, 2))
    segs = found.reshape(-1, 2, 2).astype(np.float64)
    h, w = gray.shape
    segs = segs[np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1) >= min_length * np.hypot(w, h)]
    for x0, y0, x1, y1 in boxes:
        mid = segs.mean(1)
        pts = np.concatenate([segs, mid[:, None]], 1)              # (N, 3, 2)
        inside = ((pts[..., 0] >= x0) & (pts[..., 0] <= x1) & (pts[..., 1] >= y0) &
                  (pts[..., 1] <= y1)).any(1)
        segs = segs[~inside]
    return segs


def people_boxes(people, pad=0.15):
    """[x0, y0, x1, y1] around each (25, 3) keypoint set's visible points, grown by
    ``pad`` x its larger side (a body's outline reaches past its keypoints)."""
    boxes = []
    for kp in people:
        vis = np.asarray(kp)[np.asarray(kp)[:, 2] > 0, :2]
        if len(vis):
            (x0, y0), (x1, y1) = vis.min(0), vis.max(0)
            g = pad * max(x1 - x0, y1 - y0)
            boxes.append((x0 - g, y0 - g, x1 + g, y1 + g))
    return boxes


def scene_edges(image, v0, people=(), threshold_px=3.0, min_inliers=4,
                focal_range=(0.2, 5.0), tries=4):
    """The ``edges`` dict of :func:`~mirror_pose_ros.geometry.calibration.calibrate` from
    an image, and what was found.

    Args:
        v0: (3,) the mirror normal's vanishing point (from the keypoints).
        people: (25, 3) keypoints of the people in the image (masked out).
        focal_range: a v1 is taken only if its focal with v0 is within this x the width.
    Returns:
        (edges {'parallel', 'perpendicular', 'vertical': (N, 2, 2)}, info {'segments',
        'focal_px' and 'v1' (homogeneous) or None, counts}).
    """
    h, w = image.shape[:2]
    centre = (w / 2, h / 2)
    segs = detect_segments(image, boxes=people_boxes(people))
    info = {'segments': len(segs), 'focal_px': None, 'v1': None}
    empty = np.zeros((0, 2, 2))
    edges = {'parallel': empty, 'perpendicular': empty, 'vertical': empty}
    if len(segs) < 2:
        return edges, info
    a, b = segs[:, 0], segs[:, 1]
    through_v0 = segment_errors(a, b, np.asarray(v0, float)) < threshold_px
    d = b - a
    vertical = np.abs(d[:, 0]) < np.tan(np.radians(12)) * np.abs(d[:, 1])
    edges['perpendicular'] = segs[through_v0]
    if (vertical & ~through_v0).sum() >= min_inliers:
        edges['vertical'] = segs[vertical & ~through_v0]
    rest = segs[~through_v0 & ~vertical]
    for _ in range(tries):
        if len(rest) < min_inliers:
            break
        try:
            vp = estimate_vanishing_point(rest[:, 0], rest[:, 1], threshold_px=threshold_px)
        except ValueError:
            break
        if vp.count < min_inliers:
            break
        try:
            f = intr.focal_from_orthogonal_vps(np.asarray(v0, float), vp.v, centre)
        except intr.DegenerateGeometry:
            f = None
        if f is not None and focal_range[0] * w <= f <= focal_range[1] * w:
            edges['parallel'] = rest[vp.inliers]
            info['focal_px'], info['v1'] = float(f), vp.v.tolist()
            break
        rest = rest[~vp.inliers]  # another direction (a wall's diagonal, a bench)
    info.update({k: len(v) for k, v in edges.items()})
    return edges, info
