"""``mirror-pose demo --people N``: several people before one mirror through the live nodes.

A synthetic crowd (synth/crowd.py: N people on one floor, one walking across, people
leaving the view; their detections ID-less and shuffled, as a detector gives them) is
published on ``keypoints`` at the stream's rate, as keypoint_detector would. The nodes
(recorder, fitting, calibration, ingestion from the topic) pair every person with their
reflection, fit each tracked pair and publish REP-155-style ``humans/bodies/<id>/...``
topics and ``humans/bodies/tracked``. This process watches the tracked list (one message
a frame, after every body of it) and each body's joints, then reports frames out, latency
and each body's accuracy against the person it follows.
"""

import tempfile
import time
from pathlib import Path

import numpy as np

from mirror_pose_ros.ros.env import apply_ros_safety
from mirror_pose_ros.ros.processes import start_node, stop_nodes

NODES = ('mcap_recorder', 'pose_fitting', 'mirror_calibration', 'keypoint_ingestion')


def run_crowd_demo(out_dir=None, people=3, seed=0, frames=300, rate=30.0, log=print,
                   noise=None, smooth_lag=0):
    """Stream a crowd through the nodes; returns the report dict (:func:`format_crowd`).
    ``noise``: the detections' :class:`~mirror_pose_ros.synth.scene.NoiseConfig` (default:
    the bench's, with occlusion); ``smooth_lag``: the fitting node's."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PolygonStamped, PoseArray
    from sensor_msgs.msg import JointState

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.ros import common, convert
    from mirror_pose_ros.ros.demo import _edges_from_annotation
    from mirror_pose_ros.ros.demo_probe import matched_readers, record_status
    from mirror_pose_ros.synth.crowd import make_crowd
    from mirror_pose_ros.synth.write import write_scene

    apply_ros_safety()
    out = Path(out_dir or tempfile.mkdtemp(prefix='mirror_pose_crowd_'))
    out.mkdir(parents=True, exist_ok=True)
    # (the motion as filmed at 30 fps, whatever the stream's rate: a slower stream is the
    # same clip played slower, not faster motion between frames)
    crowd = make_crowd(load_body_model(), np.random.default_rng(seed), people=people,
                       frames=frames, fps=30.0, noise=noise)
    scene = crowd.scene
    # the scene's mirror edges, for the calibration's focal (as the one-person demo does)
    edges = _edges_from_annotation(write_scene(scene, out / 'clip'), out / 'edges.json')
    log(f'demo: synthetic crowd of {people} people, {frames} frames, focal '
        f'{scene.K[0, 0]:.0f} px')
    params = {
        'mcap_recorder': {'output': str(out / 'capture.mcap')},
        'pose_fitting': {'shape': 'windows', 'smooth_lag': int(smooth_lag)},
        'mirror_calibration': {'image_width': scene.image_size[0],
                               'image_height': scene.image_size[1],
                               **({'edges_file': str(edges)} if edges else {})},
        'keypoint_ingestion': {},
    }
    procs, logs = {}, {}
    rclpy.init()
    node = rclpy.create_node('mirror_pose_crowd_demo')
    pub = node.create_publisher(PolygonStamped, 'keypoints', common.STREAM)
    tracked, bodies = {}, {}   # stamp -> (arrival, ids); id -> {stamp: (25, 3)}

    def on_tracked(msg):
        stamp = convert.stamp_to_sec(msg.header.stamp)
        tracked[stamp] = (time.time(), list(msg.name))
        for name in msg.name:
            if name not in bodies:
                bodies[name] = {}
                node.create_subscription(
                    PoseArray, f'humans/bodies/{name}/joints3d',
                    lambda m, n=name: bodies[n].__setitem__(
                        convert.stamp_to_sec(m.header.stamp),
                        np.array([(p.position.x, p.position.y, p.position.z)
                                  for p in m.poses])), common.KEPT)
    node.create_subscription(JointState, 'humans/bodies/tracked', on_tracked, common.KEPT)
    statuses = {}  # node name -> its last OK diagnostic values (demo_probe.record_status)
    node.create_subscription(DiagnosticArray, 'diagnostics',
                             lambda m: record_status(statuses, m), 50)

    def spin_until(done, timeout):
        deadline = time.time() + timeout
        while time.time() < deadline and not done():
            rclpy.spin_once(node, timeout_sec=0.01)
    stamps = []
    try:
        for name in NODES:
            logs[name] = open(out / f'{name}.log', 'w')
            procs[name] = start_node(name, params[name], logs[name])
        # Ready once ingestion's writer has matched its 3 readers (its diagnostics say so,
        # once a second): a reader on the graph may not be matched yet, and what it misses
        # is lost (the fitting node once missed a run's first 9 frames).
        spin_until(lambda: pub.get_subscription_count() >= 1 and
                   matched_readers(statuses) >= 3, 60)
        log(f'demo: streaming {frames} frames of {people} people at {rate:.0f} fps: '
            'keypoints -> ingestion -> calibration -> fitting')
        t0 = time.time() + 0.2
        for i, dets in enumerate(crowd.frames):
            spin_until(lambda i=i: time.time() >= t0 + i / rate, 1.0)
            stamp = convert.sec_to_stamp(t0 + i / rate)
            # (the seconds as a subscriber reads them back: at epoch scale a float's last
            # digits are ~0.2 us, so the sent float and the received one could round to
            # different microseconds, and the report counted 1 frame in 15 as lost)
            stamps.append(convert.stamp_to_sec(stamp))
            pub.publish(convert.people_to_polygon(dets, stamp))
        spin_until(lambda: len(tracked) >= frames, 10.0)
        spin_until(lambda: False, 1.0)
    finally:
        stop_nodes(procs, logs, NODES)
        node.destroy_node()
        rclpy.try_shutdown()
    return crowd_report(crowd, stamps, tracked, bodies, out)


def crowd_report(crowd, stamps, tracked, bodies, out):
    """Frames out (all, and from 1 s in), latency of each frame's last body, and per body:
    frames, the person it follows (most frames nearest), MPJPE and PA-MPJPE."""
    from mirror_pose_ros.eval import metrics
    from mirror_pose_ros.ros.demo_report import mcap_counts
    # (stamps compared to the microsecond: they come back through nanosecond integers)
    stamps = [round(s, 6) for s in stamps]
    index = {s: i for i, s in enumerate(stamps)}
    tracked = {round(s, 6): v for s, v in tracked.items()}
    lat = {s: 1000 * (arrival - s) for s, (arrival, _) in tracked.items()}
    start = stamps[0] + 1.0 if stamps else 0.0
    steady = [s for s in stamps if s >= start]
    r = {'frames_in': len(stamps), 'frames_out': sum(1 for s in stamps if s in tracked),
         'frames_steady': len(steady), 'frames_out_steady': sum(1 for s in steady
                                                                if s in tracked),
         'latency_p50_ms': _pct(list(lat.values()), 50),
         'latency_p99_ms': _pct(list(lat.values()), 99),
         'latency_p99_ms_steady': _pct([v for s, v in lat.items() if s >= start], 99),
         'bodies': {}, 'out': str(out),
         'tf_messages': mcap_counts(Path(out) / 'capture.mcap').get('/tf', 0)}
    for name, frames in sorted(bodies.items()):
        items = [(index[round(s, 6)], kp) for s, kp in frames.items()
                 if round(s, 6) in index and len(kp) == 25]
        items.sort(key=lambda item: item[0])
        if not items:
            continue
        t = np.array([i for i, _ in items])
        pred = np.stack([kp for _, kp in items])
        # the person it follows: nearest mid-hip in most of its frames
        dist = np.linalg.norm(crowd.kp3d[:, t, 8] - pred[None, :, 8], axis=-1)  # (P, n)
        person = int(np.bincount(dist.argmin(0)).argmax())
        gt = crowd.kp3d[person, t]
        r['bodies'][name] = {'frames': len(items), 'person': person,
                             'mpjpe_mm': float(metrics.mpjpe(pred, gt).mean()),
                             'pa_mpjpe_mm': float(metrics.pa_mpjpe(pred, gt).mean())}
    return r


def _pct(values, q):
    return float(np.percentile(values, q)) if values else None


def format_crowd(r):
    """The crowd demo's report as text."""
    def f(v, fmt='{:.1f}'):
        return 'n/a' if v is None else fmt.format(v)
    lines = [f'frames in/out: {r["frames_in"]}/{r["frames_out"]} (a frame is out when all '
             f'its bodies are)   latency p50 {f(r["latency_p50_ms"])} ms, p99 '
             f'{f(r["latency_p99_ms"])} ms',
             f'from 1 s on: {r["frames_out_steady"]}/{r["frames_steady"]} out, latency p99 '
             f'{f(r["latency_p99_ms_steady"])} ms']
    for name, b in r['bodies'].items():
        lines.append(f'  body {name}: {b["frames"]} frames, follows person {b["person"]}, '
                     f'MPJPE {b["mpjpe_mm"]:.1f} mm, PA-MPJPE {b["pa_mpjpe_mm"]:.1f} mm')
    if r['bodies']:
        lines.append(f'TF: frames {", ".join("body_" + n for n in r["bodies"])} on /tf '
                     f'({r.get("tf_messages", 0)} messages in the capture; RViz shows them)')
    lines.append(f'logs and capture: {r["out"]}')
    return '\n'.join(lines)
