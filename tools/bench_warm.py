"""Warm-started frames of the reflect fit: a synthetic clip fitted frame by frame (each
warm-started from the last) several times; prints the per-frame median and mean (ms).

    .venv/bin/python tools/bench_warm.py [--frames 40] [--repeats 3] [--seed 0]

For A/B runs of two trees in one sitting: run it with PYTHONPATH set to each, alternating.
"""

import argparse
import time

import numpy as np
import torch


def main():
    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.fitting.fitter import MirrorFitter, observations_from_scene
    from mirror_pose_ros.synth.scene import make_scene
    from mirror_pose_ros.types import Camera

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--frames', type=int, default=40)
    ap.add_argument('--repeats', type=int, default=3)
    ap.add_argument('--seed', type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    model = load_body_model()
    scene = make_scene(model, np.random.default_rng(args.seed), frames=args.frames,
                       motion='squat')
    obs = observations_from_scene(scene)
    fitter = MirrorFitter(model, Camera(scene.K), 'reflect', normal_prior=scene.plane_normal)
    fitter.fit_sequence(obs[:5], backward=False, shape_first=0)  # warm up
    times = []
    for _ in range(args.repeats):
        fitter.reset()
        for i, o in enumerate(obs):
            t = time.perf_counter()
            fitter.fit_frame(o, fitter.previous_state)
            if i:
                times.append(1000 * (time.perf_counter() - t))
    print(f'warm frame: median {np.median(times):.2f} ms, mean {np.mean(times):.2f} ms, '
          f'p99 {np.percentile(times, 99):.2f} ms ({len(times)} frames)')


if __name__ == '__main__':
    main()
