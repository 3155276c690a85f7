#!/usr/bin/env python3
"""Benchmark the body model: load time, forward+backward per call, keypoint path vs mesh.

Prints a table; compare the ratios of one run (the machine is shared and noisy).
"""

import argparse
import sys
import time

import torch

from mirror_pose_ros.body.io import load_body_model


def time_call(fn, repeats):
    fn()  # warm-up
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats * 1000.0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--model', default=None, help='SMPL file (default: embedded)')
    parser.add_argument('--repeats', type=int, default=50)
    parser.add_argument('--threads', type=int, default=0, help='torch threads (0: default)')
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    model = load_body_model(args.model)
    load_ms = (time.perf_counter() - t0) * 1000.0
    print(f'model {model.name}: {model.num_vertices} vertices, loaded in {load_ms:.1f} ms, '
          f'torch threads {torch.get_num_threads()}')
    print(f'{"batch":>5} {"path":>14} {"fwd ms":>9} {"fwd+bwd ms":>11}')
    for batch in (1, 2):
        params = [torch.zeros(batch, n, requires_grad=True) for n in (10, 69, 3, 3)]

        def run(full, backward, params=params):
            out = model(*params, return_vertices=full)
            if backward:
                out.keypoints.square().sum().backward()

        rows = {}
        for full, label in ((False, 'keypoints'), (True, 'full mesh')):
            with torch.no_grad():
                fwd = time_call(lambda full=full: run(full, False), args.repeats)
            fb = time_call(lambda full=full: run(full, True), args.repeats)
            rows[label] = fb
            print(f'{batch:>5} {label:>14} {fwd:>9.2f} {fb:>11.2f}')
        ratio = rows['full mesh'] / rows['keypoints']
        print(f'{batch:>5} {"speed-up":>14} {"":>9} {ratio:>10.1f}x')
    return 0


if __name__ == '__main__':
    sys.exit(main())
