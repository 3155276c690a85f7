#!/usr/bin/env python3
"""Throughput of `mirror-pose fit` on a synthetic 300-frame clip: frames per second of the
fitting loop and of the whole command (reading, calibration, writing). Prints figures;
compare runs made on the same machine."""

import argparse
import sys
import tempfile
import time

import numpy as np
import torch

from mirror_pose_ros.body.io import load_body_model
from mirror_pose_ros.eval import metrics
from mirror_pose_ros.offline import fit_folder, FitOptions
from mirror_pose_ros.synth.scene import make_scene
from mirror_pose_ros.synth.write import write_scene


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--frames', type=int, default=300)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--motion', default='jumping_jack')
    parser.add_argument('--threads', type=int, default=1)
    parser.add_argument('--forward-only', action='store_true', help='skip the reverse pass')
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    model = load_body_model()
    scene = make_scene(model, np.random.default_rng(args.seed), frames=args.frames,
                       motion=args.motion)
    with tempfile.TemporaryDirectory() as tmp:
        annots = write_scene(scene, f'{tmp}/clip')
        t0 = time.perf_counter()
        opts = FitOptions(forward_only=args.forward_only)
        summary = fit_folder(annots, f'{tmp}/run', model, opts, progress=False)
        total = time.perf_counter() - t0
        import json
        kp = np.stack([np.array(json.load(open(f'{tmp}/run/keypoints3d/{t:06d}.json'))[0]
                                ['keypoints3d'])[:, :3] for t in range(args.frames)])
    passes = 'forward only' if args.forward_only else 'forward + reverse'
    print(f'{args.frames} frames ({args.motion}, {passes}), torch threads {args.threads}: '
          f'fit loop {summary["fps"]:.1f} frames/s, whole command {args.frames / total:.1f} '
          f'frames/s; MPJPE {metrics.mpjpe(kp, scene.kp3d).mean():.1f} mm, PA-MPJPE '
          f'{metrics.pa_mpjpe(kp, scene.kp3d).mean():.1f} mm')
    return 0


if __name__ == '__main__':
    sys.exit(main())
