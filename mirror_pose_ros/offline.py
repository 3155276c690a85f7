"""Offline fitting of annotation folders (``mirror-pose fit``), ROS-free.

Reads EasyMocap- or OpenPose-layout JSONs, decides who is the reflection, calibrates
(given K / focal, the files' K, mirror edges, else the annotation-free estimate),
fits the clip frame by frame (warm-started, one beta and plane per clip) or each frame
on its own, and writes per-frame results atomically, with a checkpoint after every frame
so that ``--resume`` continues exactly where an interrupted run stopped.
"""

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from mirror_pose_ros.fitting import checkpoint as checkpoints
from mirror_pose_ros.fitting.fitter import MirrorFitter, prefers_reverse
from mirror_pose_ros.geometry import intrinsics as intr
from mirror_pose_ros.geometry.calibration import calibrate, pairs_from_frames
from mirror_pose_ros.io.annotations import atomic_write_json, read_folder
from mirror_pose_ros.io.results import write_frame_results
from mirror_pose_ros.types import Camera, Observation

LOG = logging.getLogger(__name__)
MODES = {'reflect': 'reflect', 'paper': 'paper', 'single': 'single'}
CHECKPOINT = '.checkpoint.pt'


@dataclass
class FitOptions:
    mode: str = 'reflect'
    independent: bool = False
    resume: bool = False
    focal: Optional[float] = None
    K: Optional[np.ndarray] = None
    edges: Optional[dict] = None
    height: Optional[float] = None
    auto_focal: bool = True
    image_size: Optional[tuple] = None   # (W, H) when the annotations do not say
    forward_only: bool = False   # sequences: skip the reverse pass (config sequence_backward)


def quality_score(result, kp_real, kp_mirror):
    """1 for a perfect fit, 0 when the median reprojection error reaches 3% of the
    person's apparent height in either view."""
    def rel(err, kp):
        if err is None or kp is None:
            return 0.0
        vis = kp[kp[:, 2] > 0]
        return err / max(np.ptp(vis[:, 1]) if len(vis) > 1 else 1.0, 1.0)
    worst = max(rel(result.reproj_px_real, kp_real), rel(result.reproj_px_mirror, kp_mirror))
    return float(np.clip(1.0 - worst / 0.03, 0.0, 1.0))


def _camera(frames, size, pairs, opts, model, calib_frames):
    """Camera and how it was obtained: given | edges | auto | default."""
    if opts.K is not None:
        return Camera(opts.K, 'given'), None
    if opts.focal is not None:
        return Camera.from_focal(opts.focal, size, 'given'), None
    ks = [fr.K for fr in frames if fr.K is not None]
    if ks:
        return Camera(ks[0], 'given'), None

    def auto(p, v0):
        from mirror_pose_ros.fitting.focal import focal_by_fit

        obs = [Observation(real=r, mirror=m, image_size=size, frame=n) for n, r, m in p]
        if opts.independent:  # unrelated images: cold fits of a few of them
            return focal_by_fit(model, obs, v0, frames=8, sequence=False)[0]
        return focal_by_fit(model, obs, v0)[0]

    cal = calibrate(calib_frames, size, edges=opts.edges,
                    auto_focal=auto if opts.auto_focal else None)
    if cal.K is not None:
        return Camera(cal.K, cal.focal_source), cal
    focal = 1.2 * max(size)  # a common phone/webcam field of view (~75 deg horizontal)
    LOG.warning('focal length unknown (%s): using the default %.0f px',
                '; '.join(e['reason'] for e in cal.errors[-1:]), focal)
    return Camera.from_focal(focal, size, 'default'), cal


