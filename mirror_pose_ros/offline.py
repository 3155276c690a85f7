"""Offline fitting of annotation folders (``mirror-pose fit``), ROS-free.

Reads EasyMocap- or OpenPose-layout JSONs, decides who is the reflection, calibrates
(given K / focal, the files' K, mirror edges, else the annotation-free estimate),
fits the clip frame by frame (warm-started, one beta and plane per clip) or each frame
on its own, and writes per-frame results atomically, with a checkpoint after every frame
so that ``--resume`` continues exactly where an interrupted run stopped.
"""

import logging
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from mirror_pose_ros.detect.slots import needs_slots, slot_frames
from mirror_pose_ros.fitting import checkpoint as checkpoints
from mirror_pose_ros.fitting.fitter import MirrorFitter
from mirror_pose_ros.fitting.scene import scene_statures
from mirror_pose_ros.fitting.sequence import SequenceRun
from mirror_pose_ros.geometry import intrinsics as intr
from mirror_pose_ros.geometry.calibration import calibrate, pairs_from_frames, slot_pairs
from mirror_pose_ros.io.annotations import atomic_write_json, folder_repairs, read_folder
from mirror_pose_ros.io.results import write_frame_results
from mirror_pose_ros.types import Camera, Observation

LOG = logging.getLogger(__name__)
MODES = {'reflect': 'reflect', 'paper': 'paper', 'single': 'single'}
CHECKPOINT = '.checkpoint.pt'
CHECKPOINT_PERIOD_S = 2.0  # at most this much work is lost when the process is killed


@dataclass
class FitOptions:
    """How ``fit`` fits a folder (the CLI flags of the same names)."""
    mode: str = 'reflect'
    independent: bool = False
    resume: bool = False
    checkpoint_period_s: float = CHECKPOINT_PERIOD_S  # 0: after every frame
    workers: int = 1  # 2: the reverse pass in a second process (same results)
    focal: Optional[float] = None
    fov: Optional[float] = None          # horizontal field of view (deg), instead of focal
    K: Optional[np.ndarray] = None
    edges: Optional[dict] = None
    height: Optional[float] = None
    auto_focal: bool = True
    image_size: Optional[tuple] = None   # (W, H) when the annotations do not say
    forward_only: bool = False   # sequences: skip the reverse pass (config sequence_backward)
    smooth: bool = True          # sequences: the smoothing after the passes (sequence_smooth)
    scene_image: Optional[str] = None  # an image of the scene: its lines give the focal
    scene_frame: Optional[str] = None  # the annotation frame it shows (its people masked)
    focal_ignored: tuple = ()    # joints the auto focal leaves out (fitting.focal.IGNORED)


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
    if opts.fov is not None:
        from mirror_pose_ros.geometry.intrinsics import focal_from_fov
        return Camera.from_focal(focal_from_fov(opts.fov, size[0]), size, 'given fov'), None
    ks = [fr.K for fr in frames if fr.K is not None]
    if ks:
        return Camera(ks[0], 'given'), None

    def auto(p, v0):
        from mirror_pose_ros.fitting.focal import focal_by_fit

        obs = [Observation(real=r, mirror=m, image_size=size, frame=n) for n, r, m in p]
        if opts.independent:  # unrelated images: cold fits of a few of them
            return focal_by_fit(model, obs, v0, frames=8, sequence=False,
                                ignored=opts.focal_ignored)
        return focal_by_fit(model, obs, v0, ignored=opts.focal_ignored)

    edges, lines = opts.edges, None
    if edges is None and opts.scene_image is not None:
        edges, lines = scene_lines(calib_frames, size, opts.scene_image, opts.scene_frame)
    cal = calibrate(calib_frames, size, edges=edges,
                    auto_focal=auto if opts.auto_focal else None)
    cal.scene_lines = lines
    if cal.K is not None:
        source = 'scene lines' if lines and cal.focal_source == 'edges' else cal.focal_source
        return Camera(cal.K, source), cal
    focal = 1.2 * max(size)  # a common phone/webcam field of view (~75 deg horizontal)
    LOG.warning('focal length unknown (%s): using the default %.0f px',
                '; '.join(e['reason'] for e in cal.errors[-1:]), focal)
    return Camera.from_focal(focal, size, 'default'), cal


