"""Drawing fitted bodies over images with OpenCV: shaded mesh or skeleton, the mirror
plane's outline, and a top-down view of camera, bodies and mirror.

Convention: camera optical frame, metres; images BGR uint8.
"""

import cv2
import numpy as np

from mirror_pose_ros.body import keypoints as kpfmt

REAL_BGR = (60, 200, 60)
MIRROR_BGR = (30, 140, 255)
PLANE_BGR = (220, 200, 40)


def project(points, K):
    """(N, 3) -> (N, 2) pixels, (N,) depth."""
    uvw = points @ K.T
    z = np.maximum(uvw[:, 2:3], 1e-6)
    return uvw[:, :2] / z, points[:, 2]


def draw_skeleton(img, kp2d, colour, thickness=3, fmt='body25'):
    """Bones and joints of BODY_25 pixels (25, 2) (or (25, 3) with visibility)."""
    vis = np.ones(len(kp2d), bool) if kp2d.shape[1] == 2 else kp2d[:, 2] > 0
    pts = np.round(kp2d[:, :2]).astype(int)
    for a, b in kpfmt.edges(fmt):
        if vis[a] and vis[b]:
            cv2.line(img, tuple(pts[a]), tuple(pts[b]), colour, thickness, cv2.LINE_AA)
    for i in np.nonzero(vis)[0]:
        cv2.circle(img, tuple(pts[i]), thickness + 1, colour, -1, cv2.LINE_AA)
    return img


def draw_mesh(img, vertices, faces, K, colour, alpha=0.75, winding=1):
    """Lambert-shaded mesh, painter's algorithm (far faces first), back faces culled.

    vertices: (V, 3) camera frame; faces: (F, 3) int; winding: +1 for the body model's
    own meshes (faces wound outward), -1 for a mesh reflected in a plane (its faces wound
    inward). It must be given: a body shows about as many faces front as back, so no
    majority decides it (a guessed sign drew some bodies inside out, the back seen from
    within, which a detector takes for a front view with left and right swapped).
    """
    uv, depth = project(vertices, K)
    tri = vertices[faces]  # (F, 3, 3)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    centre = tri.mean(1)
    view = -centre / np.maximum(np.linalg.norm(centre, axis=1, keepdims=True), 1e-12)
    facing = (normal * view).sum(1)
    sign = 1.0 if winding >= 0 else -1.0
    keep = np.nonzero(sign * facing > 0)[0]
    keep = keep[np.argsort(-depth[faces[keep]].mean(1), kind='stable')]
    layer = img.copy()
    base = np.asarray(colour, dtype=np.float64)
    polys = np.round(uv[faces[keep]] * 4).astype(np.int32)  # 2 bits of sub-pixel precision
    shade = 0.35 + 0.65 * np.clip(sign * facing[keep], 0, 1)
    for poly, s in zip(polys, shade):
        cv2.fillConvexPoly(layer, poly, tuple(float(c) for c in base * s), cv2.LINE_AA, 2)
    cv2.addWeighted(layer, alpha, img, 1 - alpha, 0, dst=img)
    return img


def plane_outline(normal, offset, near, up, width=1.6, height=2.0):
    """Corners (4, 3) of a width x height rectangle in the plane, centred near ``near``."""
    n = np.asarray(normal, dtype=np.float64)
    centre = near - (near @ n - offset) * n
    up = up - (up @ n) * n
    up /= np.linalg.norm(up)
    u = np.cross(n, up)
    return np.array([centre + i * 0.5 * width * u + j * 0.5 * height * up
                     for i, j in ((-1, -1), (1, -1), (1, 1), (-1, 1))])


def draw_plane(img, corners, K, colour=PLANE_BGR, thickness=2):
    """Draw the mirror outline (corners (4, 3), camera frame) on img."""
    uv, depth = project(corners, K)
    if np.any(depth <= 0):
        return img
    pts = np.round(uv).astype(np.int32)
    cv2.polylines(img, [pts], True, colour, thickness, cv2.LINE_AA)
    return img


def top_view(real_kp, mirror_kp, plane_corners, size=(480, 480), extent=None):
    """A top-down (x, z) view: camera at the bottom centre, bodies, mirror line."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    pts = [np.zeros((1, 3)), real_kp, mirror_kp, plane_corners]
    allp = np.concatenate([p for p in pts if p is not None])
    extent = extent or max(np.abs(allp[:, 0]).max() * 2.2, allp[:, 2].max() * 1.1, 1.0)

    def px(p):
        return (int(w / 2 + p[0] / extent * w), int(h - 20 - p[2] / extent * (h - 40)))
    cv2.drawMarker(img, px(np.zeros(3)), (0, 0, 0), cv2.MARKER_TRIANGLE_UP, 16, 2)
    cv2.putText(img, 'camera', (px(np.zeros(3))[0] + 10, h - 10), cv2.FONT_HERSHEY_SIMPLEX,
                0.45, (0, 0, 0), 1)
    if plane_corners is not None:
        cv2.line(img, px(plane_corners[0]), px(plane_corners[1]), PLANE_BGR, 3)
    for kp, colour in ((real_kp, REAL_BGR), (mirror_kp, MIRROR_BGR)):
        if kp is None:
            continue
        for a, b in kpfmt.edges('body25'):
            cv2.line(img, px(kp[a]), px(kp[b]), colour, 2, cv2.LINE_AA)
    cv2.putText(img, 'top view (x right, z forward)', (10, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                (0, 0, 0), 1)
    return img
