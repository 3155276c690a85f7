"""``mirror-pose export-dataset``: fitted clips -> one training-ready .npz (pseudo ground
truth, as the Mirrored-Human dataset was built)."""

from pathlib import Path

import numpy as np
import torch

from mirror_pose_ros.io.annotations import read_frame
from mirror_pose_ros.render.run import load_run


def export_dataset(run_dirs, out, model, min_quality=0.5, annots=None):
    """Collect frames of fit output folders with quality >= min_quality.

    The 2D keypoints are re-read from each run's input folder when it is known
    (summary['input']), else left as the reprojection of the fit. Returns a report dict.
    """
    rows = {k: [] for k in ('image', 'clip', 'frame', 'betas', 'global_orient', 'body_pose',
                            'transl', 'joints3d', 'keypoints3d', 'keypoints2d', 'K',
                            'quality')}
    report = {'clips': [], 'frames_kept': 0, 'frames_dropped': 0}
    for run in run_dirs:
        run = Path(run)
        summary, K, size, frames = load_run(run, model)
        quality = {p['frame']: p['quality'] for p in summary['per_frame']}
        kept = dropped = 0
        reasons = {}
        source = summary.get('input')
        for name, image, real, _mirror, _plane in frames:
            q = quality.get(name, 0.0)
            if q < min_quality:
                dropped += 1
                reasons['quality below threshold'] = reasons.get('quality below threshold',
                                                                 0) + 1
                continue
            t = {k: torch.as_tensor(getattr(real, k), dtype=torch.float32)[None]
                 for k in ('betas', 'body_pose', 'global_orient', 'transl')}
            with torch.no_grad():
                out_b = model(**t)
            kp3d = out_b.keypoints[0].numpy().astype(np.float64)
            uvw = kp3d @ K.T
            kp2d = np.c_[uvw[:, :2] / uvw[:, 2:], np.ones(25)]
            if source and (Path(source) / f'{name}.json').is_file():
                people = read_frame(Path(source) / f'{name}.json').people
                roles = summary.get('roles', {}).get(name)
                if roles is not None and roles['real'] < len(people):
                    kp2d = people[roles['real']].keypoints
            rows['image'].append(image or '')
            rows['clip'].append(run.name)
            rows['frame'].append(name)
            for k in ('betas', 'global_orient', 'body_pose', 'transl'):
                rows[k].append(getattr(real, k))
            rows['joints3d'].append(out_b.joints[0].numpy().astype(np.float64))
            rows['keypoints3d'].append(kp3d)
            rows['keypoints2d'].append(kp2d)
            rows['K'].append(K)
            rows['quality'].append(q)
            kept += 1
        skipped = len(summary.get('skipped', []))
        if skipped:
            reasons['not fitted'] = skipped
        report['clips'].append({'clip': str(run), 'kept': kept, 'dropped': dropped + skipped,
                                'reasons': reasons})
        report['frames_kept'] += kept
        report['frames_dropped'] += dropped + skipped
    arrays = {k: np.array(v) for k, v in rows.items()}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.stem + '.tmp.npz')
    np.savez_compressed(tmp, **arrays)
    tmp.replace(out)
    return report


def format_export_table(report):
    """The kept/dropped table of an export as text."""
    lines = [f'{"clip":<40}{"kept":>7}{"dropped":>9}  why']
    for c in report['clips']:
        why = ', '.join(f'{k}: {v}' for k, v in c['reasons'].items()) or '-'
        lines.append(f'{c["clip"][-40:]:<40}{c["kept"]:>7}{c["dropped"]:>9}  {why}')
    lines.append(f'{"total":<40}{report["frames_kept"]:>7}{report["frames_dropped"]:>9}')
    return '\n'.join(lines)
