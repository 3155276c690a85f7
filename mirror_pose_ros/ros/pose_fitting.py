"""pose_fitting: fits every paired observation, warm-started from the previous frame's
solution (one beta and plane per stream); publishes SMPL parameters, 3D keypoints, markers
and diagnostics. Thin: the stream's state and decisions are the ROS-free
:class:`~mirror_pose_ros.live.session.LiveSession`."""

import time
from collections import deque

import torch
from geometry_msgs.msg import PolygonStamped, PoseArray, PoseStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, JointState
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from mirror_pose_ros.body import frames
from mirror_pose_ros.body.io import load_body_model
from mirror_pose_ros.live.session import LiveSession, SessionParams, SHAPE_POLICIES
from mirror_pose_ros.ros import common, convert, markers
from mirror_pose_ros.validation import Repairs

PARAMS = {
    'method': ('reflect', 'formulation: reflect, paper or single',
               common.one_of('reflect', 'paper', 'single')),
    'model': ('', 'SMPL model file; empty: the embedded model', None),
    'height': (0.0, "subject's stature in metres; 0: unknown", common.non_negative),
    'reset_gap_s': (1.0, 'a gap in stamps longer than this resets the warm start',
                    common.positive),
    'mesh_every': (30, 'publish the mesh marker every N frames (0: never)',
                   common.non_negative),
    'mesh_faces': (4000, 'faces of the published mesh marker (a uniform subset of the '
                   'model\'s; 0: all)', common.non_negative),
    'frame_id': ('camera_optical', 'frame of the outputs', None),
    'shape': ('worker', 'the stream\'s beta: ' + '; '.join(
        f'{k}: {v}' for k, v in SHAPE_POLICIES.items()), common.one_of(*SHAPE_POLICIES)),
    'shape_frames': (15, 'observations the shape pass (worker) or the lock (windows) '
                     'takes', common.positive),
    'shape_delay_s': (0.3, 'worker: its beta applies from the first observation stamped '
                      'this long after the last one it used, or when it is done if later',
                      common.non_negative),
    'calibration_delay_s': (0.2, 'a calibration update stamped t applies from the first '
                            'observation stamped t + this (deterministic replays)',
                            common.non_negative),
    'camera_wait_s': (5.0, 'observations are subscribed once a camera_info publisher is '
                      'matched, or after this long without one', common.non_negative),
    'queue_depth': (30, 'observations queued while a fit runs (the middleware drops older '
                    'ones beyond this)', common.positive),
    'skip_stale': (True, 'skip an observation more than stale_frames frame intervals older '
                   'than the stream\'s usual lag (newer ones are due); off for '
                   'deterministic replays: every frame is then fitted', None),
    'catch_up_s': (1.0, 'for this long from the stream\'s start (or a reset) stale '
                   'observations are fitted, not skipped: the first frames are late after '
                   'the cold start, and a warm start catches up', common.non_negative),
    'catch_up_max_s': (3.0, 'after catch_up_s stale observations are still fitted until '
                       'one is on time (the start\'s backlog gone), this long from the start '
                       'at most', common.non_negative),
    'catch_up_deadline': (True, 'within catch_up_s a stale observation is skipped after all '
                          'where, at what the last frames cost, the backlog would outlast '
                          'catch_up_s (a crowd\'s first cold starts): the stream is on time '
                          'when the first second ends', None),
    'stale_frames': (1.5, 'how late (frame intervals) an observation is stale',
                     common.positive),
    'max_ahead_s': (5.0, 'observations stamped more than this ahead of the node\'s clock '
                    'are refused (they would block every later frame)', common.positive),
    'smooth_lag': (0, 'frames each fit is held to be refitted between its two neighbours '
                   '(0 or 1; 1: a frame\'s latency more, closer fits: live/lag.py)',
                   common.one_of(0, 1)),
    'rewind_after': (5, 'this many observations in a row stamped before the latest start a '
                     'new timeline (the stream resets) instead of being refused',
                     common.positive),
    'tf': ('body', 'TF frames on /tf for every fitted body: body (its root, body_<id>), '
           'joints (also its skeleton, body_<id>_<joint>, each the child of its parent joint) '
           'or off (needs tf2_msgs, built at install: msg_docs/humans_bodies.md)',
           common.one_of('body', 'joints', 'off')),
}
# Applied when set (ros2 param set); every other parameter is read-only after start-up.
LIVE = ('reset_gap_s', 'stale_frames', 'skip_stale', 'max_ahead_s', 'rewind_after',
        'calibration_delay_s', 'mesh_every', 'frame_id', 'tf')


