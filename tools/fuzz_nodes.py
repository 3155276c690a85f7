"""Fuzz the three live nodes (keypoint_ingestion, mirror_calibration, pose_fitting), each a
separate process over DDS on loopback, with a seeded mix of valid, malformed and hostile
messages on their input topics; then check that every node is alive and that a valid
stream is still fitted end to end.

    python -m mirror_pose_ros.ros.env -- .venv/bin/python tools/fuzz_nodes.py \
        --count 10000 --seed 0 [--rate 400] [--after 30]

Prints the messages sent per kind, the nodes' exit codes (None: alive), and the valid
stream's frames in/out after the fuzz; the last line is the same as JSON.
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

NODES = ('keypoint_ingestion', 'mirror_calibration', 'pose_fitting')
SIZE = (1920, 1080)


def _kinds(rng, scene):
    """Message kinds: name -> (topic, builder(stamp) -> message)."""
    from geometry_msgs.msg import Point32, Polygon, PolygonStamped
    from mirror_pose_ros.ros import convert
    from mirror_pose_ros.types import Camera

    def pair(i=None):
        i = int(rng.integers(scene.frames)) if i is None else i
        return [scene.kp2d[i].copy(), scene.mirror_kp2d[i].copy()]

    def poly(people, stamp):
        return convert.people_to_polygon(people, stamp)

    def raw(points, stamp):
        msg = PolygonStamped(polygon=Polygon(points=[Point32(x=float(x), y=float(y), z=float(z))
                                                     for x, y, z in points]))
        msg.header.stamp = stamp
        return msg

    def edit(fn):
        def build(stamp):
            people = pair()
            fn(people)
            return poly(people, stamp)
        return build

    def camera(change=None):
        def build(stamp):
            msg = convert.camera_to_msg(Camera(scene.K), SIZE, stamp)
            if change:
                change(msg)
            return msg
        return build

    def plane(q=None, pos=None):
        def build(stamp):
            msg = convert.plane_to_msg(scene.plane_normal, 0.0, stamp)
            if q is not None:
                o = msg.pose.orientation
                o.x, o.y, o.z, o.w = (float(v) for v in q)
            if pos is not None:
                msg.pose.position.x = float(pos)
            return msg
        return build

    def setk(i, v):
        return lambda m: m.k.__setitem__(i, v)

    big = 1e30
    kinds = {
        'valid': (None, lambda s: poly(pair(), s)),
        'nan': (None, edit(lambda p: p[0].__setitem__((3, 0), np.nan))),
        'inf': (None, edit(lambda p: p[1].__setitem__((2, 1), np.inf))),
        'huge': (None, edit(lambda p: p[0].__setitem__((4, 0), big))),
        'conf>1': (None, edit(lambda p: p[0].__setitem__((5, 2), 7.0))),
        'conf<0': (None, edit(lambda p: p[1].__setitem__((5, 2), -1.0))),
        'one person': (None, lambda s: poly(pair()[:1], s)),
        'three people': (None, lambda s: poly(pair() + pair()[:1], s)),
        'empty': (None, lambda s: raw([], s)),
        'odd count': (None, lambda s: raw(rng.uniform(0, 1000, (int(rng.integers(1, 80)), 3)),
                                          s)),
        'random points': (None, lambda s: raw(np.column_stack([
            rng.uniform(-5e3, 5e3, (50, 2)), rng.uniform(-1, 2, 50)]), s)),
        'all zero': (None, lambda s: poly([np.zeros((25, 3))] * 2, s)),
        '400 people': ('keypoints', lambda s: poly(pair() * 200, s)),
        'camera valid': ('camera_info', camera()),
        'camera focal inf': ('camera_info', camera(setk(0, np.inf))),
        'camera focal 1e30': ('camera_info', camera(lambda m: (setk(0, big)(m),
                                                               setk(4, big)(m)))),
        'camera K zero': ('camera_info', camera(lambda m: setattr(m, 'k', [0.0] * 9))),
        'camera pp nan': ('camera_info', camera(setk(2, np.nan))),
        'camera pp 0': ('camera_info', camera(lambda m: (setk(2, 0.0)(m), setk(5, 0.0)(m)))),
        'camera size 0': ('camera_info', camera(lambda m: (setattr(m, 'width', 0),
                                                           setattr(m, 'height', 0)))),
        'camera wrong length': ('camera_info', camera(lambda m: setattr(
            m, 'd', list(rng.uniform(-1, 1, 9))))),
        'plane valid': ('mirror/plane', plane()),
        'plane nan': ('mirror/plane', plane(q=(np.nan, 0, 0, 1))),
        'plane zero': ('mirror/plane', plane(q=(0, 0, 0, 0))),
        'plane unnormalised': ('mirror/plane', plane(q=(3, 1, 0, 2))),
        'plane position inf': ('mirror/plane', plane(pos=np.inf)),
        'valid observation': ('observation', lambda s: poly(pair(), s)),
    }
    return kinds


STAMPS = ('now', 'now', 'now', 'future', 'far future', 'past', 'zero', 'repeat', '1 ms')


def fuzz(count=10000, seed=0, rate=400.0, after=30, after_rate=5.0, log=print):
    import rclpy
    from geometry_msgs.msg import PolygonStamped, PoseArray, PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import CameraInfo

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.types import Camera
    from mirror_pose_ros.ros import common, convert
    from mirror_pose_ros.ros.processes import start_node, stop_nodes
    from mirror_pose_ros.synth.scene import make_scene

    rng = np.random.default_rng(seed)
    scene = make_scene(load_body_model(), np.random.default_rng(seed + 1), frames=60)
    kinds = _kinds(rng, scene)
    names = list(kinds)
    logdir = Path(tempfile.mkdtemp(prefix='fuzz_nodes_'))
    logs = {n: open(logdir / f'{n}.log', 'w') for n in NODES}
    procs = {n: start_node(n, log=logs[n]) for n in NODES}
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('fuzzer', context=context)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)
    sent = {n: 0 for n in names}
    out = {}
    try:
        pubs = {
            'keypoints': node.create_publisher(PolygonStamped, 'keypoints', common.STREAM),
            'observation': node.create_publisher(PolygonStamped, 'observation', common.STREAM),
            'camera_info': node.create_publisher(CameraInfo, 'camera_info', common.LATCHED),
            'mirror/plane': node.create_publisher(PoseStamped, 'mirror/plane', common.LATCHED),
        }
        node.create_subscription(PoseArray, 'fit/joints3d', lambda m: out.__setitem__(
            round(convert.stamp_to_sec(m.header.stamp), 3), 1), common.STREAM)
        deadline = time.time() + 90
        while time.time() < deadline and not (
                pubs['keypoints'].get_subscription_count() >= 1 and
                pubs['observation'].get_subscription_count() >= 2 and
                node.count_publishers('fit/joints3d') >= 1):
            ex.spin_once(timeout_sec=0.1)
        time.sleep(1.0)
        last = time.time()
        t0 = time.time()
        for i in range(count):
            while time.time() < t0 + i / rate:
                ex.spin_once(timeout_sec=0.0005)
            name = names[int(rng.integers(len(names)))]
            topic, build = kinds[name]
            if topic is None:
                topic = 'keypoints' if rng.random() < 0.5 else 'observation'
            how = STAMPS[int(rng.integers(len(STAMPS)))]
            now = time.time()
            t = {'now': now, 'future': now + rng.uniform(0, 4), 'far future': now + 1e6,
                 'past': now - rng.uniform(1, 1e6), 'zero': 0.0, 'repeat': last,
                 '1 ms': last + 0.001}[how]
            last = t
            pubs[topic].publish(build(convert.sec_to_stamp(t)))
            sent[name] += 1
        fuzz_s = time.time() - t0
        alive_after_fuzz = {n: p.poll() for n, p in procs.items()}
        # A valid stream: stamped after anything the fuzz may have had accepted (up to
        # max_ahead_s = 5 s ahead), after a gap that resets the stream.
        pubs['camera_info'].publish(convert.camera_to_msg(
            Camera(scene.K), SIZE, convert.sec_to_stamp(time.time())))
        pause = time.time() + 6.0
        while time.time() < pause:
            ex.spin_once(timeout_sec=0.05)
        out.clear()
        stamps = []
        t0 = time.time()
        for i in range(after):
            while time.time() < t0 + i / after_rate:
                ex.spin_once(timeout_sec=0.005)
            t = time.time()
            stamps.append(round(t, 3))
            pubs['keypoints'].publish(convert.people_to_polygon(
                [scene.kp2d[i % scene.frames], scene.mirror_kp2d[i % scene.frames]],
                convert.sec_to_stamp(t)))
        settle = time.time() + 5.0
        while time.time() < settle and sum(s in out for s in stamps) < after:
            ex.spin_once(timeout_sec=0.05)
        alive = {n: p.poll() for n, p in procs.items()}
    finally:
        stop_nodes(procs, logs)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return {'logs': str(logdir), 'count': count, 'seed': seed, 'fuzz_s': round(fuzz_s, 1),
            'sent': sent, 'exit_codes_after_fuzz': alive_after_fuzz, 'exit_codes_end': alive,
            'valid_in': after, 'valid_out': sum(s in out for s in stamps)}


def main():
    from mirror_pose_ros.ros.env import apply_ros_safety
    apply_ros_safety()  # (a run of the project's own: its domain, its log folder)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--count', type=int, default=10000)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--rate', type=float, default=400.0, help='fuzz messages per second')
    ap.add_argument('--after', type=int, default=30, help='valid frames after the fuzz')
    ap.add_argument('--after-rate', type=float, default=5.0)
    args = ap.parse_args()
    r = fuzz(args.count, args.seed, args.rate, args.after, args.after_rate)
    print(f"sent {r['count']} messages in {r['fuzz_s']} s: " +
          ', '.join(f'{k} {v}' for k, v in r['sent'].items()))
    print(f"nodes after the fuzz (exit code, None = alive): {r['exit_codes_after_fuzz']}; "
          f"at the end: {r['exit_codes_end']}")
    print(f"valid stream after the fuzz: {r['valid_out']}/{r['valid_in']} fitted")
    print(json.dumps(r))


if __name__ == '__main__':
    main()
