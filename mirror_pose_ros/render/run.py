"""``mirror-pose render``: draw a fitted run over its video or images (or a blank canvas)."""

import logging
from pathlib import Path

import cv2
import numpy as np
import torch

from mirror_pose_ros.io.results import params_from_easymocap, read_json
from mirror_pose_ros.render import overlay

LOG = logging.getLogger(__name__)


def load_run(run_dir, model):
    """(summary, K (3, 3), image size, frames [(name, image, real BodyParams, mirror BodyParams
    or None, plane or None)])."""
    run = Path(run_dir)
    for name in ('summary.json', 'camera.json'):
        if not (run / name).is_file():
            raise ValueError(f'{run}: not a fit output folder (no {name})')
    summary = read_json(run / 'summary.json')
    camera = read_json(run / 'camera.json')
    mirror = read_json(run / 'mirror.json') if (run / 'mirror.json').is_file() else {}
    plane = None if mirror.get('normal') is None else (np.array(mirror['normal']),
                                                       float(mirror['offset']))

    def rest_root(betas):
        with torch.no_grad():
            return model(betas=torch.as_tensor(betas, dtype=torch.float32)[None]) \
                .rest_root[0].numpy().astype(np.float64)
    frames = []
    for entry in summary['per_frame']:
        path = run / 'smpl' / f'{entry["frame"]}.json'
        if not path.is_file():
            LOG.warning('no %s: frame skipped', path)
            continue
        bodies = {e['id']: params_from_easymocap(e, rest_root) for e in read_json(path)}
        frames.append((entry['frame'], entry.get('image'), bodies.get(0), bodies.get(1), plane))
    return summary, np.array(camera['K']), tuple(camera['image_size']), frames


def _pose(model, params, vertices):
    t = {k: torch.as_tensor(getattr(params, k), dtype=torch.float32)[None]
         for k in ('betas', 'body_pose', 'global_orient', 'transl')}
    with torch.no_grad():
        out = model(**t, return_vertices=vertices)
    kp = out.keypoints[0].numpy().astype(np.float64)
    return kp, None if out.vertices is None else out.vertices[0].numpy().astype(np.float64)


def render_frame(model, K, size, real, mirror, plane, background=None, skeleton=False):
    """One annotated image (H, W, 3) BGR."""
    w, h = size
    img = np.full((h, w, 3), 40, np.uint8) if background is None else background.copy()
    faces = model.faces.numpy()
    drawn = []
    for params, colour in ((mirror, overlay.MIRROR_BGR), (real, overlay.REAL_BGR)):
        if params is None:
            continue
        kp, verts = _pose(model, params, not skeleton)
        drawn.append(kp)
        if skeleton:
            overlay.draw_skeleton(img, overlay.project(kp, K)[0], colour)
        else:
            overlay.draw_mesh(img, verts, faces, K, colour)
    if plane is not None and drawn:
        near = drawn[-1].mean(0)
        up = np.array([0.0, -1.0, 0.0])
        overlay.draw_plane(img, overlay.plane_outline(plane[0], plane[1], near, up), K)
    return img