class PoseFitting(Node):
    """The fitting node: messages in, the session's answers out."""
    def __init__(self, **kwargs):
        super().__init__('pose_fitting', **kwargs)
        self.p = common.declare(self, PARAMS, live=LIVE, on_change=self._on_change)
        torch.set_num_threads(1)
        keys = ('method', 'height', 'reset_gap_s', 'calibration_delay_s', 'skip_stale',
                'catch_up_s', 'catch_up_max_s', 'catch_up_deadline', 'stale_frames',
                'max_ahead_s', 'rewind_after', 'shape', 'shape_frames', 'shape_delay_s',
                'smooth_lag')
        params = SessionParams(**{k: self.p[k] for k in keys})
        worker = error = None
        if params.shape == 'worker' and params.method == 'reflect':
            from mirror_pose_ros.fitting.shape_worker import ShapeWorker
            try:  # before our own model: they load side by side
                worker = ShapeWorker(self.p['model'] or None)
            except (OSError, RuntimeError) as exc:
                error = exc
        model = load_body_model(self.p['model'] or None)
        self.repairs = Repairs()  # confidences clamped into [0, 1] (validation.py)
        self.frames_fitted, self.last_fit_s = 0, None  # (monotonic s of the last fit)
        self.latencies = deque(maxlen=300)  # stamp-to-publish ms of the last fitted frames
        self.session = LiveSession(model, params, worker=worker, worker_error=error)
        self.bodies = {}  # track -> its humans/bodies/<id>/ publishers
        self._splicer = None  # PoseArrays as bytes (_pose_array), for the frame id in use
        self._handle(self.session.startup)
        self.mesh = markers.MeshMarker(model, self.p['mesh_faces'])
        self.pub = {
            'smpl': self.create_publisher(JointState, 'fit/smpl', common.KEPT),
            'joints': self.create_publisher(PoseArray, 'fit/joints3d', common.KEPT),
            'mirror_joints': self.create_publisher(PoseArray, 'fit/mirror_joints3d',
                                                   common.KEPT),
            'markers': self.create_publisher(MarkerArray, 'fit/markers', common.STREAM),
            'plane': self.create_publisher(PoseStamped, 'fit/mirror_plane', common.KEPT),
            'diag': self.create_publisher(common.DiagnosticArray, 'diagnostics', 10),
            # REP-155's /humans/bodies/tracked (hri_msgs/IdsList: header, string[] ids) in a
            # stock type: a JointState of names only
            'tracked': self.create_publisher(JointState, 'humans/bodies/tracked',
                                             common.KEPT),
            'tf': self._tf_publisher(),
        }
        self._camera_sub = self.create_subscription(CameraInfo, 'camera_info', self.on_camera,
                                                    common.LATCHED)
        self.create_subscription(PoseStamped, 'mirror/plane', self.on_plane, common.LATCHED)
        # The observation subscription is made once the node spins and its shape worker
        # has loaded (at most 10 s), not here: a stream starts when its subscribers are
        # there (keypoint_ingestion waits for them), and between this constructor and
        # spinning the process still freezes its startup heap (a full collection, ~80 ms)
        # while the worker loads torch (~1 s of a core): the first frames queued behind
        # them and a 60 fps stream took ~0.8 s to catch up (frames out after 0.5 s: p99
        # 92-142 ms).
        self._worker, self._since = worker, time.monotonic()
        self._subscribe = self.create_timer(0.02, self._subscribe_observations)
        self.create_timer(0.1, lambda: self._handle(self.session.tick(self._now())))

    def _tf_publisher(self):
        """/tf's publisher (tf2's QoS: reliable, volatile, depth 100), or None without
        tf2_msgs (a tree installed without tools/build_interfaces.sh)."""
        try:
            from tf2_msgs.msg import TFMessage
        except ImportError:
            if self.p['tf'] != 'off':
                self.get_logger().warning('no TF frames: tf2_msgs is not installed (make '
                                          'builds it: tools/build_interfaces.sh)')
            return None
        return self.create_publisher(TFMessage, '/tf', 100)

    def _subscribe_observations(self):
        """Timer until it subscribes: the observation subscription, once the node spins,
        its shape worker is ready (or after 10 s without it) and a camera_info publisher is
        matched (or after ``camera_wait_s`` without one). (A crowd demo's camera_info, sent
        1.2 s in, reached this node 2.1 s later, when discovery matched the two: the 30
        observations held for it filled up and 12 frames were dropped.)"""
        waited = time.monotonic() - self._since
        if self._worker is not None and not self._worker.ready() and waited < 10.0:
            return
        if not self.session.camera_known() and \
                not self._camera_sub.get_publisher_count() and \
                waited < self.p['camera_wait_s']:
            return
        self.destroy_timer(self._subscribe)
        self.create_subscription(PolygonStamped, 'observation', self._receive,
                                 QoSProfile(depth=self.p['queue_depth'],
                                            reliability=ReliabilityPolicy.RELIABLE))

    def _on_change(self, name, value):
        t, s = self.session.timing, self.session.schedule
        if name in ('reset_gap_s', 'stale_frames', 'skip_stale', 'max_ahead_s',
                    'rewind_after'):
            setattr(t, name, value)
        elif name == 'calibration_delay_s':
            s.delay_s = value

    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def on_camera(self, msg):
        """A camera_info: refused (WARN) or handed to the session."""
        try:
            camera, size = convert.msg_to_camera(msg)
        except ValueError as exc:
            return self._handle([self.session.refuse(msg.header.stamp,
                                                     f'camera_info ignored: {exc}')])
        self._handle(self.session.on_camera(camera, size, self._now(),
                                            convert.stamp_to_sec(msg.header.stamp)))

    def on_plane(self, msg):
        """A mirror/plane: refused (WARN) or handed to the session."""
        try:
            normal, _ = convert.msg_to_plane(msg)
        except ValueError as exc:
            return self._handle([self.session.refuse(msg.header.stamp,
                                                     f'mirror/plane ignored: {exc}')])
        self._handle(self.session.on_plane(normal, self._now(),
                                           convert.stamp_to_sec(msg.header.stamp)))

    def _receive(self, msg, info):
        """Subscription callback: the message and when the middleware received it."""
        received = info.get('received_timestamp') or 0
        self.on_observation(msg, received * 1e-9 if received > 0 else None)

    def on_observation(self, msg, received=None):
        """Fit one observation; ``received``: its reception time (s, the node's clock;
        None: now)."""
        t0 = time.perf_counter()
        now = self._now()
        try:
            people = convert.msg_to_entries(msg, repairs=self.repairs)  # one or more pairs
        except ValueError as exc:
            events = [self.session.refuse(msg.header.stamp, f'observation dropped: {exc}',
                                          counted=True)]
        else:
            events = self.session.on_observation(
                people, convert.stamp_to_sec(msg.header.stamp),
                now if received is None else received, now, msg.header.stamp,
                msg.header.frame_id)
        self._handle(events, t0)

    def _handle(self, events, t0=None):
        """Publish the session's answers: fits, diagnostics, log lines. ``t0``: when the
        callback started (perf_counter), for ``callback_ms``."""
        bodies, fits = [], []
        # (the other bodies' fit times ride on the frame's diagnostics: track:ms, ...)
        body_ms = ','.join(f'{ev.values["track"]}:{ev.values["fit_ms"]}' for ev in events
                           if ev.kind == 'fitted_body' and 'fit_ms' in ev.values)
        for ev in events:
            if ev.kind == 'info':
                self.get_logger().info(ev.message)
                continue
            level = common.OK
            values = dict(ev.values)
            if 'track' in values and ev.kind in ('fitted', 'fitted_body'):
                self._publish_body(values['track'], ev.tag, ev.result)
                bodies.append(values['track'])
            if ev.kind in ('fitted', 'fitted_body') and ev.result is not None:
                fits.append((values['track'] if 'track' in values else
                             ev.result.extras['track'], ev))
            if ev.kind == 'fitted_body':
                continue  # (its figures ride on the frame's diagnostics below)
            if ev.kind == 'fitted':
                self.frames_fitted += 1
                self.last_fit_s = time.monotonic()
                self._publish(ev.tag, ev.result)
                latency = 1000 * (self._now() - convert.stamp_to_sec(ev.tag))
                self.latencies.append(latency)
                values['latency_ms'] = f'{latency:.1f}'
                values['callback_ms'] = f'{1000 * (time.perf_counter() - t0):.1f}' \
                    if t0 is not None else 'n/a'
                if body_ms:
                    values['bodies_ms'] = body_ms
                values.update(common.repair_values(self.repairs))
            elif ev.kind == 'warn':
                level = common.WARN
                if ev.throttle:  # (rclpy: one call site, one set of logging filters)
                    self.get_logger().warning(ev.message, throttle_duration_sec=1.0)
                else:
                    self.get_logger().warning(ev.message)
            stamp = ev.tag if ev.tag is not None else self.get_clock().now().to_msg()
            self.pub['diag'].publish(common.diagnostic(self, stamp, level, ev.message,
                                                       values))
        if bodies:  # REP-155's tracked-ids list, after every body of the frame
            tag = next(ev.tag for ev in events if ev.kind in ('fitted', 'fitted_body'))
            self.pub['tracked'].publish(JointState(
                header=Header(stamp=tag, frame_id=self.p['frame_id']),
                name=[body_id(t) for t in sorted(bodies)]))
        if fits:
            self._publish_tf(fits)

    def _publish_tf(self, fits):
        """/tf: one TFMessage per stamp of the fitted [(track, event)] (a frame's bodies;
        with smooth_lag a held frame's too), a frame body_<id> each (and its joints)."""
        tf = self.pub['tf']
        if tf is None or self.p['tf'] == 'off' or not tf.get_subscription_count():
            return  # (0.5 ms a frame of 3 bodies, 2.5 ms with joints: only for a listener)
        by_stamp = {}
        for track, ev in fits:
            by_stamp.setdefault((ev.tag.sec, ev.tag.nanosec), []).append((track, ev))
        for group in by_stamp.values():
            tf.publish(convert.frames_to_tf(
                [f for track, ev in group for f in frames.body_frames(
                    f'body_{body_id(track)}', ev.result.real.global_orient,
                    ev.result.real.body_pose, ev.result.joints, self.p['tf'] == 'joints')],
                group[0][1].tag, self.p['frame_id']))

    def close(self):
        """Stop the session (its shape worker)."""
        self.session.close()

    def _publish_body(self, track, stamp, res):
        """One tracked body's topics, REP-155 style (msg_docs/humans_bodies.md)."""
        pubs = self.bodies.get(track)
        if pubs is None:
            base = f'humans/bodies/{body_id(track)}'
            pubs = self.bodies[track] = {
                'joint_states': self.create_publisher(JointState, f'{base}/joint_states',
                                                      common.KEPT),
                'joints3d': self.create_publisher(PoseArray, f'{base}/joints3d', common.KEPT),
                'reflection': self.create_publisher(PoseArray, f'{base}/reflection/joints3d',
                                                    common.KEPT)}
        fid = self.p['frame_id']
        pubs['joint_states'].publish(convert.smpl_to_msg(res.real, res.mirror, stamp, fid))
        pubs['joints3d'].publish(self._pose_array(res.keypoints, stamp))
        if res.mirror_keypoints is not None:
            pubs['reflection'].publish(self._pose_array(res.mirror_keypoints, stamp))

    def _pose_array(self, points, stamp):
        """A PoseArray of points (N, 3), serialized by splicing (convert.PoseArraySplicer:
        ~5 us instead of ~0.3 ms of Pose objects; the node publishes two a body and frame)."""
        fid = self.p['frame_id']
        splicer = self._splicer
        if splicer is None or splicer.frame_id != fid:
            try:
                splicer = self._splicer = convert.PoseArraySplicer(fid)
            except ValueError:  # (another middleware's layout: build the objects)
                return convert.points_to_pose_array(points, stamp, fid)
        return splicer.serialize(points, stamp)

    def _publish(self, stamp, res):
        fid = self.p['frame_id']
        self.pub['smpl'].publish(convert.smpl_to_msg(res.real, res.mirror, stamp, fid))
        self.pub['joints'].publish(self._pose_array(res.keypoints, stamp))
        if res.mirror_keypoints is not None:
            self.pub['mirror_joints'].publish(self._pose_array(res.mirror_keypoints, stamp))
        if res.plane_normal is not None:
            # The stream's plane (one per stream: the mirror is static), not this frame's
            # fit, which jitters around it.
            normal, offset = res.extras.get('stream_plane',
                                            (res.plane_normal, res.plane_offset))
            self.pub['plane'].publish(convert.plane_to_msg(normal, offset, stamp, fid))
        if not self.pub['markers'].get_subscription_count():
            return  # (nobody draws them: ~1 ms a frame saved, 6% of a 60 fps frame)
        if self.p['mesh_every'] and (self.session.frames - 1) % self.p['mesh_every'] == 0:
            self.pub['markers'].publish(self.mesh.serialize(2, res.real, markers.REAL,
                                                            stamp, fid))
        self.pub['markers'].publish(markers.markers_of(res, stamp, fid))


def body_id(track):
    """The REP-155 body id of a track: ``b<track>``."""
    return f'b{int(track)}'


def main(args=None):
    """Entry point: spin the node until Ctrl-C or SIGTERM."""
    common.spin_node(PoseFitting, args)


if __name__ == '__main__':
    main()
