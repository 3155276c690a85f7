"""keypoint_detector: camera images -> every person's BODY_25 keypoints on ``keypoints``.

Subscribes ``image`` (sensor_msgs/Image) and ``image/compressed`` (CompressedImage) with
sensor-data QoS (best effort, depth 1). The newest frame only: a frame that arrives while
the detector is busy replaces the waiting one (detect/live.py: the backlog never grows),
and the dropped ones are counted. Detection runs on its own thread; each result is
published with its image's stamp, so ingestion, calibration and fitting run unchanged.
Diagnostics once a second: frames in/out, dropped, fps, detector ms (decode and detection)
and p50/p99 of the latency from each image's stamp to its keypoints' publication (transport
and the mailbox wait included: ``wait_ms`` is the latter alone), ``decode_ms`` and
``infer_ms`` (the detector alone; ``detect_ms`` is both).
"""

import threading
import time
from dataclasses import dataclass

import numpy as np

from geometry_msgs.msg import PolygonStamped
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Header

from mirror_pose_ros.detect.live import DetectorStats, Mailbox
from mirror_pose_ros.ros import common, convert

SENSOR = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                    reliability=ReliabilityPolicy.BEST_EFFORT)
# The newest frame, delivered whole: a raw 1080p frame is ~6 MB, which best-effort loses
# more often than not once it is split into UDP fragments (9 of 30 arrived, measured).
RELIABLE_NEWEST = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE)


@dataclass
class Decoded:
    """A frame handed over in the process: its header and RGB pixels."""

    header: Header
    rgb: np.ndarray


class KeypointDetector(Node):
    """Images to keypoints, newest frame first."""

    def __init__(self, detector=None, **kwargs):
        super().__init__('keypoint_detector', **kwargs)
        self.p = common.declare(self, {
            'backend': ('blazepose', 'blazepose (shipped weights) or onnx',
                        common.one_of('blazepose', 'onnx')),
            'onnx_model': ('', 'ONNX pose model file for backend onnx', None),
            'max_people': (2, 'people tracked (the person and the reflection: 2)',
                           common.positive),
            'threads': (2, 'detector runtime threads', common.positive),
            'image_topic': ('image', 'Image topic (CompressedImage on <topic>/compressed)',
                            None),
            'frame_id': ('', 'frame of the keypoints; empty: the image\'s', None),
            'reliable': (False, 'subscribe reliable (depth 1): raw images arrive whole; '
                         'only reliable publishers match (video_publisher is one). false: '
                         'best effort, as camera drivers publish', None),
        })
        if detector is None:
            from mirror_pose_ros.detect import make_detector
            detector = make_detector(self.p['backend'], self.p['onnx_model'] or None,
                                     self.p['max_people'], self.p['threads'])
        self.detector = detector
        self.mailbox, self.stats = Mailbox(), DetectorStats()
        self.errors = 0
        self.pub = self.create_publisher(PolygonStamped, 'keypoints', common.STREAM)
        self.diag = self.create_publisher(common.DiagnosticArray, 'diagnostics', 10)
        topic = self.p['image_topic']
        qos = RELIABLE_NEWEST if self.p['reliable'] else SENSOR
        if topic:  # (empty: frames are handed over in the process, :meth:`offer`)
            self.create_subscription(Image, topic, self._receive, qos)
            self.create_subscription(CompressedImage, topic + '/compressed', self._receive,
                                     qos)
        self.create_timer(1.0, self._report)
        self.worker = threading.Thread(target=self._loop, daemon=True)
        self.worker.start()
        where = self.resolve_topic_name(topic) if topic else 'frames handed over'
        self.get_logger().info(f'detecting people on {where} with '
                               f'{getattr(detector, "name", "a detector")}')

    def _receive(self, msg):
        self.mailbox.put((msg, time.monotonic()))

    def offer(self, rgb, stamp, frame_id):
        """A decoded frame (H, W, 3) uint8 RGB from this process (``mirror-pose live``): no
        encode, transport or decode; the newest-frame rule as for messages."""
        self.mailbox.put((Decoded(Header(stamp=stamp, frame_id=frame_id), rgb),
                          time.monotonic()))

    def _loop(self):
        while not self.mailbox.closed:
            item = self.mailbox.take(timeout=0.2)
            if item is not None:
                self.process(*item)

    def process(self, msg, received):
        """Detect one image and publish its keypoints (or a WARN why not)."""
        t0 = time.perf_counter()
        try:
            rgb = msg.rgb if isinstance(msg, Decoded) else convert.image_to_rgb(msg)
            t1 = time.perf_counter()
            people = self.detector(rgb)
        except (ValueError, RuntimeError) as exc:
            self.errors += 1
            self.get_logger().warning(f'image skipped: {exc}')
            self.diag.publish(common.diagnostic(self, msg.header.stamp, common.WARN,
                                                f'image skipped: {exc}',
                                                {'errors': self.errors}))
            return
        t2 = time.perf_counter()
        people = sorted(people, key=lambda p: p.track_id if p.track_id is not None else 0)
        self.pub.publish(convert.people_to_polygon(
            [p.body25 for p in people], msg.header.stamp,
            self.p['frame_id'] or msg.header.frame_id or 'camera_optical'))
        # latency from the image's stamp (the ROS clock: its transport and wait included);
        # wait: in the mailbox, from receipt to the start of its decode
        waited = (time.monotonic() - received) - (time.perf_counter() - t0)
        self.stats.add((t2 - t0) * 1e3,
                       (time.time() - convert.stamp_to_sec(msg.header.stamp)) * 1e3,
                       {'wait': waited * 1e3, 'decode': (t1 - t0) * 1e3,
                        'infer': (t2 - t1) * 1e3})

    def _report(self):
        values = self.stats.summary(self.mailbox)
        values['errors'] = self.errors
        values['subscribers'] = self.pub.get_subscription_count()  # matched on keypoints
        self.diag.publish(common.diagnostic(self, self.get_clock().now().to_msg(), common.OK,
                                            'detecting', values))

    def close(self):
        """Stop the detection thread."""
        self.mailbox.close()
        self.worker.join(timeout=5)
        self.get_logger().info(f'closed: {self.stats.summary(self.mailbox)}')


def main(args=None):
    """Entry point: spin the node until Ctrl-C or SIGTERM."""
    common.spin_node(KeypointDetector, args)


if __name__ == '__main__':
    main()
