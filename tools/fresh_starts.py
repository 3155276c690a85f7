"""Fresh starts of the live pipeline: ingestion (a synthetic clip at 30 fps), calibration
and fitting as separate processes, started anew each run, with the default parameters
(no mirror edges: camera_info and mirror/plane arrive at different times) or a known focal.
Counts crashed fitting nodes (exit code or a traceback in its log) and frames out.

    python -m mirror_pose_ros.ros.env -- .venv/bin/python tools/fresh_starts.py \
        --runs 20 [--focal 1445] [--frames 60]
"""

import argparse
import json
import tempfile
import time
from pathlib import Path


def one_start(annots, out, focal=None, frames=60, rate=30.0):
    import rclpy
    from geometry_msgs.msg import PoseArray
    from rclpy.executors import SingleThreadedExecutor

    from mirror_pose_ros.ros import common
    from mirror_pose_ros.ros.processes import start_node, stop_nodes

    calib = {'focal': focal} if focal else {}
    specs = [('pose_fitting', {}), ('mirror_calibration', calib),
             ('keypoint_ingestion', {'source': 'folder', 'folder': str(annots), 'rate': rate,
                                     'wait_for_subscribers': 2})]
    logs = {n: open(out / f'{n}.log', 'w') for n, _ in specs}
    procs = {n: start_node(n, p, logs[n]) for n, p in specs}
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('fresh_start_probe', context=context)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)
    got = []
    node.create_subscription(PoseArray, 'fit/joints3d', got.append, common.STREAM)
    try:
        deadline = time.time() + 60 + frames / rate
        last = time.time()
        while time.time() < deadline and len(got) < frames:
            n = len(got)
            ex.spin_once(timeout_sec=0.05)
            last = time.time() if len(got) > n else last
            if got and time.time() - last > 5:
                break
            if procs['pose_fitting'].poll() is not None:
                break
        code = procs['pose_fitting'].poll()
    finally:
        stop_nodes(procs, logs)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    text = (out / 'pose_fitting.log').read_text()
    return {'frames_out': len(got), 'exit_code': code, 'traceback': 'Traceback' in text}


def main():
    from mirror_pose_ros.ros.env import apply_ros_safety
    apply_ros_safety()  # (a run of the project's own: its domain, its log folder)
    import numpy as np

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.synth.scene import make_scene
    from mirror_pose_ros.synth.write import write_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=20)
    ap.add_argument('--focal', type=float, default=None)
    ap.add_argument('--frames', type=int, default=60)
    ap.add_argument('--seed', type=int, default=0)
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix='fresh_starts_'))
    scene = make_scene(load_body_model(), np.random.default_rng(args.seed), frames=args.frames)
    annots = write_scene(scene, root / 'clip')
    rows = []
    for i in range(args.runs):
        out = root / f'run{i:02d}'
        out.mkdir()
        r = one_start(annots, out, args.focal, args.frames)
        rows.append(r)
        print(f"run {i + 1}/{args.runs}: {r['frames_out']}/{args.frames} frames out, "
              f"fitting exit {r['exit_code']}, traceback {r['traceback']}", flush=True)
    crashed = sum(r['traceback'] or r['exit_code'] not in (None, 0) for r in rows)
    outs = [r['frames_out'] for r in rows]
    print(f"{args.runs} fresh starts ({'focal ' + str(args.focal) if args.focal else 'defaults'}"
          f"): {crashed} crashed; frames out min/median/max {min(outs)}/"
          f"{int(np.median(outs))}/{max(outs)} of {args.frames}; logs in {root}")
    print(json.dumps({'runs': args.runs, 'crashed': crashed, 'frames_out': outs}))


if __name__ == '__main__':
    main()
