"""pose_fitting: fits every paired observation, warm-started from the previous frame's
solution (one beta and plane per stream); publishes SMPL parameters, 3D keypoints, markers
and diagnostics."""

import time

import numpy as np
import torch
from geometry_msgs.msg import Point, PolygonStamped, PoseArray, PoseStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, JointState
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.body.io import load_body_model
from mirror_pose_ros.fitting.fitter import MirrorFitter, load_config
from mirror_pose_ros.fitting.shape_worker import LiveShape, ShapeWorker
from mirror_pose_ros.live.session import CalibrationSchedule, StreamTiming
from mirror_pose_ros.ros import common, convert


class PoseFitting(Node):
    def __init__(self, **kwargs):
        super().__init__('pose_fitting', **kwargs)
        self.p = common.declare(self, {
            'method': ('reflect', 'formulation: reflect, paper or single',
                       common.one_of('reflect', 'paper', 'single')),
            'model': ('', 'SMPL model file; empty: the embedded model', None),
            'height': (0.0, "subject's stature in metres; 0: unknown", common.non_negative),
            'reset_gap_s': (1.0, 'a gap in stamps longer than this resets the warm start',
                            common.positive),
            'mesh_every': (30, 'publish the mesh marker every N frames (0: never)',
                           common.non_negative),
            'mesh_faces': (4000, 'faces of the published mesh marker (a uniform subset of '
                           'the model\'s; 0: all)', common.non_negative),
            'frame_id': ('camera_optical', 'frame of the outputs', None),
            'shape_windows': (True, 'estimate beta live over multi-frame windows (each new '
                              'beta rescales the scene); off: beta refined per frame '
                              'towards its running mean, which stays near the prior '
                              'mean', None),
            'shape_lock_frames': (15, 'with shape_windows: fix beta from the stream\'s '
                                  'first this many observations (one rescale, then a '
                                  'steady scale; 0: windows all stream long)',
                                  common.non_negative),
            'shape_worker': (True, 'with shape_lock_frames: the locked beta is the offline '
                             'shape pass over those observations, run in a worker process '
                             '(reproducible: the same stature whichever frames the stream '
                             'skipped); off: the last window\'s beta after that many '
                             'fitted frames', None),
            'shape_lock_delay_s': (0.3, 'shape_worker: its beta applies from the first '
                                   'observation stamped this long after the last one it '
                                   'used, or when it is done if later (the stream waits for '
                                   'it there when skip_stale is off, so a replay locks at '
                                   'the same frame)',
                                   common.non_negative),
            'calibration_delay_s': (0.2, 'a calibration update stamped t applies from the '
                                    'first observation stamped t + this (deterministic '
                                    'replays)', common.non_negative),
            'queue_depth': (30, 'observations queued while a fit runs (the middleware drops '
                            'older ones beyond this)', common.positive),
            'skip_stale': (True, 'skip an observation that is more than stale_frames frame '
                           'intervals older than the stream\'s usual lag (newer ones are '
                           'already due): after a slow fit or a stall the node resumes on '
                           'the newest frames instead of fitting the backlog late. Off for '
                           'deterministic replays: every frame is then fitted', None),
            'stale_frames': (1.5, 'how late (frame intervals) an observation is stale',
                             common.positive),
            'max_ahead_s': (5.0, 'observations stamped more than this ahead of the node\'s '
                            'clock are refused (they would block every later frame)',
                            common.positive),
            'rewind_after': (5, 'this many observations in a row stamped before the '
                             'latest start a new timeline (the stream resets) instead of '
                             'being refused', common.positive),
        })
        torch.set_num_threads(1)
        self.shape = None  # LiveShape: when the worker's beta is estimated and adopted
        self.worker = None
        if self.p['shape_windows'] and self.p['shape_lock_frames'] and \
                self.p['shape_worker'] and self.p['method'] == 'reflect':
            if self.p['shape_lock_frames'] < 2:
                raise ValueError('parameter shape_lock_frames: the shape worker needs at '
                                 'least 2')
            try:
                self.worker = ShapeWorker(self.p['model'] or None)  # loads beside us
            except (OSError, RuntimeError) as exc:
                self.get_logger().warning(f'no shape worker ({exc}): beta locks from the '
                                          'shape windows instead')
            else:
                self.shape = LiveShape(self.worker, self.p['shape_lock_frames'],
                                       self.p['shape_lock_delay_s'],
                                       wait=not self.p['skip_stale'])
        self.model = load_body_model(self.p['model'] or None)
        faces = self.model.faces.numpy()
        step = max(1, len(faces) // self.p['mesh_faces']) if self.p['mesh_faces'] else 1
        self.faces = faces[::step]  # (F, 3) vertex indices of the published mesh
        self.camera = self.size = self.normal = None
        self.fitter = None
        self.timing = StreamTiming(self.p['reset_gap_s'], self.p['stale_frames'],
                                   self.p['skip_stale'], self.p['max_ahead_s'],
                                   self.p['rewind_after'])
        self.frames = self.dropped = 0
        self.schedule = CalibrationSchedule(self.p['calibration_delay_s'])
        self.waiting = []  # observations that arrived before camera_info (at most 30)
        self.flush_timer = None  # fits them if no mirror/plane follows the camera
        self.pub = {
            'smpl': self.create_publisher(JointState, 'fit/smpl', common.STREAM),
            'joints': self.create_publisher(PoseArray, 'fit/joints3d', common.STREAM),
            'mirror_joints': self.create_publisher(PoseArray, 'fit/mirror_joints3d',
                                                   common.STREAM),
            'markers': self.create_publisher(MarkerArray, 'fit/markers', common.STREAM),
            'plane': self.create_publisher(PoseStamped, 'fit/mirror_plane', common.STREAM),
            'diag': self.create_publisher(common.DiagnosticArray, 'diagnostics', 10),
        }
        self.create_subscription(CameraInfo, 'camera_info', self.on_camera, common.LATCHED)
        self.create_subscription(PoseStamped, 'mirror/plane', self.on_plane, common.LATCHED)
        self.create_subscription(PolygonStamped, 'observation', self._receive,
                                 QoSProfile(depth=self.p['queue_depth'],
                                            reliability=ReliabilityPolicy.RELIABLE))

    def on_camera(self, msg):
        try:
            camera, size = convert.msg_to_camera(msg)
        except ValueError as exc:
            self._warn(msg.header.stamp, f'camera_info ignored: {exc}')
            return
        self._calibration_update(msg.header.stamp, self._apply_camera, camera, size)

    def on_plane(self, msg):
        try:
            normal, _ = convert.msg_to_plane(msg)
        except ValueError as exc:
            self._warn(msg.header.stamp, f'mirror/plane ignored: {exc}', dropped=False)
            return
        self._calibration_update(msg.header.stamp, self._apply_plane, normal)

    def _calibration_update(self, stamp, apply, *args):
        """Apply a calibration now (no frame fitted yet), or at a stamped frame boundary.

        An update stamped t (the observation that produced it) is applied before the first
        observation stamped t + calibration_delay_s or later, not when it happens to
        arrive: the fitted outputs then do not depend on delivery timing, and a replay of
        the recorded inputs reproduces them. Before the first fit every update applies at
        once: the mirror plane that follows the first camera_info must reach the first
        cold start (without it one started from a single frame's v0).
        """
        if self.fitter is None or self.frames == 0:
            apply(*args)
        else:
            self.schedule.add(convert.stamp_to_sec(stamp), apply.__name__, (apply, args))

    def _apply_pending(self, stamp):
        for _, (apply, args) in self.schedule.due(stamp):
            apply(*args)

    def _apply_camera(self, camera, size):
        if self.camera is None or self.size != size:
            self.camera, self.size = camera, size
            self._new_fitter()
        elif not np.allclose(camera.K, self.camera.K, rtol=1e-6):
            # A refined focal: keep the stream (a large jump restarts it).
            big = abs(camera.focal - self.camera.focal) > 0.05 * self.camera.focal
            self.camera = camera
            if big:
                self._new_fitter()
            else:
                self.fitter.set_camera(camera)

    def _apply_plane(self, normal):
        self.normal = normal
        if self.fitter is not None:  # a new prior; the warm start stays
            self.fitter.normal_prior = self.normal
            if self.waiting:
                self._flush_waiting()

    def _new_fitter(self):
        if self.camera is None:
            return
        height = self.p['height'] or None
        config = load_config()
        if not self.p['shape_windows']:
            config['shape_window'] = {'frames': 0}
        elif self.p['shape_lock_frames'] and self.shape is None:
            config['shape_window'] = {**config['shape_window'],
                                      'lock_after': self.p['shape_lock_frames']}
        self.fitter = MirrorFitter(self.model, self.camera, self.p['method'],
                                   normal_prior=self.normal, height=height, config=config)
        if self.shape is not None:
            self.shape.reset()  # a new stream (new intrinsics): its own first frames
        self.get_logger().info(f'fitter ready: focal {self.camera.focal:.0f} px, normal '
                               f'{None if self.normal is None else np.round(self.normal, 3)}')
        if self.waiting and self.normal is not None:
            self._flush_waiting()
        elif self.waiting and self.flush_timer is None:
            # Not yet: the calibration's mirror/plane comes right after its camera_info and
            # flushes them (_apply_plane); without one they are fitted 0.5 s later, or with
            # the next observation.
            self.flush_timer = self.create_timer(0.5, self._flush_waiting)

    def _flush_waiting(self):
        """Fit the observations that arrived before the camera (oldest first)."""
        if self.flush_timer is not None:
            self.destroy_timer(self.flush_timer)
            self.flush_timer = None
        waiting, self.waiting = self.waiting, []
        for msg, received in waiting:
            self.on_observation(msg, received)

    def _receive(self, msg, info):
        """Subscription callback: the message and when the middleware received it."""
        received = info.get('received_timestamp') or 0
        self.on_observation(msg, received * 1e-9 if received > 0 else None)

    def on_observation(self, msg, received=None):
        """Fit one observation; ``received``: its reception time (s, the node's clock;
        None: now)."""
        t0 = time.perf_counter()
        if received is None:
            received = self.get_clock().now().nanoseconds * 1e-9
        if self.fitter is None:
            if len(self.waiting) < 30:
                self.waiting.append((msg, received))
                self.pub['diag'].publish(common.diagnostic(
                    self, msg.header.stamp, common.OK, 'queued: no camera_info yet',
                    {'frames': self.frames, 'frames_dropped': self.dropped,
                     'queued': len(self.waiting)}))
                return None
            return self._warn(msg.header.stamp, 'no camera_info yet: frame dropped')
        if self.waiting:
            self._flush_waiting()
        try:
            obs = convert.msg_to_observation(msg, self.size)
        except ValueError as exc:
            return self._warn(msg.header.stamp, f'observation dropped: {exc}')
        stamp = obs.stamp
        verdict = self.timing.admit(stamp, received, self._now())
        if not verdict.fit and not verdict.stale:
            return self._warn(msg.header.stamp, verdict.reason)
        if verdict.reset:
            self.fitter.reset()  # track lost, or a new timeline: cold start
            if self.shape is not None:
                self.shape.reset()  # perhaps someone else: the shape is learnt again
        self.dropped += verdict.missing  # frames the queue dropped while we fitted
        self._apply_pending(stamp)
        if self.shape is not None:
            self._shape_event(msg.header.stamp, self.shape.observe(self.fitter, obs))
        if verdict.stale:
            return self._warn(msg.header.stamp, verdict.reason, throttle=1.0)
        try:
            res = self.fitter.fit_frame(obs, self.fitter.previous_state)
        except ValueError as exc:
            self.fitter.previous_state = None
            return self._warn(msg.header.stamp, f'frame not fitted: {exc}')
        self.frames += 1
        self._publish(msg.header.stamp, res)
        now = self.get_clock().now().nanoseconds * 1e-9
        shape, stature = self.fitter.shape_status()
        self.pub['diag'].publish(common.diagnostic(self, msg.header.stamp, common.OK, 'fitted', {
            'shape': shape, 'stature_m': f'{stature:.3f}',
            'residual_px_real': f'{res.reproj_px_real:.2f}',
            'residual_px_mirror': f'{res.reproj_px_mirror or 0:.2f}',
            'iterations': res.iterations, 'fit_ms': f'{res.time_ms:.1f}',
            'latency_ms': f'{1000 * (now - stamp):.1f}',
            'callback_ms': f'{1000 * (time.perf_counter() - t0):.1f}',
            'frames': self.frames, 'frames_dropped': self.dropped}))

    def _shape_event(self, stamp, event):
        if event is None:
            return
        kind, value = event
        if kind == 'submitted':
            self.get_logger().info(f'shape pass: the first {value} observations are with '
                                   'the worker')
        elif kind in ('adopted', 'late'):
            self.get_logger().info(f'beta locked: stature {value:.3f} m (shape pass)' +
                                   (' after its due frame' if kind == 'late' else ''))
        else:  # the windows' last beta instead (as with shape_worker:=false)
            locked = self.fitter.lock_windows_shape()
            self._warn(stamp, f'shape pass failed ({value}): beta ' + (
                'locked from the shape windows' if locked else 'stays the shape windows\' '
                'running estimate'), dropped=False)

    def close(self):
        if self.worker is not None:
            self.worker.close()
            self.worker = None

    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _publish(self, stamp, res):
        fid = self.p['frame_id']
        self.pub['smpl'].publish(convert.smpl_to_msg(res.real, res.mirror, stamp, fid))
        self.pub['joints'].publish(convert.points_to_pose_array(res.keypoints, stamp, fid))
        if res.mirror_keypoints is not None:
            self.pub['mirror_joints'].publish(convert.points_to_pose_array(
                res.mirror_keypoints, stamp, fid))
        if res.plane_normal is not None:
            # The stream's plane (one per stream: the mirror is static), not this frame's
            # fit, which jitters around it (0.02-0.8 deg vs <= 0.07 deg on seeds 0-3).
            normal, offset = res.extras.get('stream_plane',
                                            (res.plane_normal, res.plane_offset))
            self.pub['plane'].publish(convert.plane_to_msg(normal, offset, stamp, fid))
        markers = [self._skeleton(0, res.keypoints, (0.2, 0.8, 0.2), stamp)]
        if res.mirror_keypoints is not None:
            markers.append(self._skeleton(1, res.mirror_keypoints, (1.0, 0.55, 0.1), stamp))
        if self.p['mesh_every'] and (self.frames - 1) % self.p['mesh_every'] == 0:
            self.pub['markers'].publish(self._mesh(2, res.real, (0.2, 0.8, 0.2), stamp))
        if res.plane_normal is not None:
            markers.append(self._plane(3, res, stamp))
        self.pub['markers'].publish(MarkerArray(markers=markers))

    def _marker(self, mid, kind, colour, stamp):
        m = Marker(type=kind, id=mid, action=Marker.ADD, ns='mirror_pose')
        m.header.stamp, m.header.frame_id = stamp, self.p['frame_id']
        m.pose.orientation.w = 1.0
        m.color = ColorRGBA(r=colour[0], g=colour[1], b=colour[2], a=1.0)
        m.scale.x = m.scale.y = m.scale.z = 1.0
        return m

    def _skeleton(self, mid, kp, colour, stamp):
        m = self._marker(mid, Marker.LINE_LIST, colour, stamp)
        m.scale.x = 0.02
        m.points = [Point(x=float(kp[i][0]), y=float(kp[i][1]), z=float(kp[i][2]))
                    for a, b in kpfmt.edges('body25') for i in (a, b)]
        return m

    def _mesh(self, mid, params, colour, stamp):
        """The mesh marker, alone in a MarkerArray, serialized (bytes for publish): the
        triangles' corners go in as one array (~2 ms in all for 4000 faces, model forward
        included) instead of 12000 Point objects (~15-60 ms, and garbage that triggers
        collector pauses in the fitting thread)."""
        t = {k: torch.as_tensor(getattr(params, k), dtype=torch.float32)[None]
             for k in ('betas', 'body_pose', 'global_orient', 'transl')}
        with torch.no_grad():
            v = self.model(**t, return_vertices=True).vertices[0].numpy()
        m = self._marker(mid, Marker.TRIANGLE_LIST, colour, stamp)
        return convert.PointsSplicer(MarkerArray(markers=[m]), m).serialize(
            v[self.faces.reshape(-1)])

    def _plane(self, mid, res, stamp):
        m = self._marker(mid, Marker.CUBE, (0.6, 0.8, 1.0), stamp)
        m.color.a = 0.3
        centre = res.keypoints.mean(0)
        n = res.plane_normal
        p = centre - (centre @ n - res.plane_offset) * n
        m.pose = convert.plane_to_msg(n, 0.0, stamp).pose
        m.pose.position = Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))
        m.scale.x, m.scale.y, m.scale.z = 1.6, 2.0, 0.01
        return m

    def _warn(self, stamp, text, throttle=None, dropped=True):
        self.dropped += int(dropped)
        if throttle:
            self.get_logger().warning(text, throttle_duration_sec=throttle)
        else:
            self.get_logger().warning(text)
        self.pub['diag'].publish(common.diagnostic(self, stamp, common.WARN, text, {
            'frames': self.frames, 'frames_dropped': self.dropped}))


def main(args=None):
    common.spin_node(PoseFitting, args)


if __name__ == '__main__':
    main()
