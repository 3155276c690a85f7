"""Pixels for synthetic scenes: the body model and its reflection rendered (shaded mesh)
into frames, so the real detector runs on them and the loop is closed through pixels.

The mirror body is the real mesh reflected in the scene's plane (its faces wound the other
way, which the renderer handles); the far body is drawn first. The background is a wall
gradient with floor seams (lines toward the vanishing points, as a gym floor has).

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


def background(size, seed=0):
    """(H, W, 3) a lit wall over a floor with seams."""
    w, h = size
    rng = np.random.default_rng(seed)
    img = np.empty((h, w, 3), np.uint8)
    img[:] = np.linspace(70, 150, h)[:, None, None].astype(np.uint8)
    import cv2
    horizon = int(h * rng.uniform(0.35, 0.5))
    img[horizon:] = (img[horizon:] * 0.8).astype(np.uint8)
    vx = rng.uniform(0.3, 0.7) * w
    for x in np.linspace(-w, 2 * w, 13):
        cv2.line(img, (int(vx), horizon), (int(x), h), (60, 60, 60), 2, cv2.LINE_AA)
    noise = rng.normal(0, 4, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def render_scene(model, scene, frames=None, seed=0):
    """Yield (t, BGR frame) for the scene's frames (all, or the indices given)."""
    faces = model.faces.numpy()
    verts = scene_vertices(model, scene)
    bg = background(scene.image_size, seed)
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
