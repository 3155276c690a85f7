"""``mirror-pose live SOURCE``: a video, an image folder or an image topic to fitted bodies
in one process: the detector, ingestion, calibration and fitting composed (the recorder
optional), with a status line while it runs and a summary at the end.

From a file or folder the frames are handed to the detector in the process (no JPEG
encode, DDS transport or decode: ~25 ms of CPU a 1080p frame that separate nodes spend);
the image topic is still published while anyone subscribes to it. The keypoints,
observations, calibration and fits are the usual topics, so RViz, a recorder or any other
node sees what separate nodes would publish.
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rclpy.parameter import Parameter


def build_parser(prog='mirror-pose live'):
    """The live command's flags."""
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split('\n\n')[0])
    p.add_argument('source', nargs='?', help='a video file or a folder of images (or --topic)')
    p.add_argument('--topic', help='subscribe to this Image topic (and <topic>/compressed) '
                   'instead of a SOURCE')
    p.add_argument('--rate', type=float, default=0.0,
                   help='frames/s to play SOURCE at; 0: its own (default: %(default)s)')
    p.add_argument('--focal', type=float, default=0.0,
                   help='known focal length (px); 0: from the scene\'s lines in the first '
                   'frame, else assumed (default: %(default)s)')
    p.add_argument('--fov', type=float, default=0.0,
                   help='or the horizontal field of view (deg; default: %(default)s)')
    p.add_argument('--image-size', type=int, nargs=2, default=(1920, 1080),
                   metavar=('W', 'H'), help='with --topic: the images\' size (px; default: '
                   '%(default)s)')
    p.add_argument('--record', metavar='MCAP', help='also record the fits to this MCAP file')
    p.add_argument('--status-every', type=float, default=1.0, metavar='S',
                   help='a status line every S seconds; 0: none (default: %(default)s)')
    return p


def _params(**kw):
    return [Parameter(k, value=v) for k, v in kw.items()]


def _focal(opts, width):
    if opts.focal:
        return float(opts.focal)
    if opts.fov:
        from mirror_pose_ros.geometry.intrinsics import focal_from_fov
        return float(focal_from_fov(opts.fov, width))
    return 0.0


def build_nodes(opts, size, scene_image=None):
    """{name: node} of the composed pipeline (no image source yet)."""
    from mirror_pose_ros.ros.keypoint_detector import KeypointDetector
    from mirror_pose_ros.ros.keypoint_ingestion import KeypointIngestion
    from mirror_pose_ros.ros.mcap_recorder import McapRecorder
    from mirror_pose_ros.ros.mirror_calibration import MirrorCalibration
    from mirror_pose_ros.ros.pose_fitting import PoseFitting

    nodes = {}
    if opts.record:
        nodes['recorder'] = McapRecorder(parameter_overrides=_params(output=opts.record))
    nodes['fitting'] = PoseFitting()
    cal = dict(focal=_focal(opts, size[0]), image_width=int(size[0]),
               image_height=int(size[1]))
    if scene_image:
        cal['scene_image'] = str(scene_image)
    nodes['calibration'] = MirrorCalibration(parameter_overrides=_params(**cal))
    nodes['ingestion'] = KeypointIngestion()
    nodes['detector'] = KeypointDetector(parameter_overrides=_params(
        image_topic=opts.topic or ''))
    return nodes


class Status:
    """What the composed nodes did: one status line, and the summary at the end."""

    def __init__(self, nodes, source):
        self.nodes, self.source, self.t0 = nodes, source, time.monotonic()

    def line(self):
        """One line: frames in and out, drops per stage, latency p50/p99 from the stamps."""
        n, det, fit = self.nodes, self.nodes['detector'], self.nodes['fitting']
        src = self.source
        played = f'in {src.published} (late {src.skipped})' if src is not None else \
            f'in {det.mailbox.received}'
        lat = list(fit.latencies)
        p50, p99 = (np.percentile(lat, [50, 99]) if lat else (float('nan'),) * 2)
        t = max(time.monotonic() - self.t0, 1e-9)
        return (f'live {t:5.1f} s: {played}, detector out {det.stats.processed} (dropped '
                f'{det.mailbox.dropped}), fitted {fit.frames_fitted} ({fit.frames_fitted / t:.1f}'
                f' fps), latency p50 {p50:.0f} ms, p99 {p99:.0f} ms'
                + (f', ingestion dropped {n["ingestion"].dropped}'
                   if n['ingestion'].dropped else ''))

    def summary(self):
        """The end's lines: the status, the detector's stages, the recording."""
        det = self.nodes['detector'].stats.summary(self.nodes['detector'].mailbox)
        stages = ', '.join(f'{k} {det[f"{k}_ms_p50"]} / {det[f"{k}_ms_p99"]} ms'
                           for k in ('wait', 'decode', 'infer') if f'{k}_ms_p50' in det)
        out = [self.line().replace('live', 'live: done after', 1),
               f'detector stages p50 / p99: {stages}']
        if 'recorder' in self.nodes:
            out.append(f'recorded to {self.nodes["recorder"].p["output"]}')
        return out