def scene_lines(frames, size, image_path, frame_name=None):
    """Mirror-edge segments from an image of the scene (geometry/lines.py) with v0 from the
    frames' keypoints: (edges or None when no plausible v1 was found, info or None)."""
    import cv2

    from mirror_pose_ros.geometry.lines import scene_edges
    bgr = cv2.imread(str(image_path))
    if bgr is None:
        LOG.warning('%s: not a readable image: no scene lines', image_path)
        return None, None
    first = calibrate(frames, size)  # v0 from the keypoints
    if first.v0 is None:
        return None, None
    shown = next((f for f in frames if f.name == frame_name), None)
    people = [p.keypoints for p in shown.people] if shown else []
    edges, info = scene_edges(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), first.v0, people)
    info['image'] = str(image_path)
    LOG.info('scene lines of %s: %s', image_path, info)
    return (edges if info['focal_px'] else None), info


def _clip(input_dir, opts):
    """Read and pair a folder: (frames, read_errors, size, by_name {frame: (real, mirror)},
    roles, skipped [{frame, reason}], kept frames, pairing stats of an ID-less crowd or
    None)."""
    frames, read_errors = read_folder(input_dir)
    crowd = None
    if needs_slots(frames):  # several people, no ids: paired over time, one id each
        frames, crowd = slot_frames(frames)
        LOG.info('paired the people over the clip (no ids in the files): %d pairs, %d people '
                 'unpaired', crowd['pairs'], crowd['unpaired'])
    skipped = [{'frame': e['frame'], 'reason': e['reason']} for e in read_errors]
    for e in read_errors:
        LOG.warning('skipped %s', e['reason'])  # (the reason names the file)
    repairs = folder_repairs(frames)
    if repairs:
        LOG.warning('input repaired: %s', repairs.line())
    if not frames:
        return frames, read_errors, None, {}, {}, skipped, [], crowd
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
    by_name = {name: (real, mirror) for name, real, mirror in pairs}
    if opts.mode == 'single':  # the real person alone is enough
        for fr in kept:
            if fr.name not in by_name and fr.people:
                by_name[fr.name] = (fr.people[0].keypoints, None)
    else:
        skipped += [{'frame': e['frame'], 'reason': e['reason']} for e in pair_errors]
    return frames, read_errors, size, by_name, roles, skipped, kept, crowd


