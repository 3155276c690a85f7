"""Synthetic gym-mirror scenes with ground truth.

A level-ish camera (1920x1080, focal 1000-2200 px) sees a person 1.5-5 m away and a
vertical wall mirror whose normal is 20-70 degrees from the optical axis; the reflection
is fully in frame. Bodies come from the body model (varied statures 1.50-1.95 m) doing the
motions of :mod:`mirror_pose_ros.synth.motions`. 2D keypoints are detector-like: Gaussian
noise scaled with apparent size, dropped (more when self-occluded), outliers, occasional
left/right swaps, confidence correlated with error, and the reflection labelled as a
detector labels it (left/right permuted).

Convention: camera optical frame (+X right, +Y down, +Z forward), metres, pixels.
"""

from dataclasses import dataclass

import numpy as np
import torch

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.geometry.mirror import reflect_body_params, reflect_points
from mirror_pose_ros.synth.motions import MOTIONS, motion_sequence

WIDTH, HEIGHT = 1920, 1080
FLIP25 = kpfmt.FLIP['body25']
FOOT_IDS = [kpfmt.BODY25.index(n) for n in (
    'left_ankle', 'right_ankle', 'left_heel', 'right_heel', 'left_big_toe', 'right_big_toe')]
# Limb pairs a detector may swap (left <-> right) in one frame.
SWAP_GROUPS = [['shoulder', 'elbow', 'wrist'], ['elbow', 'wrist'], ['hip', 'knee', 'ankle'],
               ['knee', 'ankle', 'big_toe', 'small_toe', 'heel']]


@dataclass
class NoiseConfig:
    """Detector errors of the synthetic keypoints (jitter, drops, outliers, swaps)."""
    sigma_px: float = 5.0        # at a person 540 px tall (half of 1080p)
    drop: float = 0.04           # base drop rate (self-occluded joints drop more)
    occluded_drop: float = 0.18  # extra drop for joints on the far side of the body
    outliers: float = 0.03
    swap: float = 0.03           # probability per person per frame of a left/right swap
    hidden_drop: float = 0.85    # crowds: a keypoint hidden behind a nearer body is missed
                                 # (else guessed, at half its confidence); 0: no occlusion
    corr: float = 0.0            # the jitter's correlation from frame to frame (AR(1), the
                                 # same spread): a detector's errors hold over frames (0:
                                 # drawn afresh each frame; the same draws, filtered)

    def scaled(self, factor):
        """This noise with the jitter's spread times ``factor``."""
        return NoiseConfig(self.sigma_px * factor, self.drop, self.occluded_drop,
                           self.outliers, self.swap, self.hidden_drop, self.corr)


@dataclass
class Scene:
    """One sequence. Arrays over T frames.

    K (3, 3); plane_normal (3,), plane_offset (n . x = d); betas (10,); stature (m);
    body_pose (T, 69), global_orient (T, 3), transl (T, 3): real body, camera frame;
    mirror_global_orient (T, 3), mirror_body_pose (T, 69), mirror_transl (T, 3);
    joints3d (T, 24, 3), kp3d (T, 25, 3): real; mirror_kp3d (T, 25, 3) detector labels;
    kp2d / mirror_kp2d (T, 25, 3) noisy detections (x, y, conf); clean2d / mirror_clean2d
    (T, 25, 2) exact projections.
    """

    name: str
    motion: str
    K: np.ndarray
    image_size: tuple
    plane_normal: np.ndarray
    plane_offset: float
    betas: np.ndarray
    stature: float
    body_pose: np.ndarray
    global_orient: np.ndarray
    transl: np.ndarray
    mirror_global_orient: np.ndarray
    mirror_body_pose: np.ndarray
    mirror_transl: np.ndarray
    joints3d: np.ndarray
    kp3d: np.ndarray
    mirror_kp3d: np.ndarray
    kp2d: np.ndarray
    mirror_kp2d: np.ndarray
    clean2d: np.ndarray
    mirror_clean2d: np.ndarray
    up: np.ndarray = None            # (3,) world up in the camera frame
    mirror_edges: dict = None        # 'parallel' / 'vertical': (2, 2, 2) segments, px

    @property
    def frames(self):
        """Number of frames."""
        return len(self.body_pose)


