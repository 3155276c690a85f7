#!/usr/bin/env python3
"""Live from pixels: a rendered 1080p clip with ground truth through the separate nodes
(``mirror-pose demo --pixels``: video_publisher JPEG -> keypoint_detector -> ingestion ->
calibration -> fitting, each its own process) and through ``mirror-pose live`` (one
process, the frames handed to the detector), at each rate asked. Prints per run: frames
fitted of those played, the detector's frames out and drops, latency p50 / p99 from the
image stamp to the fit (the recorder's receipt), the detector's stages, the live run's
CPU cores (its start-up included), and MPJPE / PA-MPJPE against the render's truth.

Run under the ROS safety wrapper:
    python -m mirror_pose_ros.ros.env -- python tools/bench_live_video.py --runs 2
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _cpu_children():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _fits(mcap):
    """{stamp: (keypoints (25, 3), receipt log time s)} of the recorded /fit/joints3d."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out = {}
    with open(mcap, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, _, message, msg in reader.iter_decoded_messages(topics=['/fit/joints3d']):
            t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            out[round(t, 6)] = (np.array([(p.position.x, p.position.y, p.position.z)
                                          for p in msg.poses]), message.log_time * 1e-9)
    return out


def _accuracy(fits, first, rate, gt):
    from mirror_pose_ros.eval import metrics
    stamps = sorted(fits)
    idx = np.array([int(round((t - first) * rate)) for t in stamps])
    ok = (idx >= 0) & (idx < len(gt['kp3d']))
    pred = np.stack([fits[t][0] for t, k in zip(stamps, ok) if k])
    truth = gt['kp3d'][idx[ok]]
    lat = [1e3 * (fits[t][1] - t) for t in stamps]
    return {'fitted': int(ok.sum()), 'mpjpe_mm': float(metrics.mpjpe(pred, truth).mean()),
            'pa_mpjpe_mm': float(metrics.pa_mpjpe(pred, truth).mean()),
            'latency_p50_ms': float(np.percentile(lat, 50)),
            'latency_p99_ms': float(np.percentile(lat, 99))}


def run_nodes(out, seed, frames, rate):
    """The separate nodes (the pixel demo); returns its row."""
    from mirror_pose_ros.ros.demo import run_demo
    rep = run_demo(out, seed=seed, frames=frames, rate=rate, pixels=True, offline=False,
                   refit=False, log=lambda m: None)
    det = rep.get('detector', {})
    return {'path': 'nodes', 'rate': rate, 'played': frames, 'fitted': rep['frames_out'],
            'detector_out': det.get('frames_out'), 'detector_dropped': det.get('dropped'),
            'latency_p50_ms': rep['latency_p50_ms'], 'latency_p99_ms': rep['latency_p99_ms'],
            'mpjpe_mm': rep['mpjpe_mm'], 'pa_mpjpe_mm': rep.get('pa_mpjpe_mm'),
            'stages': {k: det.get(k) for k in ('wait_ms_p50', 'decode_ms_p50',
                                                'infer_ms_p50', 'infer_ms_p99')},
            'cpu_cores': None}  # (the demo's wall time holds the render: not measured)


def run_live(out, clip, gt, frames, rate):
    """``mirror-pose live`` on the same clip; returns its row."""
    Path(out).mkdir(parents=True, exist_ok=True)
    mcap = Path(out) / 'live.mcap'
    first = time.time() + 12.0  # (frame i stamped first + i / rate: its truth's index)
    cpu, t0 = _cpu_children(), time.perf_counter()
    proc = subprocess.run([sys.executable, '-m', 'mirror_pose_ros.cli', 'live', str(clip),
                           '--rate', str(rate), '--record', str(mcap), '--status-every', '0',
                           '--ros-args', '-p', f'video_publisher:first_stamp:={first}'],
                          capture_output=True, text=True, env=dict(os.environ), timeout=900)
    wall = time.perf_counter() - t0
    if proc.returncode:
        raise RuntimeError(proc.stderr[-2000:])
    lines = proc.stdout.splitlines()
    done = next(ln for ln in lines if ln.startswith('live: done after'))
    stages = next(ln for ln in lines if ln.startswith('detector stages'))
    row = {'path': 'live', 'rate': rate, 'played': frames, 'status': done,
           'stages': stages, 'cpu_cores': (_cpu_children() - cpu) / wall}
    row.update(_accuracy(_fits(mcap), first, rate, gt))
    return row


def main(argv=None):
    from mirror_pose_ros.ros.env import apply_ros_safety
    apply_ros_safety()  # (a run of the project's own: its domain, its log folder)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seed', type=int, default=5, help='render seed (default 5)')
    ap.add_argument('--frames', type=int, default=150, help='clip length (default 150)')
    ap.add_argument('--rates', default='25,30', help='frames/s, comma-separated')
    ap.add_argument('--runs', type=int, default=2, help='runs of each (default 2)')
    ap.add_argument('--json', help='write the rows as JSON')
    args = ap.parse_args(argv)
    rows = []
    for rate in [float(r) for r in args.rates.split(',')]:
        for run in range(args.runs):
            out = Path(tempfile.mkdtemp(prefix='bench_live_video_'))
            rows.append(run_nodes(out, args.seed, args.frames, rate))
            gt = np.load(out / 'clip' / 'gt.npz')
            rows.append(run_live(out / 'live', out / 'clip.mp4', gt, args.frames, rate))
            for r in rows[-2:]:
                print(f'{r["path"]:5s} {rate:4.0f} fps run {run + 1}: fitted {r["fitted"]}/'
                      f'{r["played"]}, latency p50 {r["latency_p50_ms"]:.0f} ms, p99 '
                      f'{r["latency_p99_ms"]:.0f} ms, MPJPE {r["mpjpe_mm"]:.1f} mm, PA '
                      f'{r["pa_mpjpe_mm"]:.1f} mm'
                      + (f', CPU {r["cpu_cores"]:.2f} cores (start-up included)'
                         if r['cpu_cores'] else '') + '; '
                      f'{r["stages"]}', flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
