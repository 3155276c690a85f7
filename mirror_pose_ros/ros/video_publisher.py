"""video_publisher: a video file or an image folder played as a camera: ``image``
(sensor_msgs/Image, bgr8) at the clip's rate, or ``image/compressed`` (JPEG); reliable,
depth 1 (the newest frame; best-effort subscribers match too); with ``camera/camera_info``
when a focal length (or field of view) is given.

Like a camera it keeps its schedule: frame i is stamped t0 + i / rate and published at
that time. A thread of its own decodes (and encodes) each frame ahead of its time, so the
message leaves when its stamp says, not a decode and an encode later (which added 20-35 ms
at 1080p); a frame that could not be made ready before the next one is due is skipped and
counted, never a backlog.
"""

import threading
import time

from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from mirror_pose_ros.detect.source import FrameSource
from mirror_pose_ros.ros import common, convert
from mirror_pose_ros.ros.keypoint_detector import RELIABLE_NEWEST


class VideoPublisher(Node):
    """Plays a clip as an image topic."""

    def __init__(self, **kwargs):
        super().__init__('video_publisher', **kwargs)
        self.p = common.declare(self, {
            'source': ('', 'video file or folder of images', None),
            'rate': (0.0, 'frames per second; 0: the clip\'s own', common.non_negative),
            'loop': (False, 'start again at the end', None),
            'compressed': (False, 'publish JPEG on image/compressed instead of image', None),
            'focal': (0.0, 'known focal length (px): publish camera/camera_info',
                      common.non_negative),
            'fov': (0.0, 'or the horizontal field of view (deg)', common.non_negative),
            'frame_id': ('camera_optical', 'frame of the images', None),
            'wait_for_subscribers': (0, 'start once the image topic has this many '
                                     'subscribers', common.non_negative),
            'first_stamp': (0.0, 'stamp of the first frame (s since the epoch; 0: the clock '
                            'when playing starts): frame i is stamped first_stamp + i / rate, '
                            'and playing waits for that time',
                            common.non_negative),
            'exit_when_done': (True, 'stop the node after the last frame', None),
        })
        if not self.p['source']:
            raise ValueError('video_publisher: set the source parameter (a video or folder)')
        self.clip = FrameSource(self.p['source'])
        self.rate = self.p['rate'] or self.clip.fps
        if self.p['compressed']:
            self.pub = self.create_publisher(CompressedImage, 'image/compressed',
                                             RELIABLE_NEWEST)
        else:  # reliable, depth 1: matches best-effort subscribers too
            self.pub = self.create_publisher(Image, 'image', RELIABLE_NEWEST)
        self.camera = None
        focal = self.p['focal']
        if not focal and self.p['fov']:
            from mirror_pose_ros.geometry.intrinsics import focal_from_fov
            focal = focal_from_fov(self.p['fov'], self.clip.size[0])
        if focal:
            from mirror_pose_ros.types import Camera
            self.camera = Camera.from_focal(focal, self.clip.size, 'given')
            self.info_pub = self.create_publisher(CameraInfo, 'camera/camera_info',
                                                  common.LATCHED)
        self.index = self.published = self.skipped = 0
        self.t0 = None
        self.stop = threading.Event()
        self.player = None
        # sink(rgb, stamp, frame_id): frames handed over in this process (mirror-pose live);
        # the topic is then published only while someone subscribes to it
        self.sink = None
        self.timer = self.create_timer(0.01, self._start)
        self.get_logger().info(f'playing {self.p["source"]} ({self.clip.size[0]}x'
                               f'{self.clip.size[1]}, {self.clip.count} frames) at '
                               f'{self.rate:.1f} fps')

    def _start(self):
        """Start playing once the subscribers (and the first stamp's time) are there."""
        if self.pub.get_subscription_count() < self.p['wait_for_subscribers']:
            return
        if self.get_clock().now().nanoseconds * 1e-9 < self.p['first_stamp']:
            return  # frame 0 is stamped first_stamp: it is not shown before then
        self.timer.cancel()
        now = self.get_clock().now().nanoseconds * 1e-9
        self.stamp0 = self.p['first_stamp'] or now
        # (frame i is shown at stamp0 + i / rate: started after first_stamp, the frames
        # whose time has passed are late and skipped, as a camera's would be; their stamps
        # never lag the clock)
        self.t0 = time.monotonic() - (now - self.stamp0)
        if self.camera is not None:
            self.info_pub.publish(convert.camera_to_msg(
                self.camera, self.clip.size, convert.sec_to_stamp(self.stamp0),
                self.p['frame_id']))
        self.player = threading.Thread(target=self._play, daemon=True)
        self.player.start()

    def _play(self):
        """Frame i: decoded and encoded ahead, published at t0 + i / rate; skipped when it
        is ready only after frame i + 1 is due (a slow decode catches up, never queues)."""
        period = 1.0 / self.rate
        while not self.stop.is_set():
            for _, _, rgb in self.clip:
                i = self.index
                self.index += 1
                due = self.t0 + i * period
                if time.monotonic() > due + period:
                    self.skipped += 1
                    continue
                stamp = convert.sec_to_stamp(self.stamp0 + i * period)
                msg = None
                if self.sink is None or self.pub.get_subscription_count():
                    msg = convert.rgb_to_compressed(rgb, stamp, self.p['frame_id']) \
                        if self.p['compressed'] else convert.rgb_to_image(rgb, stamp,
                                                                          self.p['frame_id'])
                if self.stop.wait(max(due - time.monotonic(), 0.0)):
                    return
                if self.sink is not None:
                    self.sink(rgb, stamp, self.p['frame_id'])
                if msg is not None:
                    self.pub.publish(msg)
                self.published += 1
            if not self.p['loop']:
                break
        self._finish()

    def _finish(self):
        self.get_logger().info(f'finished: {self.published} frames published, '
                               f'{self.skipped} skipped (late)')
        if self.p['exit_when_done']:
            self.context.try_shutdown()

    def close(self):
        """Stop playing."""
        self.stop.set()
        if self.player is not None:
            self.player.join(timeout=5)


def main(args=None):
    """Entry point: spin the node until Ctrl-C or SIGTERM."""
    common.spin_node(VideoPublisher, args)


if __name__ == '__main__':
    main()