def stature(model, betas):
    """Rest (T-pose) height of shaped bodies: top of head to sole. betas: (B, 10) -> (B,)."""
    with torch.no_grad():
        v = model(betas=torch.as_tensor(betas, dtype=torch.float32),
                  return_vertices=True).vertices
    return (v[..., 1].max(1).values - v[..., 1].min(1).values).numpy().astype(np.float64)


def betas_for_stature(model, target, rng, spread=0.6):
    """Random betas whose body is ``target`` metres tall (beta_0 solved by secant steps)."""
    betas = np.zeros(model.num_betas)
    betas[1:] = np.clip(rng.normal(0.0, spread, model.num_betas - 1), -2, 2)
    lo, hi = -4.0, 4.0
    for _ in range(30):
        betas[0] = 0.5 * (lo + hi)
        h = stature(model, betas[None])[0]
        if abs(h - target) < 1e-4:
            break
        if h < target:
            lo = betas[0]
        else:
            hi = betas[0]
    return betas


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _axis_angle(rot):
    from mirror_pose_ros.geometry.mirror import matrix_to_axis_angle
    return matrix_to_axis_angle(torch.as_tensor(np.asarray(rot).reshape(-1, 3, 3)))\
        .numpy().reshape(np.shape(rot)[:-2] + (3,))


def project_np(points, K):
    """(..., 3) camera-frame points -> (..., 2) pixels."""
    uvw = points @ K.T
    return uvw[..., :2] / uvw[..., 2:3]


def detector_keypoints(clean, depth_offset, rng, noise, bbox_height):
    """Detector-like keypoints from exact projections of one person.

    Args:
        clean: (T, 25, 2) pixels; depth_offset: (T, 25) depth of each keypoint minus the
        body's mean depth (metres; > 0 is the far side, more often occluded);
        bbox_height: (T,) apparent height in pixels (noise scales with it).
    Returns:
        (T, 25, 3) x, y, confidence.
    """
    t, k = clean.shape[:2]
    sigma = noise.sigma_px * (bbox_height / 540.0)[:, None]  # (T, 1)
    white = rng.normal(size=(t, k, 2))
    if noise.corr > 0:  # (the same draws, filtered: every later draw unchanged)
        rho = float(noise.corr)
        for i in range(1, t):
            white[i] = rho * white[i - 1] + np.sqrt(1.0 - rho * rho) * white[i]
    err = white * sigma[..., None]
    kp = clean + err
    # Confidence falls with the error (in units of sigma), plus jitter.
    conf = np.clip(0.95 - 0.12 * np.linalg.norm(err, axis=-1) / np.maximum(sigma, 1e-9) +
                   rng.normal(0, 0.04, (t, k)), 0.3, 1.0)
    # Outliers: a wrong location inside the person's box, low-ish confidence.
    out = rng.random((t, k)) < noise.outliers
    lo, hi = clean.min(1), clean.max(1)  # (T, 2)
    rand = lo[:, None] + rng.random((t, k, 2)) * (hi - lo)[:, None]
    kp[out] = rand[out]
    conf[out] = rng.uniform(0.2, 0.6, out.sum())
    # Occasional left/right swap of a limb chain.
    for i in np.nonzero(rng.random(t) < noise.swap)[0]:
        group = SWAP_GROUPS[rng.integers(len(SWAP_GROUPS))]
        for part in group:
            a, b = kpfmt.BODY25.index('left_' + part), kpfmt.BODY25.index('right_' + part)
            kp[i, [a, b]] = kp[i, [b, a]]
            conf[i, [a, b]] = conf[i, [b, a]]
    # Drops: base rate, more for joints on the far side of the body.
    p_drop = noise.drop + noise.occluded_drop * (depth_offset > 0.06)
    drop = rng.random((t, k)) < p_drop
    kp[drop] = 0.0
    conf[drop] = 0.0
    return np.concatenate([kp, conf[..., None]], axis=-1)


