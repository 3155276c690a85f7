"""Several people before one mirror, end to end against ground truth: shuffled ID-less
detections (synth/crowd.py) -> :class:`~mirror_pose_ros.detect.pairing.RoleTracker`
(frame by frame, causal) -> :class:`~mirror_pose_ros.fitting.scene.SceneFitter` (one
body per track, one mirror normal) -> pairing accuracy, identity switches, per-person
MPJPE / PA-MPJPE / N-MPJPE and the mirror normal's error.

A track is scored against the person it was paired with in most of its frames; its frames
paired with someone else count as wrong pairings (score_pairing) and are scored against
that frame's truth anyway, so a wrong pairing shows in the MPJPE too.
"""

import time

import numpy as np

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.eval import metrics
from mirror_pose_ros.geometry.intrinsics import normal_from_vp
from mirror_pose_ros.geometry.vanishing import estimate_vanishing_point, mirror_correspondences
from mirror_pose_ros.types import Camera, Observation

FLIP25 = kpfmt.FLIP['body25']


def scene_normal_prior(crowd, pairings, frames=30):
    """The mirror normal from the vanishing point of every pair's correspondences in the
    first ``frames`` frames (what mirror_calibration does live): (3,) or None."""
    real, mirror = [], []
    for t, answer in enumerate(pairings[:frames]):
        for p in answer:
            real.append(crowd.frames[t][p.real])
            mirror.append(p.mirror_kp)
    if not real:
        return None
    a, b, w = mirror_correspondences(np.array(real), np.array(mirror), FLIP25)
    try:
        v0 = estimate_vanishing_point(a, b, w).v
    except ValueError:
        return None
    return normal_from_vp(v0, crowd.scene.K)


def run_crowd(model, crowd, config=None, fps=30.0, share_scale=True, offline=False):
    """Pair and fit a crowd. Returns (pairings per frame, fits per frame {track:
    FitResult}, ms per frame, normal prior). ``share_scale``: SceneFitter's (False: each
    track at its own scale). ``offline``: every track smoothed after the pass
    (fitting/smoother.py, config ``sequence_smooth``), as ``mirror-pose fit`` does; its
    time is not in the ms per frame."""
    from mirror_pose_ros.detect.pairing import RoleTracker
    from mirror_pose_ros.fitting.fitter import load_config, MirrorFitter
    from mirror_pose_ros.fitting.scene import SceneFitter
    from mirror_pose_ros.fitting.smoother import SceneLog, smooth_options

    tracker = RoleTracker()
    pairings = [tracker.update(f) for f in crowd.frames]
    prior = scene_normal_prior(crowd, pairings)
    cfg = config or load_config()
    camera = Camera(crowd.scene.K)
    scene = SceneFitter(lambda: MirrorFitter(model, camera, 'reflect', normal_prior=prior,
                                             config=cfg), normal_prior=prior,
                         share_scale=share_scale)
    fits, ms, log = [], [], SceneLog()
    for t, answer in enumerate(pairings):
        pairs = {p.real_track: Observation(real=crowd.frames[t][p.real], mirror=p.mirror_kp,
                                           image_size=crowd.scene.image_size, stamp=t / fps,
                                           frame=f'{t:06d}') for p in answer}
        t0 = time.perf_counter()
        fits.append(scene.fit(pairs, t / fps))
        ms.append(1000 * (time.perf_counter() - t0))
        if offline:
            log.record(scene, t, pairs, fits[-1])
    if offline:
        fits = log.smooth(scene, fits, **smooth_options(cfg))
    return pairings, fits, ms, prior


