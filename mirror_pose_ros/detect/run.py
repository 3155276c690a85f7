"""A clip (video or image folder) -> EasyMocap annotation JSONs with roles.

``annots/NNNNNN.json`` per frame: personID 0 the person, 1 the reflection (its keypoints as
the detector labels a reflection, what the fitter takes); with several people each further
pair in a slot k of its own, 2k the person and 2k + 1 the reflection
(:class:`PairSlots`); people in no pair as 100 + their track id; ``detect_summary.json``
beside it, and ``scene.png``: a paired frame from the middle of the clip, whose lines
``fit`` uses for the focal length. Frames are written as they are done (atomic), so an
interrupted run keeps what it did.
"""

import json
import time
from pathlib import Path

import numpy as np

from mirror_pose_ros.detect.pairing import RoleTracker
from mirror_pose_ros.detect.slots import slotted
from mirror_pose_ros.detect.source import FrameSource
from mirror_pose_ros.io.annotations import PairSlots, atomic_write_json, write_easymocap_frame


def detect_clip(source, out, detector, progress=True, limit=None, fps=None):
    """Detect and pair every frame of ``source`` (path) into ``out``/annots.

    Returns the summary dict (also written to ``out``/detect_summary.json): frames,
    frames with 2+ people, paired frames, people per frame (counts), ms per frame (median,
    p90), fps of the whole loop (decode, detect, pair, write).
    """
    src = source if isinstance(source, FrameSource) else FrameSource(source, fps)
    out = Path(out)
    annots = out / 'annots'
    annots.mkdir(parents=True, exist_ok=True)
    total = min(src.count, limit) if limit and src.count else (limit or src.count or None)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=total, unit='frame', desc='detect', leave=False)
    if hasattr(detector, 'reset'):
        detector.reset()
    pairing, slots = RoleTracker(), PairSlots()
    # One frame kept for the scene's lines (the focal): the middle one, or the first.
    scene_at = (min(src.count, limit) if limit and src.count else src.count) // 2
    scene_frame = None
    per_frame, ms, cues = [], [], {'geometry': 0, 'tracks': 0, 'few joints': 0}
    paired = 0
    t0 = time.perf_counter()
    for i, name, rgb in src:
        if limit and i >= limit:
            break
        t = time.perf_counter()
        people = detector(rgb)
        kps = [p.body25 for p in people]
        ids = [p.track_id for p in people]
        pairs = pairing.update(kps, None if any(x is None for x in ids) else ids)
        ms.append((time.perf_counter() - t) * 1e3)
        written = slotted(kps, ids, pairs, slots)
        if pairs:
            paired += 1
            cues[pairs[0].cue] = cues.get(pairs[0].cue, 0) + 1
        pair = pairs[0] if pairs else None
        write_easymocap_frame(annots / f'{name}.json', f'{name}', src.size, written,
                              extra={'detector': getattr(detector, 'name', 'detector')})
        per_frame.append(len(people))
        if scene_frame is None and i >= scene_at and pair is not None:
            import cv2
            cv2.imwrite(str(out / 'scene.png'), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            scene_frame = name
        if bar is not None:
            bar.update(1)
            bar.set_postfix(people=len(people), paired=f'{paired}/{len(per_frame)}')
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t0
    n = len(per_frame)
    counts = np.bincount(per_frame) if n else np.zeros(1, int)
    summary = {
        'source': str(src.path), 'image_size': list(src.size), 'video_fps': src.fps,
        'detector': getattr(detector, 'name', 'detector'), 'frames': n,
        'frames_2plus': int(sum(c >= 2 for c in per_frame)),
        'frames_paired': paired, 'paired_by': cues,
        'people_per_frame': {str(k): int(c) for k, c in enumerate(counts) if c},
        'ms_per_frame_median': float(np.median(ms)) if ms else None,
        'ms_per_frame_p90': float(np.percentile(ms, 90)) if ms else None,
        'fps': n / wall if wall > 0 and n else None,
        'calls': dict(getattr(detector, 'calls', {})),
        'scene_image': str(out / 'scene.png') if scene_frame else None,
        'scene_frame': scene_frame,
    }
    atomic_write_json(out / 'detect_summary.json', summary)
    return summary


def format_summary(s):
    """One line for the terminal."""
    n = max(s['frames'], 1)
    fps = 'n/a' if s['fps'] is None else f'{s["fps"]:.1f}'
    return (f'{s["frames"]} frames: 2+ people in {s["frames_2plus"]} '
            f'({100 * s["frames_2plus"] / n:.1f}%), paired {s["frames_paired"]} '
            f'({100 * s["frames_paired"] / n:.1f}%; by geometry {s["paired_by"]["geometry"]}, '
            f'by tracks {s["paired_by"]["tracks"]}, by few joints '
            f'{s["paired_by"]["few joints"]}); people per frame '
            f'{json.dumps(s["people_per_frame"])}; {fps} frames/s')
