"""Batch scaling: the same clips fitted by `mirror-pose batch` on 1 and on 2 workers (a
local cluster each), and the engine's per-task overhead against a clip's fit time.

    python -m mirror_pose_ros.ros.env -- .venv/bin/python tools/bench_batch.py \
        --clips 8 --frames 60

Prints wall time per worker count, the speed-up, the mean fit time of a clip (as the
workers measured it) and the overhead per task: (wall x workers - summed fit time) / clips.
"""

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np


def main():
    from mirror_pose_ros.batch.run import run_batch
    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.synth.scene import make_scene
    from mirror_pose_ros.synth.write import write_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--clips', type=int, default=8)
    ap.add_argument('--frames', type=int, default=60)
    ap.add_argument('--workers', type=int, nargs='+', default=[1, 2])
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix='bench_batch_'))
    model = load_body_model()
    clips = [write_scene(make_scene(model, np.random.default_rng(s), frames=args.frames),
                         root / 'in' / f'clip{s:02d}') for s in range(args.clips)]
    walls = {}
    for n in args.workers:
        report = run_batch(clips, root / f'out{n}', workers=n, progress=False)
        fit = sum(r['seconds'] for r in report['rows'] if r['status'] == 'done')
        walls[n] = report['seconds']
        overhead = (report['seconds'] * n - fit) / args.clips
        print(f'{n} worker(s): {report["done"]}/{args.clips} clips, {report["frames_fitted"]} '
              f'frames in {report["seconds"]:.1f} s ({report["fps"]:.1f} frames/s); a clip '
              f'{fit / args.clips:.2f} s to fit, engine overhead {overhead:.2f} s a task '
              '(cluster start included)')
    base = min(args.workers)
    for n in args.workers:
        if n != base:
            print(f'speed-up {n} vs {base} worker(s): {walls[base] / walls[n]:.2f}x')
    print(json.dumps({'walls_s': walls, 'clips': args.clips, 'frames': args.frames}))


if __name__ == '__main__':
    main()
