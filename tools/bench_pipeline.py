#!/usr/bin/env python3
"""Streams a synthetic 300-frame clip at 30 fps through the live pipeline (separate
processes over DDS on loopback) and prints the achieved output rate and the p50 / p99
end-to-end latency (stamp to fitted output)."""

import argparse
import sys
import tempfile

from mirror_pose_ros.ros.demo import format_report, run_demo


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--frames', type=int, default=300)
    parser.add_argument('--rate', type=float, default=30.0)
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        report = run_demo(tmp, seed=args.seed, frames=args.frames, rate=args.rate,
                          log=lambda m: None)
        print(format_report(report))
    return 0


if __name__ == '__main__':
    sys.exit(main())