def fit_folder(input_dir, out_dir, model, opts, progress=True):
    """Fit every frame of an annotation folder. Returns the summary dict (also written)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    frames, read_errors = read_folder(input_dir)
    skipped = [{'frame': e['frame'], 'reason': e['reason']} for e in read_errors]
    for e in read_errors:
        LOG.warning('skipped %s: %s', e['file'], e['reason'])
    if not frames:
        summary = {'input': str(Path(input_dir).resolve()), 'frames_total': len(read_errors),
                   'frames_fitted': 0, 'frames_skipped': len(skipped), 'skipped': skipped,
                   'reproj_px_median_real': None, 'reproj_px_median_mirror': None,
                   'focal_px': None, 'focal_source': None, 'mirror_normal': None,
                   'fps': None, 'per_frame': []}
        atomic_write_json(out / 'summary.json', summary)
        return summary
    sizes = [fr.image_size for fr in frames if fr.image_size]
    size = tuple(opts.image_size) if opts.image_size else \
        max(set(sizes), key=sizes.count) if sizes else None
    if size is None:
        if opts.K is None:
            raise ValueError(f'{input_dir}: the annotations do not give the image size '
                             '(OpenPose files do not): pass --image-size W H or --K')
        size = (int(round(2 * opts.K[0, 2])), int(round(2 * opts.K[1, 2])))
    kept = []
    for fr in frames:
        if fr.image_size and fr.image_size != size:
            skipped.append({'frame': fr.name, 'reason': f'image size {fr.image_size} differs '
                            f'from the clip\'s {size}'})
            LOG.warning('skipped %s: image size %s differs from %s', fr.path, fr.image_size,
                        size)
        else:
            kept.append(fr)
    pairs, roles, pair_errors = pairs_from_frames(kept)
    single = opts.mode == 'single'
    by_name = {name: (real, mirror) for name, real, mirror in pairs}
    if single:  # the real person alone is enough
        for fr in kept:
            if fr.name not in by_name and fr.people:
                by_name[fr.name] = (fr.people[0].keypoints, None)
    else:
        skipped += [{'frame': e['frame'], 'reason': e['reason']} for e in pair_errors]
    camera, cal = _camera(kept, size, pairs, opts, model, kept)
    if cal is None:
        cal = calibrate(kept, size, K=camera.K)
    normal_prior = None if cal.v0 is None else intr.normal_from_vp(cal.v0, camera.K)

    fitter = MirrorFitter(model, camera, MODES[opts.mode], normal_prior=normal_prior,
                          height=opts.height)
    ckpt = out / CHECKPOINT
    # Sequences are fitted as MirrorFitter.fit_sequence fits them (the bench's reflect-seq):
    # a first pass over `shape_first` frames for beta (reflect), every frame with that beta
    # fixed, then (config `sequence_backward`) a reverse pass from the last frame that
    # replaces a frame's fit where its cost is lower. Each phase is checkpointed per frame.
    sequence = not opts.independent
    shape_first = int(fitter.config.get('shape_first', 0)) if sequence and \
        fitter._window_config() is not None else 0
    backward = sequence and not opts.forward_only and \
        bool(fitter.config.get('sequence_backward', False))
    per_frame, done, done_back, phase, betas = {}, set(), set(), 'forward', None
    # reverse pass: each pass's cost per frame, and the reverse fits still waiting for their
    # window of costs (config sequence_backward_window: the same rule as fit_sequence)
    half = int(fitter.config.get('sequence_backward_window', 0))
    cost = {'forward': {}, 'backward': {}}
    pending = {}
    if opts.resume and ckpt.is_file():
        saved = _load_checkpoint(ckpt)
        betas, phase = saved.get('betas'), saved.get('phase', 'forward')
        if betas is not None:
            fitter.set_shape(betas)
        fitter.restore_stream_state(saved['stream'])
        per_frame = {p['frame']: p for p in saved['per_frame']}
        done, done_back = set(saved['done']), set(saved.get('done_back', []))
        cost, pending = saved.get('cost', cost), saved.get('pending', {})
        skipped = [s for s in skipped if s['frame'] not in done] + [
            s for s in saved['skipped'] if s not in skipped]
    order = [fr for fr in kept if fr.name in by_name]

    def observation(fr):
        real, mirror = by_name[fr.name]
        return Observation(real=real, mirror=mirror, image_size=size, frame=fr.name)

    if shape_first and betas is None and len(order) > 1:
        betas = fitter.estimate_shape([observation(fr) for fr in order[:shape_first]])
        fitter.set_shape(betas)
        fitter.reset()
    todo = [fr for fr in order if fr.name not in done]
    todo_back = [fr for fr in order[::-1] if fr.name not in done_back] if backward else []
    bar = None
    if progress:
        from tqdm import tqdm
        total = len(order) * (2 if backward else 1)
        bar = tqdm(total=total, initial=total - len(todo) - len(todo_back), unit='frame',
                   desc='fit', dynamic_ncols=True)
    rest_root = {}

    def root_for(betas):
        key = tuple(np.round(betas, 9))
        if key not in rest_root:
            with torch.no_grad():
                rest_root[key] = model(betas=torch.as_tensor(
                    betas, dtype=torch.float32)[None]).rest_root[0].numpy().astype(np.float64)
        return rest_root[key]

    def keep(fr, res):
        real, mirror = by_name[fr.name]
        write_frame_results(out, fr.name, res, root_for(res.real.betas))
        per_frame[fr.name] = {'frame': fr.name, 'reproj_px_real': res.reproj_px_real,
                              'reproj_px_mirror': res.reproj_px_mirror,
                              'quality': quality_score(res, real, mirror), 'ms': res.time_ms,
                              'image': fr.image, 'cost': res.extras.get('cost'),
                              'pass': phase}

    def checkpoint():
        checkpoints.save(ckpt, {'stream': fitter.stream_state(),
                                'per_frame': list(per_frame.values()), 'done': sorted(done),
                                'done_back': sorted(done_back), 'skipped': skipped,
                                'phase': phase, 'betas': betas, 'cost': cost,
                                'pending': pending})

    index = {fr.name: i for i, fr in enumerate(order)}

    def decide(i):
        """Keep frame i's reverse fit where the reverse pass's cost, summed over the frames
        within `half` of it, is lower (or the forward pass has no fit of it)."""
        fr = order[i]
        res = pending.pop(fr.name, None)
        if res is None:
            return
        lo = max(i - half, 0)
        names = [f.name for f in order[lo:i + half + 1]]  # (only the window: long clips)
        if prefers_reverse([cost['forward'].get(n) for n in names],
                           [cost['backward'].get(n) for n in names], i - lo, half):
            keep(fr, res)
            skipped[:] = [s for s in skipped if s['frame'] != fr.name]

    t_fit = time.perf_counter()
    fitted_now = 0  # frames fitted by this run (a frame fitted in both passes counts once)
    forward_now = set() if phase != 'forward' else {fr.name for fr in todo}
    try:
        if phase == 'forward':
            for fr in todo:
                prev = None if opts.independent else fitter.previous_state
                try:
                    res = fitter.fit_frame(observation(fr), prev)
                except ValueError as exc:
                    skipped.append({'frame': fr.name, 'reason': str(exc)})
                    LOG.warning('frame %s skipped: %s', fr.name, exc)
                    fitter.previous_state = None
                else:
                    keep(fr, res)
                    cost['forward'][fr.name] = res.extras['cost']
                    fitted_now += 1
                if opts.independent:
                    fitter.reset()
                done.add(fr.name)
                checkpoint()
                if bar:
                    bar.update(1)
            if backward:
                phase = 'backward'
                fitter.reset()  # (keeps the fixed beta)
                checkpoint()
        for fr in todo_back:
            try:
                res = fitter.fit_frame(observation(fr), fitter.previous_state)
            except ValueError:
                fitter.previous_state = None  # the forward pass's outcome stands
            else:
                fitted_now += int(fr.name not in forward_now)  # (a resumed reverse pass)
                cost['backward'][fr.name] = res.extras['cost']
                pending[fr.name] = res
            i = index[fr.name]
            if i + half < len(order):  # its window's last reverse cost is in
                decide(i + half)
            if i == 0:  # the pass is over: the frames whose windows reach below 0
                for j in range(min(half, len(order))):
                    decide(j)
            done_back.add(fr.name)
            checkpoint()
            if bar:
                bar.update(1)
    finally:
        if bar:
            bar.close()
        elapsed = time.perf_counter() - t_fit
        rows = [per_frame[fr.name] for fr in order if fr.name in per_frame]
        summary = _summary(frames, read_errors, rows, skipped, camera, fitter, cal,
                           fitted_now, elapsed, roles, time.perf_counter() - t_start)
        summary['input'] = str(Path(frames[0].path).parent.resolve()) if frames else None
        atomic_write_json(out / 'summary.json', summary)
        atomic_write_json(out / 'camera.json', {'K': camera.K.tolist(), 'source':
                                                camera.source, 'image_size': list(size)})
        plane = _plane_of(fitter)
        atomic_write_json(out / 'mirror.json', {
            'normal': None if plane is None else plane[0], 'offset': None if plane is None
            else plane[1], 'source': 'fit (reflect plane, sequence mean)' if plane else
            'none', 'v0': None if cal.v0 is None else cal.v0.tolist(),
            'normal_from_vanishing_point': None if normal_prior is None
            else normal_prior.tolist()})
    return summary


def _plane_of(fitter):
    if fitter.seq_plane is None:
        return None
    p = fitter.seq_plane.double().numpy()
    n = p[:3] / np.linalg.norm(p[:3])
    return n.tolist(), float(p[3])


def _summary(frames, read_errors, per_frame, skipped, camera, fitter, cal, fitted_now,
             elapsed, roles, total_s):
    rr = [p['reproj_px_real'] for p in per_frame]
    rm = [p['reproj_px_mirror'] for p in per_frame if p['reproj_px_mirror'] is not None]
    plane = _plane_of(fitter)
    return {
        'input': None,
        'frames_total': len(frames) + len(read_errors),
        'frames_fitted': len(per_frame),
        'frames_skipped': len(skipped),
        'skipped': skipped,
        'reproj_px_median_real': float(np.median(rr)) if rr else None,
        'reproj_px_median_mirror': float(np.median(rm)) if rm else None,
        'focal_px': camera.focal,
        'focal_source': camera.source,
        'mirror_normal': None if plane is None else plane[0],
        'mirror_offset': None if plane is None else plane[1],
        'fps': fitted_now / elapsed if elapsed > 0 and fitted_now else None,
        'seconds_total': total_s,
        'method': fitter.method,
        'roles': roles,
        'per_frame': per_frame,
    }


def _load_checkpoint(path):
    """The checkpoint's state, its keys checked (CheckpointError names what is missing)."""
    saved = checkpoints.load(path)
    need = ('stream', 'per_frame', 'done', 'skipped')
    if not isinstance(saved, dict) or any(k not in saved for k in need):
        raise checkpoints.CheckpointError(
            f'{path}: checkpoint lacks {[k for k in need if k not in (saved or {})]}; '
            'delete it or run without --resume')
    return saved