def _place(model, rng, betas, pose, lift, focal, margin=20.0, tries=200, turns=None):
    """Camera pitch, person placement and mirror that keep both bodies in frame.

    turns: (T, 3, 3) extra rotations of the body about itself (model frame: spins about
    its up axis, cartwheels about its forward axis), or None. With cartwheels the lowest
    point of the body (not of the feet) stands on the floor."""
    t = len(pose)
    pose_t = torch.as_tensor(pose, dtype=torch.float32)
    betas_t = torch.as_tensor(betas, dtype=torch.float32).expand(t, -1)
    K = np.array([[focal, 0, WIDTH / 2], [0, focal, HEIGHT / 2], [0, 0, 1.0]])
    for _ in range(tries):
        pitch = np.radians(rng.uniform(-3, 12))   # camera looking down a little
        cam_height = rng.uniform(0.9, 1.6)
        dist = rng.uniform(1.5, 5.0)
        lateral = rng.uniform(-0.4, 0.4) * dist
        yaw = rng.uniform(-np.pi, np.pi)
        # World (leveled camera frame: X right, Y down, Z forward) -> camera.
        r_cw = _rot_x(-pitch)
        # Model (X left, Y up, Z forward) facing the camera = diag(1, -1, -1), then yaw.
        r_body = r_cw @ _rot_y(yaw) @ np.diag([1.0, -1.0, -1.0])
        if turns is None:
            orient = np.tile(_axis_angle(r_body), (t, 1))
        else:
            orient = _axis_angle(r_body[None] @ turns)
        orient = torch.as_tensor(orient, dtype=torch.float32)
        with torch.no_grad():
            out = model(betas=betas_t, body_pose=pose_t, global_orient=orient)
        kp = out.keypoints.numpy().astype(np.float64) @ r_cw  # world frame, root at origin
        lowest = FOOT_IDS if turns is None else slice(None)
        floor = kp[:, lowest, 1].max(1)  # lowest foot (or body) point (Y down)
        root_w = np.stack([np.full(t, lateral), cam_height - floor - lift, np.full(t, dist)], 1)
        transl = root_w @ r_cw.T  # (T, 3) camera frame
        kp3d = out.keypoints.numpy().astype(np.float64) + transl[:, None]
        # Mirror: vertical, normal 20-70 deg from the optical axis, behind the person.
        angle = np.radians(rng.uniform(20, 70)) * rng.choice([-1.0, 1.0])
        n_w = np.array([np.sin(angle), 0.0, -np.cos(angle)])  # faces back towards the camera
        n = r_cw @ n_w
        gap = rng.uniform(0.4, 1.6)
        d = float((kp3d.reshape(-1, 3) @ n).min() - gap)
        if -d <= 0.3:  # the camera must be well in front of the mirror
            continue
        mkp3d = reflect_points(kp3d, n, d)[:, FLIP25]
        pts = np.concatenate([kp3d, mkp3d], 1)
        if np.any(pts[..., 2] < 0.5):
            continue
        uv = project_np(pts, K)
        if (uv[..., 0].min() < margin or uv[..., 0].max() > WIDTH - margin
                or uv[..., 1].min() < margin or uv[..., 1].max() > HEIGHT - margin):
            continue
        return K, n, d, orient.numpy().astype(np.float64), transl, r_cw @ [0.0, -1.0, 0.0]
    raise RuntimeError('could not place a scene with both bodies in frame')


def mirror_edges(K, normal, offset, up, near, rng, width=1.6, height=2.0, noise_px=1.0):
    """The mirror frame's edges as image segments (1 px endpoint noise).

    A width x height rectangle in the plane, centred on the point of the plane nearest
    ``near``. 'parallel': top and bottom edges (horizontal, parallel to the mirror);
    'vertical': left and right edges. Returns {name: (2, 2, 2)}.
    """
    centre = near - (near @ normal - offset) * normal
    u = np.cross(normal, up)
    u /= np.linalg.norm(u)
    corners = {(i, j): centre + i * 0.5 * width * u + j * 0.5 * height * up
               for i in (-1, 1) for j in (-1, 1)}
    segs = {'parallel': [(corners[-1, j], corners[1, j]) for j in (-1, 1)],
            'vertical': [(corners[i, -1], corners[i, 1]) for i in (-1, 1)]}
    return {k: project_np(np.array(v), K) + rng.normal(0, noise_px, (2, 2, 2))
            for k, v in segs.items()}


def turn_rotations(frames, fps, spin_dps=0.0, cartwheel_dps=0.0):
    """(T, 3, 3) a body's rotation about itself: ``spin_dps`` degrees a second about its
    up axis (turning round: its back to the camera half the time), ``cartwheel_dps`` about
    its forward axis (upside down at 180 degrees)."""
    t = np.arange(frames) / fps
    return np.stack([_rot_y(np.radians(spin_dps) * s) @ _rot_z(np.radians(cartwheel_dps) * s)
                     for s in t])