def score_crowd(crowd, pairings, fits):
    """Per-person accuracy of the fits: {mpjpe_mm, pa_mpjpe_mm, n_mpjpe_mm (one scale per
    track), layout_mm, fitted person-frames, normal_err_deg (mean over frames of the scene
    normal), tracks}.

    layout_mm: where the people stand, the error of every fitted mid hip (camera frame)
    after one least-squares scale of the whole clip about the camera centre (the scene's
    scale, which one camera cannot see); a track fitted at a scale of its own, too big and
    too far, shows here."""
    by_track = {}
    for t, (answer, fit) in enumerate(zip(pairings, fits)):
        for p in answer:
            if p.real_track not in fit:
                continue
            person, view = crowd.truth[t][p.real]
            by_track.setdefault(p.real_track, []).append((t, person, view, fit[p.real_track]))
    mp, pa, nm, normals, hips = [], [], [], [], []
    hip = kpfmt.BODY25.index('mid_hip')
    for items in by_track.values():
        pred = np.stack([res.keypoints for _, _, _, res in items])
        gt = np.stack([crowd.kp3d[k, t] for t, k, _, _ in items])
        hips.append((pred[:, hip], gt[:, hip]))
        mp.append(metrics.mpjpe(pred, gt))
        pa.append(metrics.pa_mpjpe(pred, gt))
        nm.append(metrics.n_mpjpe(pred, gt))
        normals += [metrics.normal_angle_deg(
            res.extras.get('stream_plane', (res.plane_normal,))[0], crowd.scene.plane_normal)
            for _, _, _, res in items]

    def cat(v):
        return float(np.mean(np.concatenate(v))) if v else float('nan')
    layout = float('nan')
    if hips:
        p, g = (np.concatenate(v) for v in zip(*hips))  # (M, 3) each
        scale = float((p * g).sum() / max((p * p).sum(), 1e-12))
        layout = 1000.0 * float(np.linalg.norm(scale * p - g, axis=1).mean())
    return {'mpjpe_mm': cat(mp), 'pa_mpjpe_mm': cat(pa), 'n_mpjpe_mm': cat(nm),
            'layout_mm': layout,
            'fitted': int(sum(len(v) for v in by_track.values())),
            'normal_err_deg': float(np.mean(normals)) if normals else float('nan'),
            'tracks': len(by_track)}


def _person_frames(crowd, pairings, fits, value):
    """(value(t, person k, pairing), PA-MPJPE mm) per fitted person-frame: (M, 2)."""
    out = []
    for t, (answer, fit) in enumerate(zip(pairings, fits)):
        for p in answer:
            if p.real_track not in fit:
                continue
            k, _ = crowd.truth[t][p.real]
            pa = metrics.pa_mpjpe(fit[p.real_track].keypoints[None], crowd.kp3d[k, t][None])
            out.append((value(t, k, p), float(pa[0])))
    return np.array(out).reshape(-1, 2)


def ray_angles(crowd, pairings, fits):
    """Per fitted person-frame: (the angle in degrees between the camera's rays to the
    person's mid hip and to their reflection's, their PA-MPJPE mm), (M, 2). Under a few
    degrees the reflection stands almost straight behind its person and the two views
    barely triangulate (docs/benchmarks.md)."""
    hip = kpfmt.BODY25.index('mid_hip')
    # (both rays point away from the camera: the sign-insensitive angle is theirs)
    return _person_frames(crowd, pairings, fits, lambda t, k, p: metrics.normal_angle_deg(
        crowd.kp3d[k, t, hip], crowd.mirror_kp3d[k, t, hip]))


def mirror_seen(crowd, pairings, fits):
    """Per fitted person-frame: (how many of the reflection's keypoints were detected, the
    person-frame's PA-MPJPE mm), (M, 2). With occlusion (synth/occlusion.py) a reflection
    behind its person, or behind anyone, is seen by a few joints: the other joints are
    fitted from one view."""
    return _person_frames(crowd, pairings, fits, lambda t, k, p: int(
        (crowd.frames[t][p.mirror][:, 2] > 0).sum()))


def alone(crowd, person):
    """The crowd with only ``person``'s detections (their person and reflection, the same
    noisy keypoints): what fitting them on their own gives, for per-person comparisons."""
    import dataclasses
    frames, truth = [], []
    for dets, tr in zip(crowd.frames, crowd.truth):
        keep = [i for i, (k, _) in enumerate(tr) if k == person]
        frames.append([dets[i] for i in keep])
        truth.append([tr[i] for i in keep])
    return dataclasses.replace(crowd, frames=frames, truth=truth)


def solo(crowd, person):
    """``person`` alone before the mirror: their person's and reflection's detections with
    the same noise draws as in the crowd, hidden by themselves only (no one else in the
    room; synth/crowd.py ``solo``). The per-person reference without the crowd: against it,
    a crowd row shows what the other people cost (their bodies hiding keypoints, pairing
    among them, the shared fit)."""
    import dataclasses
    real, mirror = crowd.solo[person]
    frames, truth = [], []
    for t in range(len(real)):
        items = [(d[t], (person, view)) for view, d in enumerate((real, mirror))
                 if (d[t][:, 2] > 0).sum() >= 4]
        frames.append([d for d, _ in items])
        truth.append([tr for _, tr in items])
    return dataclasses.replace(crowd, frames=frames, truth=truth)
