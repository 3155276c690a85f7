#!/usr/bin/env python3
"""Streams a synthetic 300-frame clip at 30 fps through the live pipeline (separate
processes over DDS on loopback) and prints the achieved output rate and the p50 / p99
end-to-end latency (stamp to fitted output).

``--runs N`` repeats the stream and prints the spread; ``--probe`` runs a separate process
beside each stream that times ~1 ms compute units and counts the stalls this machine
gives any process (a unit taking 20 ms or more). They set the floor of the latency tail:
one 100 ms stall delays the frame being fitted and the ones queued behind it.

Run under the ROS safety wrapper:
    python -m mirror_pose_ros.ros.env -- python tools/bench_pipeline.py --runs 3 --probe
"""

import argparse
import contextlib
import sys
import tempfile
from pathlib import Path
import time

import numpy as np

from mirror_pose_ros.ros.demo import format_report, run_demo


def _probe(stop, out):
    """Until ``stop`` is set: time ~1 ms compute units, one every ~10 ms (a tenth of a
    core), and put (units, median ms, stalls >= 20 ms, >= 100 ms, worst ms) on ``out``."""
    a = np.random.default_rng(0).normal(size=(120, 120))
    t, n = time.perf_counter(), 0
    while time.perf_counter() - t < 0.1:
        a @ a
        n += 1
    k = max(1, n // 100)
    d = []
    while not stop.is_set():
        t = time.perf_counter()
        for _ in range(k):
            a @ a
        d.append(1000 * (time.perf_counter() - t))
        time.sleep(0.009)
    d = np.array(d or [0.0])
    out.put((len(d), float(np.median(d)), int((d >= 20).sum()), int((d >= 100).sum()),
             float(d.max())))


class StallProbe:
    """A probe process beside the stream: the stalls this machine gives any process while
    the pipeline runs (they, not the fitting, make most of the latency tail here)."""

    def __enter__(self):
        import multiprocessing as mp
        ctx = mp.get_context('spawn')
        self.stop, self.out = ctx.Event(), ctx.Queue()
        self.proc = ctx.Process(target=_probe, args=(self.stop, self.out), daemon=True)
        self.proc.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.result = self.out.get(timeout=30)
        self.proc.join(timeout=10)

    def line(self):
        units, med, s20, s100, worst = self.result
        return (f'machine probe ({units} units of {med:.1f} ms beside the stream): stalls '
                f'>= 20 ms: {s20}, >= 100 ms: {s100}, worst {worst:.0f} ms')


def main(argv=None):
    from mirror_pose_ros.ros.env import apply_ros_safety
    apply_ros_safety()  # (a run of the project's own: its domain, its log folder)
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--frames', type=int, default=300)
    parser.add_argument('--rate', type=float, default=30.0)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--runs', type=int, default=1, help='streams to run (default 1)')
    parser.add_argument('--probe', action='store_true',
                        help='count machine stalls beside each stream (a probe process '
                        'using a tenth of a core)')
    parser.add_argument('--keep', metavar='DIR', help='keep each run\'s logs and capture '
                        'in DIR/run<i> (default: removed)')
    args = parser.parse_args(argv)
    reports = []
    for i in range(args.runs):
        probe = StallProbe() if args.probe else contextlib.nullcontext()
        kept = None if args.keep is None else Path(args.keep) / f'run{i + 1}'
        with (contextlib.nullcontext(str(kept)) if kept else
              tempfile.TemporaryDirectory()) as tmp, probe:
            report = run_demo(tmp, seed=args.seed, frames=args.frames, rate=args.rate,
                              log=lambda m: None, refit=False)  # (tools/bench_live.py)
        reports.append(report)
        if args.runs > 1:
            print(f'--- run {i + 1}/{args.runs}')
        print(format_report(report))
        if args.probe:
            print(probe.line())
    if args.runs > 1:
        def spread(key):
            v = [r[key] for r in reports if r.get(key) is not None]
            return '/'.join(f'{x:.1f}' for x in (min(v), float(np.median(v)), max(v))) \
                if v else 'n/a'
        print(f'over {args.runs} runs (min/median/max): output {spread("output_fps")} fps, '
              f'p99 {spread("latency_p99_ms")} ms; steady output '
              f'{spread("output_fps_steady")} fps, p99 {spread("latency_p99_ms_steady")} ms')
    return 0


if __name__ == '__main__':
    sys.exit(main())
