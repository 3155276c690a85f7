"""Recorder crash safety: stream observations at a rate to a live mcap_recorder process,
SIGKILL it, and count what `mirror-pose fit capture.mcap`'s reader gets back.

    python -m mirror_pose_ros.ros.env -- .venv/bin/python tools/bench_recorder.py \
        --seconds 10 --rate 30 [--flush-period 1.0]

Prints the observations published, those published more than one flush period before the
kill, how many of each were read back, the file size.
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def kill_run(seconds, rate, flush_period=1.0, out_dir=None):
    """One run; returns a dict of counts (see the module docstring)."""
    import numpy as np
    import rclpy
    from geometry_msgs.msg import PolygonStamped
    from rclpy.executors import SingleThreadedExecutor

    from mirror_pose_ros.io.capture import read_capture
    from mirror_pose_ros.ros import common, convert

    out = Path(out_dir or tempfile.mkdtemp(prefix='recorder_kill_'))
    path = out / 'capture.mcap'
    proc = subprocess.Popen(
        [sys.executable, '-m', 'mirror_pose_ros.ros.mcap_recorder', '--ros-args',
         '-p', f'output:={path}', '-p', f'flush_period_s:={flush_period}',
         '-p', 'topics:=["observation"]'],
        env=dict(os.environ), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('recorder_feed', context=context)
    sent = []
    try:
        pub = node.create_publisher(PolygonStamped, 'observation', common.STREAM)
        ex = SingleThreadedExecutor(context=context)
        ex.add_node(node)
        deadline = time.time() + 60
        while pub.get_subscription_count() < 1 and time.time() < deadline:
            ex.spin_once(timeout_sec=0.05)
        if pub.get_subscription_count() < 1:
            raise RuntimeError('the recorder did not subscribe within 60 s')
        rng = np.random.default_rng(0)
        people = [np.concatenate([rng.uniform(0, 1000, (25, 2)), np.full((25, 1), 0.9)], 1)
                  for _ in range(2)]
        t0 = time.time()
        for i in range(int(seconds * rate)):
            while time.time() < t0 + i / rate:
                time.sleep(0.001)
            stamp = t0 + i / rate
            pub.publish(convert.people_to_polygon(people, convert.sec_to_stamp(stamp)))
            sent.append(stamp)
        killed_at = time.time()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    try:
        cap = read_capture(path)
        got = {round(t, 3) for t in cap['stamps']}
        truncated = cap['truncated']
    except ValueError:
        got, truncated = set(), True
    old = [t for t in sent if t < killed_at - flush_period]
    return {'published': len(sent), 'read_back': len(got),
            'published_before_window': len(old),
            'read_back_before_window': sum(round(t, 3) in got for t in old),
            'file_bytes': path.stat().st_size if path.exists() else 0,
            'truncated': truncated, 'mcap': str(path)}


def main():
    from mirror_pose_ros.ros.env import apply_ros_safety
    apply_ros_safety()  # (a run of the project's own: its domain, its log folder)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=10.0)
    ap.add_argument('--rate', type=float, default=30.0)
    ap.add_argument('--flush-period', type=float, default=1.0)
    ap.add_argument('--runs', type=int, default=1)
    args = ap.parse_args()
    for _ in range(args.runs):
        r = kill_run(args.seconds, args.rate, args.flush_period)
        share = r['read_back_before_window'] / max(r['published_before_window'], 1)
        print(f"{args.rate:g} fps x {args.seconds:g} s, SIGKILL: published {r['published']}, "
              f"read back {r['read_back']}; of the {r['published_before_window']} published "
              f"> {args.flush_period:g} s before the kill: {r['read_back_before_window']} "
              f"({100 * share:.1f}%); {r['file_bytes']} bytes")
        print(json.dumps(r))


if __name__ == '__main__':
    main()
