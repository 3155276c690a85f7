"""mirror_calibration: accumulates person/reflection correspondences of a static camera and
mirror; publishes ``camera_info`` and ``mirror/plane`` (latched), again when they change."""

import numpy as np
from geometry_msgs.msg import PolygonStamped, PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.geometry import intrinsics as intr
from mirror_pose_ros.geometry.calibration import read_edges_file
from mirror_pose_ros.geometry.vanishing import estimate_vanishing_point, \
    IncrementalVanishingPoint, mirror_correspondences
from mirror_pose_ros.ros import common, convert
from mirror_pose_ros.types import Camera
from mirror_pose_ros.validation import check_camera, InputError, Repairs


class MirrorCalibration(Node):
    """Camera intrinsics and the mirror normal from the observations (and mirror edges)."""
    def __init__(self, **kwargs):
        super().__init__('mirror_calibration', **kwargs)
        self.p = common.declare(self, {
            'image_width': (1920, 'image width (px)', common.positive),
            'image_height': (1080, 'image height (px)', common.positive),
            'focal': (0.0, 'known focal length (px); 0: from edges_file, else assumed',
                      common.non_negative),
            'edges_file': ('', 'YAML/JSON mirror-edge segments (see mirror-pose calibrate)',
                           None),
            'scene_image': ('', 'an image of the scene (a frame of the camera): its floor '
                            'seams and wall edges give v1 (and the focal) once v0 is known',
                            None),
            'assumed_focal_factor': (1.2, 'focal = this x image width when nothing gives it',
                                     common.positive),
            'update_every': (10, 'frames between v0 re-estimates', common.positive),
            'frame_id': ('camera_optical', 'frame of camera_info and mirror/plane', None),
        })
        self.size = (self.p['image_width'], self.p['image_height'])
        self.cam_pub = self.create_publisher(CameraInfo, 'camera_info', common.LATCHED)
        self.plane_pub = self.create_publisher(PoseStamped, 'mirror/plane', common.LATCHED)
        self.diag = self.create_publisher(common.DiagnosticArray, 'diagnostics', 10)
        self.vp = IncrementalVanishingPoint(every=self.p['update_every'],
                                            centre=(self.size[0] / 2, self.size[1] / 2))
        self.v1 = None
        if self.p['edges_file']:
            edges = read_edges_file(self.p['edges_file'])
            if len(edges['parallel']) >= 2:
                self.v1 = estimate_vanishing_point(edges['parallel'][:, 0],
                                                   edges['parallel'][:, 1]).v
        self.lines_tried = False
        self.camera, self.focal_source = self._initial_camera()
        self.frames = self.ignored = 0
        self.repairs = Repairs()  # confidences clamped into [0, 1] (validation.py)
        if self.v1 is None or self.p['focal'] > 0:
            # With mirror edges the focal comes with the first v0: publish nothing sooner.
            # (With a scene image the assumed focal goes out now and the lines' one with
            # the first v0: holding the stream until then left a backlog the fitting never
            # drained in the pixel demo, latency p50 0.64 s instead of 0.03 s.)
            self.cam_pub.publish(convert.camera_to_msg(self.camera, self.size, self._now(),
                                                       self.p['frame_id']))
        self.create_subscription(PolygonStamped, 'observation', self.on_observation,
                                 common.STREAM)

    def _now(self):
        return self.get_clock().now().to_msg()

    def _initial_camera(self):
        if self.p['focal'] > 0:
            return Camera.from_focal(self.p['focal'], self.size, 'given'), 'given'
        f = self.p['assumed_focal_factor'] * self.size[0]
        if self.v1 is None:
            self.get_logger().warning(f'focal length unknown and no mirror edges: assuming '
                                      f'{f:.0f} px')
        return Camera.from_focal(f, self.size, 'default'), 'default'

    def on_observation(self, msg):
        """Accumulate one observation's correspondences; publish the calibration when it
        changes."""
        try:
            pairs = [e for e in convert.msg_to_entries(msg, self.size, self.repairs)
                     if e.kind == 'pair']
        except ValueError as exc:
            return self._warn(msg.header.stamp, f'observation ignored: {exc}')
        if not pairs:
            return self._warn(msg.header.stamp,
                              'observation ignored: no person/reflection pair in it')
        self.frames += 1
        # every pair's correspondences: all of them meet at v0 (more people, a better
        # mirror); (P, 25, 3) each
        real, mirror = np.stack([e.real for e in pairs]), np.stack([e.mirror for e in pairs])
        a, b, w = mirror_correspondences(real, mirror, kpfmt.FLIP['body25'])
        if not self.vp.add(a, b, w):
            return
        v0 = self.vp.estimate.v
        centre = (self.size[0] / 2, self.size[1] / 2)
        if self.v1 is None and self.p['scene_image'] and not self.lines_tried:
            self._scene_lines(v0, list(real) + list(mirror))
        if self.v1 is not None and self.p['focal'] <= 0:
            try:
                f = intr.focal_from_orthogonal_vps(v0, self.v1, centre)
                check_camera(intr.intrinsics_from_focal(f, centre), self.size, 'focal')
                if self.focal_source != 'edges' or abs(f - self.camera.focal) > \
                        0.005 * self.camera.focal:  # republish on material changes only
                    self.camera, self.focal_source = Camera.from_focal(f, self.size, 'edges'), \
                        'edges'
                    self.cam_pub.publish(convert.camera_to_msg(
                        self.camera, self.size, msg.header.stamp, self.p['frame_id']))
            except (intr.DegenerateGeometry, InputError) as exc:
                self._warn(msg.header.stamp, f'focal not updated: {exc}')
        normal = intr.normal_from_vp(v0, self.camera.K)
        # The offset is not observable here (scale); the fitter estimates it. 0 = unknown.
        self.plane_pub.publish(convert.plane_to_msg(normal, 0.0, msg.header.stamp,
                                                    self.p['frame_id']))
        self.diag.publish(common.diagnostic(self, msg.header.stamp, common.OK, 'calibrated', {
            'frames': self.frames, 'inliers': self.vp.estimate.count,
            'v0_sigma_deg': f'{self.vp.estimate.sigma_deg:.3f}',
            'focal_px': f'{self.camera.focal:.1f}', 'focal_source': self.focal_source,
            'normal': np.round(normal, 4).tolist(), **common.repair_values(self.repairs)}))

    def _scene_lines(self, v0, people):
        """v1 from the scene image's lines (geometry/lines.py), the people masked out; once."""
        import cv2

        from mirror_pose_ros.geometry.lines import scene_edges
        self.lines_tried = True
        bgr = cv2.imread(self.p['scene_image'])
        if bgr is None:
            self.get_logger().warning(f'{self.p["scene_image"]}: not a readable image')
            return
        _, info = scene_edges(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), v0, people)
        self.get_logger().info(f'scene lines: {info}')
        if info['v1'] is not None:
            self.v1 = np.asarray(info['v1'])

    def _warn(self, stamp, text):
        self.ignored += 1
        self.get_logger().warning(text, throttle_duration_sec=1.0)
        self.diag.publish(common.diagnostic(self, stamp, common.WARN, text, {
            'frames': self.frames, 'ignored': self.ignored}))


def main(args=None):
    """Entry point: spin the node until Ctrl-C or SIGTERM."""
    common.spin_node(MirrorCalibration, args)


if __name__ == '__main__':
    main()