def render_run(run_dir, model, out, video=None, images=None, skeleton=False, side=False,
               fps=None, span=None):
    """Render every fitted frame. ``out``: a .mp4 path or a folder of PNGs.

    With ``video``, its frames are matched to the fitted ones by frame index (frame names
    are the video's frame numbers, as ``detect`` writes them): every video frame up to
    the last fitted one is written, those without a fit drawn without a body, so bodies
    stay over their own frames; the output plays at the video's rate (``fps`` else, or
    30). Writes H.264 where OpenCV's build has the encoder, else MPEG-4 Part 2 (logged).
    ``span``: (first, end) frame numbers (end excluded, None: to the last) to render only
    those. Returns (frames written, frames without a background image)."""
    summary, K, size, frames = load_run(run_dir, model)
    if not frames:
        raise ValueError(f'{run_dir}: no fitted frame to render')
    out = Path(out)
    cap = cv2.VideoCapture(str(video)) if video else None
    if video and not cap.isOpened():
        raise ValueError(f'{video}: cannot open the video')
    if cap is not None and not fps:
        fps = cap.get(cv2.CAP_PROP_FPS) or None
    to_video = out.suffix.lower() in ('.mp4', '.avi')
    (out.parent if to_video else out).mkdir(parents=True, exist_ok=True)
    writer, missing, written = _Writer(out, size, fps or 30.0) if to_video else None, 0, 0
    for name, _, real, mirror, plane, bg in _with_backgrounds(frames, cap, images, span):
        if (video or images) and bg is None:
            missing += 1
            if missing == 1:
                LOG.warning('frame %s: no background image (video shorter than the '
                            'annotations, or image missing); drawing on a blank canvas', name)
        if bg is not None and (bg.shape[1], bg.shape[0]) != size:
            bg = cv2.resize(bg, size)
        img = render_frame(model, K, size, real, mirror, plane, bg, skeleton)
        if side and real is not None:
            kp_r = _pose(model, real, False)[0]
            kp_m = None if mirror is None else _pose(model, mirror, False)[0]
            corners = None if plane is None else overlay.plane_outline(
                plane[0], plane[1], kp_r.mean(0), np.array([0.0, -1.0, 0.0]))
            view = overlay.top_view(kp_r, kp_m, corners, size=(size[1] // 2, size[1] // 2))
            img[:view.shape[0], -view.shape[1]:] = view
        if writer is not None:
            writer.write(img)
        else:
            cv2.imwrite(str(out / f'{name}.png'), img)
        written += 1
    if writer is not None:
        writer.release()
    return written, missing


def _with_backgrounds(frames, cap, images, span=None):
    """(name, image, real, mirror, plane, background or None) to draw, in order. With a
    video whose frames the names number, every video frame up to the last fitted one
    (those not fitted: no bodies); else one video frame per fitted frame (logged). ``span``
    (first, end): those frame numbers only (positions where names are not numbers)."""
    index = {int(f[0]): f for f in frames} if all(f[0].isdigit() for f in frames) else None
    first, end = span or (0, None)
    if cap is not None and index is not None:
        for i in range(max(index) + 1 if end is None else min(end, max(index) + 1)):
            if i < first:
                cap.grab()  # (read past, not decoded)
                continue
            ok, bg = cap.read()
            name, image, real, mirror, plane = index.get(i, (f'{i:06d}', None, None, None,
                                                            None))
            yield name, image, real, mirror, plane, bg if ok else None
        return
    if cap is not None:
        LOG.warning('frame names are not frame numbers: one video frame per fitted frame '
                    '(out of step after a skipped frame)')
    for k, (name, image, real, mirror, plane) in enumerate(frames):
        number = int(name) if index is not None else k
        if number < first or (end is not None and number >= end):
            if cap is not None:
                cap.grab()
            continue
        bg = None
        if cap is not None:
            ok, bg = cap.read()
            bg = bg if ok else None
        elif images is not None and image:
            bg = cv2.imread(str(Path(images) / Path(image).name))
        yield name, image, real, mirror, plane, bg


class _Writer:
    """A video file: H.264 (avc1) where this OpenCV build encodes it, else mp4v."""

    def __init__(self, path, size, fps):
        self.count = 0
        for fourcc in ('avc1', 'mp4v'):
            self.video = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, size)
            if self.video.isOpened():
                break
        self.codec = fourcc
        if fourcc != 'avc1':
            LOG.info('wrote %s as MPEG-4 Part 2 (mp4v, %.3g fps): this OpenCV build has no '
                     'H.264 encoder (browsers may not play it; ffmpeg -i %s -c:v libx264 '
                     'out.mp4 converts it)', path, fps, path)

    def write(self, img):
        """Append one BGR frame."""
        self.video.write(img)
        self.count += 1

    def release(self):
        """Close the file."""
        self.video.release()
