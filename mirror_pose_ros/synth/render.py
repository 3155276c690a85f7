"""Pixels for synthetic scenes: the body model and its reflection rendered (shaded mesh)
into frames, so the real detector runs on them and the loop is closed through pixels.

The mirror body is the real mesh reflected in the scene's plane (its faces wound the other
way, which the renderer handles); the far body is drawn first. The background is a wall
gradient over a floor with seams parallel and perpendicular to the mirror, in 3D and seen
through the scene's camera (so their vanishing points are the true v0 and v1).

Shapes: frames (H, W, 3) uint8 BGR (OpenCV's order); vertices (T, V, 3) camera frame.
"""

import numpy as np
import torch

from mirror_pose_ros.geometry.mirror import reflect_points
from mirror_pose_ros.render import overlay

SKIN_BGR = (120, 150, 200)
MIRROR_SKIN_BGR = (105, 132, 178)   # a mirror darkens a little


def scene_vertices(model, scene):
    """(T, V, 3) real-body vertices of a :class:`~mirror_pose_ros.synth.scene.Scene`."""
    f32 = dict(dtype=torch.float32)
    with torch.no_grad():
        out = model(betas=torch.as_tensor(scene.betas, **f32).expand(scene.frames, -1),
                    body_pose=torch.as_tensor(scene.body_pose, **f32),
                    global_orient=torch.as_tensor(scene.global_orient, **f32),
                    transl=torch.as_tensor(scene.transl, **f32), return_vertices=True)
    return out.vertices.numpy().astype(np.float64)


def floor_grid(scene, spacing=0.6, count=12, near=0.3):
    """Floor seams of a gym, in 3D: lines on the floor (under the lowest foot) parallel and
    perpendicular to the mirror, every ``spacing`` m, clipped to ``near`` m in front of the
    camera. Their vanishing points are the mirror normal's (v0) and the mirror's horizontal
    (v1), as on a real tiled floor. Returns {'perpendicular': [(a, b)], 'parallel': [...]}
    of 3D segments (camera frame)."""
    up, n = np.asarray(scene.up, float), np.asarray(scene.plane_normal, float)
    floor = float((scene.kp3d.reshape(-1, 3) @ up).min())
    u = np.cross(n, up)
    u /= np.linalg.norm(u)
    m = n - (n @ up) * up
    m /= np.linalg.norm(m)
    root = scene.kp3d[0].mean(0)
    origin = root - (root @ up - floor) * up
    half = spacing * count
    out = {'perpendicular': [], 'parallel': []}
    for name, along, across in (('perpendicular', m, u), ('parallel', u, m)):
        for i in range(-count, count + 1):
            a = origin + i * spacing * across - half * along
            b = origin + i * spacing * across + half * along
            seg = _clip_near(a, b, near)
            if seg is not None:
                out[name].append(seg)
    return out


def _clip_near(a, b, near):
    """The part of segment a-b with z >= near, or None."""
    if a[2] < near and b[2] < near:
        return None
    if a[2] < near or b[2] < near:
        t = (near - a[2]) / (b[2] - a[2])
        c = a + t * (b - a)
        a, b = (c, b) if a[2] < near else (a, c)
    return a, b


def background(scene, seed=0):
    """(H, W, 3) a lit wall over a floor with seams (:func:`floor_grid`)."""
    import cv2
    w, h = scene.image_size
    rng = np.random.default_rng(seed)
    img = np.empty((h, w, 3), np.uint8)
    img[:] = np.linspace(70, 150, h)[:, None, None].astype(np.uint8)
    for segs in floor_grid(scene).values():
        for a, b in segs:
            uv = overlay.project(np.array([a, b]), scene.K)[0]
            ok, p, q = cv2.clipLine((0, 0, w, h), tuple(int(v) for v in uv[0]),
                                    tuple(int(v) for v in uv[1]))
            if ok:
                cv2.line(img, p, q, (55, 55, 55), 2, cv2.LINE_AA)
    noise = rng.normal(0, 4, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def render_scene(model, scene, frames=None, seed=0):
    """Yield (t, BGR frame) for the scene's frames (all, or the indices given)."""
    faces = model.faces.numpy()
    verts = scene_vertices(model, scene)
    bg = background(scene, seed)
    for t in (range(scene.frames) if frames is None else frames):
        img = bg.copy()
        real = verts[t]
        mirror = reflect_points(real, scene.plane_normal, scene.plane_offset)
        bodies = sorted([(real[:, 2].mean(), real, SKIN_BGR, 1),
                         (mirror[:, 2].mean(), mirror, MIRROR_SKIN_BGR, -1)],
                        key=lambda b: -b[0])
        for _, v, colour, winding in bodies:
            overlay.draw_mesh(img, v, faces, scene.K, colour, alpha=1.0, winding=winding)
        yield t, img


def write_video(path, frames, fps, size):
    """Write BGR frames to an .mp4 (mp4v) or .avi (MJPG) file; returns the count."""
    import cv2
    fourcc = cv2.VideoWriter_fourcc(*('MJPG' if str(path).endswith('.avi') else 'mp4v'))
    writer = cv2.VideoWriter(str(path), fourcc, float(fps), tuple(size))
    if not writer.isOpened():
        raise RuntimeError(f'{path}: OpenCV cannot write this video format')
    n = 0
    try:
        for img in frames:
            writer.write(img)
            n += 1
    finally:
        writer.release()
    return n