def make_scene(model, rng, frames=60, fps=30.0, motion=None, noise=None, name='scene',
               spin_dps=0.0, cartwheel_dps=0.0, focal_range=(1000, 2200)):
    """Generate one sequence (see :class:`Scene`); ``spin_dps`` / ``cartwheel_dps``: the
    body turns round / cartwheels at that many degrees a second (:func:`turn_rotations`);
    ``focal_range``: the focal is drawn from it (px; 1000-2200: 88-52 degrees horizontal,
    a phone's main camera to a short tele; 600-900 is a wide-angle lens)."""
    noise = noise or NoiseConfig()
    motion = motion or rng.choice(sorted(MOTIONS))
    target = rng.uniform(1.50, 1.95)
    betas = betas_for_stature(model, target, rng)
    height = float(stature(model, betas[None])[0])
    pose, lift = motion_sequence(motion, frames, fps, rng)
    for attempt in range(20):  # a long focal may not fit both bodies: draw another
        focal = rng.uniform(*focal_range)
        try:
            turns = turn_rotations(frames, fps, spin_dps, cartwheel_dps) \
                if spin_dps or cartwheel_dps else None
            K, n, d, orient, transl, up = _place(model, rng, betas, pose, lift, focal,
                                                 turns=turns)
            break
        except RuntimeError:
            if attempt == 19:
                raise
    t = frames
    bt = torch.as_tensor(betas, dtype=torch.float32).expand(t, -1)
    args = dict(betas=bt, body_pose=torch.as_tensor(pose, dtype=torch.float32),
                global_orient=torch.as_tensor(orient, dtype=torch.float32),
                transl=torch.as_tensor(transl, dtype=torch.float32))
    with torch.no_grad():
        out = model(**args)
        m_orient, m_pose, m_transl = reflect_body_params(
            args['global_orient'], args['body_pose'], args['transl'], out.rest_root,
            torch.as_tensor(n, dtype=torch.float32), d)
    kp3d = out.keypoints.numpy().astype(np.float64)
    joints3d = out.joints.numpy().astype(np.float64)
    mkp3d = reflect_points(kp3d, n, d)[:, FLIP25]
    clean = project_np(kp3d, K)
    mclean = project_np(mkp3d, K)
    kp2d = detector_keypoints(clean, kp3d[..., 2] - kp3d[..., 2].mean(1, keepdims=True), rng,
                              noise, np.ptp(clean[..., 1], axis=1))
    mkp2d = detector_keypoints(mclean, mkp3d[..., 2] - mkp3d[..., 2].mean(1, keepdims=True),
                               rng, noise, np.ptp(mclean[..., 1], axis=1))
    label = str(motion) + (f'+spin{spin_dps:g}' if spin_dps else '') + \
        (f'+cartwheel{cartwheel_dps:g}' if cartwheel_dps else '')
    return Scene(name=name, motion=label, K=K, image_size=(WIDTH, HEIGHT),
                 plane_normal=n, plane_offset=d, betas=betas, stature=height,
                 body_pose=pose, global_orient=orient, transl=transl,
                 mirror_global_orient=m_orient.numpy().astype(np.float64),
                 mirror_body_pose=m_pose.numpy().astype(np.float64),
                 mirror_transl=m_transl.numpy().astype(np.float64),
                 joints3d=joints3d, kp3d=kp3d, mirror_kp3d=mkp3d, kp2d=kp2d,
                 mirror_kp2d=mkp2d, clean2d=clean, mirror_clean2d=mclean, up=up,
                 mirror_edges=mirror_edges(K, n, d, up, kp3d.reshape(-1, 3).mean(0), rng))


def make_scenes(model, seed, sequences=4, frames=60, noise_scale=1.0):
    """A benchmark set: ``sequences`` scenes cycling through the motions."""
    rng = np.random.default_rng(seed)
    names = sorted(MOTIONS)
    start = rng.integers(len(names))
    noise = NoiseConfig().scaled(noise_scale)
    return [make_scene(model, rng, frames=frames, motion=names[(start + i) % len(names)],
                       noise=noise, name=f'seq{i:02d}') for i in range(sequences)]
