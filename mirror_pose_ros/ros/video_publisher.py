"""video_publisher: a video file or an image folder played as a camera: ``image``
(sensor_msgs/Image, bgr8) at the clip's rate, or ``image/compressed`` (JPEG); reliable,
depth 1 (the newest frame; best-effort subscribers match too); with ``camera/camera_info``
when a focal length (or field of view) is given.

Like a camera it keeps its schedule: frames are stamped at t0 + i / rate, and a late tick
publishes the frame that is due now (the ones it skipped are counted), never a backlog.
"""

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
        self.frames = iter(self.clip)
        self.index = self.published = self.skipped = 0
        self.t0 = None
        self.timer = self.create_timer(1.0 / self.rate / 2, self._tick)
        self.get_logger().info(f'playing {self.p["source"]} ({self.clip.size[0]}x'
                               f'{self.clip.size[1]}, {self.clip.count} frames) at '
                               f'{self.rate:.1f} fps')

    def _tick(self):
        if self.t0 is None:
            if self.pub.get_subscription_count() < self.p['wait_for_subscribers']:
                return
            if self.get_clock().now().nanoseconds * 1e-9 < self.p['first_stamp']:
                return  # frame 0 is stamped first_stamp: it is not shown before then
            self.t0 = time.monotonic()
            self.stamp0 = self.p['first_stamp'] or self.get_clock().now().nanoseconds * 1e-9
            if self.camera is not None:
                self.info_pub.publish(convert.camera_to_msg(
                    self.camera, self.clip.size, convert.sec_to_stamp(self.stamp0),
                    self.p['frame_id']))
        due = int((time.monotonic() - self.t0) * self.rate + 1e-6)
        if due < self.index:
            return
        item = None
        while self.index <= due:  # decode up to the frame due now; skip the late ones
            item = next(self.frames, None)
            if item is None:
                if not self.p['loop']:
                    return self._finish()
                self.frames = iter(self.clip)
                item = next(self.frames, None)
            self.index += 1
            self.skipped += self.index <= due
        _, _, rgb = item
        stamp = convert.sec_to_stamp(self.stamp0 + (self.index - 1) / self.rate)
        msg = convert.rgb_to_compressed(rgb, stamp, self.p['frame_id']) \
            if self.p['compressed'] else convert.rgb_to_image(rgb, stamp, self.p['frame_id'])
        self.pub.publish(msg)
        self.published += 1

    def _finish(self):
        self.timer.cancel()
        self.get_logger().info(f'finished: {self.published} frames published, '
                               f'{self.skipped} skipped (late)')
        if self.p['exit_when_done']:
            self.context.try_shutdown()


def main(args=None):
    """Entry point: spin the node until Ctrl-C or SIGTERM."""
    common.spin_node(VideoPublisher, args)


if __name__ == '__main__':
    main()
