"""One clip of a batch, ROS-free and engine-free: what a worker runs.

A clip is an annotation folder or a capture ``.mcap``. It is fitted as ``mirror-pose fit``
fits it, into a private folder beside the output (``OUT/.partial/``), which is renamed
into place when the fit is done: a clip's folder under ``OUT`` is complete or absent,
never half-written, whatever kills the worker.
"""

import hashlib
import json
import os
import shutil
import time
import uuid
from pathlib import Path

OPTION_KEYS = ('mode', 'forward_only', 'independent', 'focal', 'height', 'auto_focal',
               'smooth')
RECORD = 'batch.json'  # in each clip folder: its input and the options it was fitted with


def options_key(options):
    """A short hash of the options that change a fit (a clip done with other options is
    fitted again)."""
    text = json.dumps({k: options.get(k) for k in OPTION_KEYS}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def is_done(clip_dir, options):
    """Whether ``clip_dir`` holds a finished fit of the same options."""
    clip_dir = Path(clip_dir)
    try:
        record = json.loads((clip_dir / RECORD).read_text())
    except (OSError, ValueError):
        return False
    return (clip_dir / 'summary.json').is_file() and \
        record.get('options_key') == options_key(options)


def fit_clip(source, clip_dir, options, threads=1):
    """Fit one clip into ``clip_dir`` (atomically; see the module docstring).

    Args:
        source: an annotation folder, a video (detected first, as ``fit VIDEO`` does:
            its annots/, scene.png and detect_summary.json land in the clip's folder) or
            a capture ``.mcap``.
        clip_dir: the clip's output folder (replaced when done).
        options: {mode, forward_only, independent, focal, height, auto_focal, smooth}
            (:class:`~mirror_pose_ros.offline.FitOptions` fields).
        threads: torch threads of this worker (1: several workers share the cores).
    Returns:
        {frames_total, frames_fitted, frames_skipped, seconds, fps}.
    Raises:
        ValueError or OSError for an input that cannot be fitted at all (the batch records
        it as failed once its retries are spent).
    """
    import torch

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.detect.source import is_video
    from mirror_pose_ros.io.annotations import atomic_write_json
    from mirror_pose_ros.offline import fit_folder, FitOptions

    torch.set_num_threads(int(threads))
    t0 = time.perf_counter()
    source, clip_dir = Path(source), Path(clip_dir)
    partial = clip_dir.parent / '.partial' / f'{clip_dir.name}.{uuid.uuid4().hex[:8]}'
    partial.mkdir(parents=True)
    try:
        folder, extra = source, {}
        if source.suffix == '.mcap':
            from mirror_pose_ros.io.capture import capture_to_annotations
            folder = capture_to_annotations(source, partial / 'annots')['folder']
        elif is_video(source):
            from mirror_pose_ros.detect import make_detector
            from mirror_pose_ros.detect.run import detect_clip
            from mirror_pose_ros.fitting.focal import IGNORED
            det = detect_clip(source, partial, make_detector('blazepose', threads=threads),
                              progress=False)
            folder = partial / 'annots'
            extra = dict(scene_image=det['scene_image'], scene_frame=det['scene_frame'],
                         focal_ignored=IGNORED)
        opts = FitOptions(**{k: options[k] for k in OPTION_KEYS if k in options}, **extra)
        summary = fit_folder(folder, partial, load_body_model(options.get('model')), opts,
                             progress=False)
        if not summary['frames_fitted']:
            reasons = sorted({s['reason'] for s in summary['skipped']})[:3]
            raise ValueError(f'{source}: no frame fitted ({"; ".join(reasons) or "no frames"})')
        atomic_write_json(partial / RECORD, {'input': str(source.resolve()),
                                             'options': options,
                                             'options_key': options_key(options)})
        _replace_dir(partial, clip_dir)
        if source.suffix == '.mcap' or is_video(source):  # the annotations where they now are
            summary['input'] = str((clip_dir / 'annots').resolve())
            atomic_write_json(clip_dir / 'summary.json', summary)
    finally:
        shutil.rmtree(partial, ignore_errors=True)
    seconds = time.perf_counter() - t0
    return {'frames_total': summary['frames_total'], 'frames_fitted': summary['frames_fitted'],
            'frames_skipped': summary['frames_skipped'], 'seconds': seconds,
            'fps': summary['frames_fitted'] / seconds if seconds > 0 else None}


def _replace_dir(new, target):
    """Put folder ``new`` at ``target``: an earlier folder there is moved aside first, then
    removed (two renames; a reader sees the old folder or the new one)."""
    old = None
    if target.exists():
        old = new.parent / f'{target.name}.old.{uuid.uuid4().hex[:8]}'
        os.replace(target, old)
    os.replace(new, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
