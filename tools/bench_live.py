#!/usr/bin/env python3
"""Live accuracy against the offline fit on the same clips: for each seed, a synthetic clip
streamed through the live pipeline (``mirror-pose demo``: separate processes over DDS on
loopback), the same clip fitted as the bench's reflect-seq row does (true camera), and the
recorded capture refitted offline (``mirror-pose fit capture.mcap``: the live calibration's
camera). Prints MPJPE, PA-MPJPE, MRPE and scale-aligned MRPE per seed, their means, and
the ratios of the live means to the offline and refit means (the refit sees what the live
stream saw, its calibration included: the like-for-like reference).

The live stream learns the body's stature causally (shape windows, then a lock after 15
frames) and takes the calibration as it converges; both set MRPE, so one clip says little
(a 1% focal change can move a clip's stature several per cent): compare means over seeds.

Run under the ROS safety wrapper:
    python -m mirror_pose_ros.ros.env -- python tools/bench_live.py --seeds 0-3 --frames 300
"""

import argparse
import json
import sys
import tempfile

import numpy as np

from mirror_pose_ros.ros.demo import run_demo

KEYS = ('mpjpe_mm', 'pa_mpjpe_mm', 'mrpe_mm', 'mrpe_scaled_mm')
ROWS = (('live', ''), ('offline', 'offline_'), ('refit', 'refit_'))


def _seeds(text):
    out = []
    for part in text.split(','):
        a, _, b = part.partition('-')
        out += list(range(int(a), int(b or a) + 1))
    return out


def main(argv=None):
    from mirror_pose_ros.ros.env import apply_ros_safety
    apply_ros_safety()  # (a run of the project's own: its domain, its log folder)
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seeds', type=_seeds, default=_seeds('0-3'),
                    help='clips: seeds, e.g. 0-3 or 0,2,5 (default 0-3)')
    ap.add_argument('--frames', type=int, default=300, help='frames a clip (default 300)')
    ap.add_argument('--json', metavar='PATH', help='write every report as JSON')
    args = ap.parse_args(argv)
    reports = {}
    print(f'{"seed":>4} {"row":<8}{"MPJPE":>8}{"PA":>8}{"MRPE":>8}{"MRPE-s":>8}'
          f'{"out":>6}{"focal%":>8}', flush=True)
    for seed in args.seeds:
        with tempfile.TemporaryDirectory(prefix='bench_live_') as tmp:
            r = run_demo(tmp, seed=seed, frames=args.frames, log=lambda m: None)
        reports[seed] = r
        for row, prefix in ROWS:
            vals = ''.join(f'{r[prefix + k]:8.1f}' for k in KEYS)
            extra = f'{r["frames_out"]:6d}{r["focal_err_pct"]:8.2f}' if row == 'live' else ''
            print(f'{seed:>4} {row:<8}{vals}{extra}', flush=True)
    means = {row: [float(np.mean([r[prefix + k] for r in reports.values()])) for k in KEYS]
             for row, prefix in ROWS}
    for row, _ in ROWS:
        print(f'{"mean":>4} {row:<8}' + ''.join(f'{v:8.1f}' for v in means[row]))
    for ref in ('offline', 'refit'):
        print(f'{"":>4} {"live/" + ref[:3]:<8}' + ''.join(
            f'{a / b:8.2f}' for a, b in zip(means['live'], means[ref])))
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump({'seeds': args.seeds, 'frames': args.frames, 'means': means,
                       'reports': {str(k): v for k, v in reports.items()}}, fh, indent=2)
        print(f'wrote {args.json}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