def fit_folder(input_dir, out_dir, model, opts: FitOptions, progress: bool = True) -> dict:
    """Fit every frame of an annotation folder. Returns the summary dict (also written).

    A sequence is fitted as :meth:`MirrorFitter.fit_sequence` fits it (the bench's
    reflect-seq: a shape pass over the first frames, the clip forwards, then backwards),
    through the same :class:`~mirror_pose_ros.fitting.sequence.SequenceRun`, checkpointed
    after every frame so that ``opts.resume`` continues exactly.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    frames, read_errors, size, by_name, roles, skipped, kept, crowd = _clip(input_dir, opts)
    if not frames:
        summary = {'input': str(Path(input_dir).resolve()), 'frames_total': len(read_errors),
                   'frames_fitted': 0, 'frames_skipped': len(skipped), 'skipped': skipped,
                   'reproj_px_median_real': None, 'reproj_px_median_mirror': None,
                   'focal_px': None, 'focal_source': None, 'mirror_normal': None,
                   'fps': None, 'per_frame': []}
        atomic_write_json(out / 'summary.json', summary)
        return summary
    camera, cal = _camera(kept, size, None, opts, model, kept)
    if cal is None:
        cal = calibrate(kept, size, K=camera.K)
    normal_prior = None if cal.v0 is None else intr.normal_from_vp(cal.v0, camera.K)
    order = [fr for fr in kept if fr.name in by_name]
    slots = slot_pairs(kept) if not opts.independent else {}
    statures = {}  # pair k -> its stature at the scene's one scale (several people)
    if slots and opts.height is None and MODES[opts.mode] == 'reflect':
        statures = scene_statures(lambda: MirrorFitter(
            model, camera, 'reflect', normal_prior=normal_prior), {0: [
            Observation(real=by_name[fr.name][0], mirror=by_name[fr.name][1],
                        image_size=size, frame=fr.name) for fr in order], **{
            k: [Observation(real=real, mirror=mirror, image_size=size, frame=name)
                for name, real, mirror in pairs] for k, pairs in slots.items()}})
    fitter = MirrorFitter(model, camera, MODES[opts.mode], normal_prior=normal_prior,
                          height=statures.get(0, opts.height), scene_height=0 in statures)
    run = SequenceRun(fitter, [Observation(real=by_name[fr.name][0], mirror=by_name[fr.name][1],
                                           image_size=size, frame=fr.name) for fr in order],
                      independent=opts.independent, backward=False if opts.forward_only
                      else None, workers=opts.workers, smooth=None if opts.smooth else False)
    by_frame = {fr.name: fr for fr in order}
    per_frame, ckpt = {}, out / CHECKPOINT
    if opts.resume and ckpt.is_file():
        saved = _load_checkpoint(ckpt)
        run.load_state_dict(saved)
        per_frame = {p['frame']: p for p in saved['per_frame']}
        skipped = [s for s in skipped if s['frame'] not in run.done] + [
            s for s in saved['skipped'] if s not in skipped]
    bar = None
    if progress:
        from tqdm import tqdm
        # (in frames of the clip: each pass over it, the smoothing's too, a part of the bar)
        passes = max(run.steps_total / max(len(run.obs), 1), 1.0)
        bar = tqdm(total=run.steps_total, initial=run.steps_done, unit='frame',
                   unit_scale=1.0 / passes, dynamic_ncols=True,
                   desc=f'fit ({passes:.0f} passes)' if passes > 1 else 'fit',
                   bar_format='{l_bar}{bar}| {n:.0f}/{total:.0f} frames '
                              '[{elapsed}<{remaining}, {rate_fmt}]')
    writer = _FrameWriter(out, model, by_frame, by_name, per_frame)

    def keep(obs, res):
        writer.keep(obs.frame, res)
        skipped[:] = [s for s in skipped if s['frame'] != obs.frame]

    step = _Steps(ckpt, run, per_frame, skipped, opts.checkpoint_period_s, bar)

    def skip(obs, reason):
        skipped.append({'frame': obs.frame, 'reason': reason})

    t_fit = time.perf_counter()
    try:
        with step:
            run.run(keep, skip=skip, step=step)
    finally:
        if bar:
            bar.close()
        rows = [per_frame[fr.name] for fr in order if fr.name in per_frame]
        summary = _summary(frames, read_errors, rows, skipped, camera, fitter, cal,
                           run.fitted_now, time.perf_counter() - t_fit, roles,
                           time.perf_counter() - t_start)
        summary['input'] = str(Path(frames[0].path).parent.resolve()) if frames else None
        summary['image_size'] = list(size)
        summary['focal_info'] = cal.focal_info
        summary['scene_lines'] = cal.scene_lines
        if crowd is not None:
            summary['crowd_pairing'] = crowd
        if fitter.seq_betas is not None:  # (the clip's one shape: its stature, m)
            summary['stature_m'] = round(float(fitter.stature(
                torch.as_tensor(fitter.seq_betas).reshape(1, -1))[0]), 4)
        _write_run_files(out, summary, camera, size, fitter, cal, normal_prior)
    if slots:  # several people: each further pair fitted as its own sequence
        # (each pair's stature at the scene's one scale, m; {} when not shared)
        summary['scene_statures_m'] = {str(k): round(h, 4) for k, h in statures.items()}
        summary['bodies'] = {'0': len(per_frame), **{
            str(k): _fit_slot(out, model, camera, normal_prior, opts, k, pairs, size,
                              writer.root_for, statures.get(k, opts.height),
                              k in statures)
            for k, pairs in sorted(slots.items())}}
        _write_run_files(out, summary, camera, size, fitter, cal, normal_prior)
    return summary


def _fit_slot(out, model, camera, normal_prior, opts, slot, pairs, size, root_for,
              height=None, scene_height=False):
    """Fit one further pair's frames as a sequence (its own beta, the clip's camera and
    mirror normal; ``height``: its stature, m, or None; ``scene_height``: it is the
    scene's, :func:`~.fitting.scene.scene_statures`) and add it to their smpl/ and
    keypoints3d/ files as ids 2k and 2k + 1. Returns the frames fitted."""
    from mirror_pose_ros.io.results import add_frame_results
    obs = [Observation(real=real, mirror=mirror, image_size=size, frame=name)
           for name, real, mirror in pairs]
    fitter = MirrorFitter(model, camera, MODES[opts.mode], normal_prior=normal_prior,
                          height=height, scene_height=scene_height)
    results = fitter.fit_sequence(obs, backward=False if opts.forward_only else None,
                                  workers=opts.workers,
                                  smooth=None if opts.smooth else False)
    done = 0
    for o, res in zip(obs, results):
        if res is None:
            continue
        add_frame_results(out, o.frame, res, root_for(res.real.betas), 2 * slot)
        done += 1
    LOG.info('pair %d (ids %d, %d): %d of %d frames fitted', slot, 2 * slot, 2 * slot + 1,
             done, len(obs))
    return done


class _Steps:
    """The fit loop's ``step()``: the checkpoint, the progress bar, a deferred Ctrl-C.

    The checkpoint (it holds every fit so far) is written after the first frame, then at
    most every ``period`` seconds, and always at a frame boundary: inside ``with``, Ctrl-C
    is deferred to the end of the frame being fitted, which is then checkpointed, so an
    interrupted run loses nothing and a killed one at most the period. A second Ctrl-C
    stops at once.
    """

    def __init__(self, path, run, per_frame, skipped, period, bar):
        self.path, self.run, self.per_frame, self.skipped = path, run, per_frame, skipped
        self.period, self.bar = period, bar
        self.last_save, self.interrupted, self._handler = None, False, None

    def __call__(self):
        now = time.perf_counter()
        if self.interrupted or self.last_save is None or now - self.last_save >= self.period:
            checkpoints.save(self.path, {**self.run.state_dict(),
                                         'per_frame': list(self.per_frame.values()),
                                         'skipped': self.skipped})
            self.last_save = now
        if self.bar and self.run.steps_done > self.bar.n:
            self.bar.update(self.run.steps_done - self.bar.n)
        if self.interrupted:
            raise KeyboardInterrupt

    def _on_sigint(self, *_):
        if self.interrupted:
            raise KeyboardInterrupt
        self.interrupted = True

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._handler = signal.signal(signal.SIGINT, self._on_sigint)
        return self

    def __exit__(self, *exc):
        if self._handler is not None:
            signal.signal(signal.SIGINT, self._handler)
            self._handler = None
        return False


class _FrameWriter:
    """A kept fit to its files (smpl/, keypoints3d/) and its summary row."""

    def __init__(self, out, model, frames, keypoints, per_frame):
        self.out, self.model, self.frames, self.per_frame = out, model, frames, per_frame
        self.keypoints = keypoints  # frame -> (real (25, 3), mirror (25, 3) or None)
        self.rest_root = {}

    def root_for(self, betas):
        """The rest pelvis (3,) of ``betas`` (cached per distinct beta)."""
        key = tuple(np.round(betas, 9))
        if key not in self.rest_root:
            with torch.no_grad():
                self.rest_root[key] = self.model(betas=torch.as_tensor(
                    betas, dtype=torch.float32)[None]).rest_root[0].numpy().astype(np.float64)
        return self.rest_root[key]

    def keep(self, name, res):
        fr = self.frames[name]
        write_frame_results(self.out, name, res, self.root_for(res.real.betas))
        self.per_frame[name] = {
            'frame': name, 'reproj_px_real': res.reproj_px_real,
            'reproj_px_mirror': res.reproj_px_mirror,
            'quality': quality_score(res, *self.keypoints[name]), 'ms': res.time_ms,
            'image': fr.image, 'cost': res.extras.get('cost'), 'pass': res.extras['pass'],
            'smoothed': bool(res.extras.get('smoothed', False))}


def _write_run_files(out, summary, camera, size, fitter, cal, normal_prior):
    atomic_write_json(out / 'summary.json', summary)
    atomic_write_json(out / 'camera.json', {'K': camera.K.tolist(), 'source': camera.source,
                                            'image_size': list(size)})
    plane = _plane_of(fitter)
    atomic_write_json(out / 'mirror.json', {
        'normal': None if plane is None else plane[0], 'offset': None if plane is None
        else plane[1], 'source': 'fit (reflect plane, sequence mean)' if plane else 'none',
        'v0': None if cal.v0 is None else cal.v0.tolist(),
        'normal_from_vanishing_point': None if normal_prior is None
        else normal_prior.tolist()})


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
        'input_repairs': folder_repairs(frames).to_json(),
        'reproj_px_median_real': float(np.median(rr)) if rr else None,
        'reproj_px_median_mirror': float(np.median(rm)) if rm else None,
        'focal_px': camera.focal,
        'focal_source': camera.source,
        'image_size': None,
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
