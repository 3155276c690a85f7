"""Pixels to bodies on rendered clips: the body model and its reflection rendered over a
tiled floor, written to .mp4, then `mirror-pose detect` (the shipped BlazePose backend)
and, with --fit, `mirror-pose fit` on its annotations -- the loop closed through pixels.

Per clip: both people found, roles right (person 0 nearer the true person's projection),
BODY_15 joints within 10% of the body's height of the true projection, detection fps
(decode + detect + pair + write), and with --fit: frames fitted, median reprojection,
MPJPE / PA-MPJPE / N-MPJPE (mm) against the true 3D keypoints, and the focal from the
floor's lines and from the keypoints alone (annotation-free), against the truth.

    python tools/bench_detect.py --seeds 0 1 2 3 --frames 30 --fit --json out.json
    python tools/bench_detect.py --seeds 0 1 2 3 --cartwheel 360     # upside down
"""

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def evaluate_detection(scene, annots):
    """Both found, roles right, BODY_15 within 10% of height: fractions over frames."""
    from mirror_pose_ros.body.keypoints import BODY15_IN_BODY25
    both = roles = 0
    within = []
    files = sorted(Path(annots).glob('*.json'))
    for t, f in enumerate(files):
        data = json.loads(f.read_text())
        people = {a['personID']: np.array(a['keypoints']) for a in data['annots']}
        both += len(people) >= 2
        if 0 not in people or 1 not in people:
            continue
        real, mirror = people[0], people[1]
        d_real = np.median(np.linalg.norm(real[:15, :2] - scene.clean2d[t][:15], axis=1))
        d_swap = np.median(np.linalg.norm(real[:15, :2] - scene.mirror_clean2d[t][:15], axis=1))
        roles += d_real < d_swap
        for kp, truth in ((real, scene.clean2d[t]), (mirror, scene.mirror_clean2d[t])):
            err = np.linalg.norm(kp[BODY15_IN_BODY25, :2] - truth[BODY15_IN_BODY25], axis=1)
            within.append(np.mean(err < 0.1 * np.ptp(truth[:, 1])))
    n = max(len(files), 1)
    return {'both_found': both / n, 'roles_right': roles / n,
            'body15_within_10pct': float(np.mean(within)) if within else 0.0}


def evaluate_fit(model, scene, annots, out, scene_image, scene_frame):
    """Fit the annotations twice (focal from the scene's lines, and annotation-free)."""
    from mirror_pose_ros.eval import metrics
    from mirror_pose_ros.fitting.focal import IGNORED
    from mirror_pose_ros.offline import FitOptions, fit_folder
    rows = {}
    for label, opts in (('lines', FitOptions(scene_image=scene_image, scene_frame=scene_frame)),
                        ('auto', FitOptions(focal_ignored=IGNORED))):  # as fit VIDEO does
        summary = fit_folder(annots, Path(out) / label, model, opts, progress=False)
        kp = []
        for t in range(scene.frames):
            path = Path(out) / label / 'keypoints3d' / f'{t:06d}.json'
            kp.append(np.array(json.loads(path.read_text())[0]['keypoints3d'])[:, :3]
                      if path.exists() else np.full((25, 3), np.nan))
        kp = np.array(kp)
        ok = np.isfinite(kp).all((1, 2))
        gt = scene.kp3d[ok]
        rows[label] = {
            'fitted': summary['frames_fitted'] / scene.frames,
            'reproj_px': summary['reproj_px_median_real'],
            'mpjpe': float(np.mean(metrics.mpjpe(kp[ok], gt))),
            'pa_mpjpe': float(np.mean(metrics.pa_mpjpe(kp[ok], gt))),
            'n_mpjpe': float(np.mean(metrics.n_mpjpe(kp[ok], gt))),
            'focal_err_pct': 100 * (summary['focal_px'] / scene.K[0, 0] - 1),
            'focal_source': summary['focal_source'],
        }
    return rows


def main(argv=None):
    """Run the benchmark; prints one line per clip and the means."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2, 3])
    p.add_argument('--frames', type=int, default=30)
    p.add_argument('--spin', type=float, default=0.0, help='the body turns round at this '
                   'many degrees a second (its back to the camera half the time)')
    p.add_argument('--cartwheel', type=float, default=0.0, help='the body cartwheels at '
                   'this many degrees a second (upside down at 180)')
    p.add_argument('--focal-range', type=float, nargs=2, default=(1000, 2200),
                   metavar=('LO', 'HI'), help='focal lengths drawn (px; 600 900: wide-angle)')
    p.add_argument('--fit', action='store_true', help='also fit and score in 3D')
    p.add_argument('--json', help='write the rows here')
    args = p.parse_args(argv)

    import cv2  # noqa: F401  (fail early without OpenCV)

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.detect import make_detector
    from mirror_pose_ros.detect.run import detect_clip
    from mirror_pose_ros.synth.render import render_scene, write_video
    from mirror_pose_ros.synth.scene import make_scene

    model = load_body_model()
    detector = make_detector('blazepose')
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in args.seeds:
            scene = make_scene(model, np.random.default_rng(seed), frames=args.frames,
                               spin_dps=args.spin, cartwheel_dps=args.cartwheel,
                               focal_range=tuple(args.focal_range))
            clip = Path(tmp) / f'clip{seed}.mp4'
            write_video(clip, (img for _, img in render_scene(model, scene)), 30,
                        scene.image_size)
            out = Path(tmp) / f'out{seed}'
            t0 = time.perf_counter()
            det = detect_clip(clip, out, detector, progress=False)
            row = {'seed': seed, 'motion': scene.motion, 'focal_true': scene.K[0, 0],
                   'detect_fps': det['fps'], 'seconds': time.perf_counter() - t0,
                   **evaluate_detection(scene, out / 'annots')}
            if args.fit:
                row.update({f'{k}_{label}': v for label, r in evaluate_fit(
                    model, scene, out / 'annots', out, det['scene_image'],
                    det['scene_frame']).items() for k, v in r.items()})
            rows.append(row)
            print(json.dumps({k: round(v, 3) if isinstance(v, float) else v
                              for k, v in row.items()}), flush=True)
    keys = [k for k, v in rows[0].items() if isinstance(v, float) and k != 'focal_true']
    means = {k: float(np.mean([r[k] for r in rows if r.get(k) is not None])) for k in keys}
    print('mean: ' + ', '.join(f'{k} {v:.3f}' for k, v in means.items()))
    if args.json:
        Path(args.json).write_text(json.dumps({'rows': rows, 'mean': means}, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