def _first_frame(source):
    """The source's first frame, (H, W, 3) uint8 RGB."""
    from mirror_pose_ros.detect.source import FrameSource
    return next(iter(FrameSource(source)))[2]


def _scene_png(rgb, folder):
    """A frame as a PNG for the calibration's scene lines (the focal)."""
    import cv2
    path = Path(folder) / 'scene.png'
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return path


def _ready(nodes):
    """The topics matched: keypoints to ingestion, observations to calibration and
    fitting (and the recorder), before the first frame."""
    want = 3 if 'recorder' in nodes else 2
    return nodes['detector'].pub.get_subscription_count() >= 1 and \
        nodes['ingestion'].pub.get_subscription_count() >= want


def main(args=None, prog='mirror-pose live'):
    """Run until the source ends and its fits are out (a file or folder), or Ctrl-C."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor

    from mirror_pose_ros.ros import common
    from mirror_pose_ros.ros.env import apply_node_defaults

    argv = sys.argv[1:] if args is None else list(args)
    ros_args = argv[argv.index('--ros-args'):] if '--ros-args' in argv else []
    parser = build_parser(prog)
    opts = parser.parse_args([a for a in argv if a not in ros_args])
    if (opts.source is None) == (opts.topic is None):
        parser.error('give a SOURCE (video or image folder) or --topic NAME')
    size = tuple(opts.image_size)
    scene = first = None
    if opts.source:
        try:
            first = _first_frame(opts.source)
        except ValueError as exc:
            print(f'{prog}: error: {exc}', file=sys.stderr)
            return 2
        size = (first.shape[1], first.shape[0])
        if not (opts.focal or opts.fov):
            scene = _scene_png(first, tempfile.mkdtemp(prefix='mirror_pose_live_'))
    apply_node_defaults()
    rclpy.init(args=ros_args or None)
    nodes, executor, source = {}, None, None
    try:
        nodes = build_nodes(opts, size, scene)
        common.freeze_startup_heap()
        sys.setswitchinterval(2e-4)  # (one GIL for all nodes: pipeline.py says why)
        executor = MultiThreadedExecutor(num_threads=4)
        for n in nodes.values():
            executor.add_node(n)
        source = _start_source(executor, nodes, opts, first)
        status = Status(nodes, source)
        _spin(executor, nodes, source, status, opts.status_every)
        for line in status.summary():
            print(line, flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        if nodes:
            for line in Status(nodes, source).summary():
                print(line, flush=True)
    except (ValueError, OSError) as exc:  # a bad parameter, model or output file
        print(f'{prog}: error: {exc}', file=sys.stderr)
        return 2
    finally:
        for n in ([source] if source else []) + list(nodes.values())[::-1]:
            if hasattr(n, 'close'):
                n.close()
            n.destroy_node()
        rclpy.try_shutdown()
    return 0


def _start_source(executor, nodes, opts, first):
    """Once the topics are matched: the detector warmed on the first frame, then the
    file or folder played into it (None with --topic)."""
    deadline = time.monotonic() + 20
    while not _ready(nodes) and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    if first is None:
        return None
    # The detector's first call (every tile searched, ~0.2 s) on the first frame before it
    # plays, not on the stream: it then starts tracking.
    nodes['detector'].detector(first)
    from mirror_pose_ros.ros.video_publisher import VideoPublisher
    source = VideoPublisher(parameter_overrides=_params(
        source=str(opts.source), rate=float(opts.rate), compressed=True,
        exit_when_done=False))
    source.sink = nodes['detector'].offer
    executor.add_node(source)
    return source


def _spin(executor, nodes, source, status, every):
    """Until the source has played its last frame and its fits are out (a topic source:
    until Ctrl-C), with a status line every ``every`` s."""
    from mirror_pose_ros.ros.pipeline import spin_until_drained
    next_line = [time.monotonic() + (every or float('inf'))]

    def tick(now):
        if now >= next_line[0]:
            print(status.line(), file=sys.stderr, flush=True)
            next_line[0] = now + every
    spin_until_drained(executor, nodes['fitting'], lambda: source is not None and
                       source.player is not None and not source.player.is_alive(), tick)
