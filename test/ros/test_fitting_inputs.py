"""pose_fitting against hostile and odd inputs, in this process (no DDS traffic): each
case once stopped the stream, crashed the node or was fitted silently."""

import numpy as np
import pytest

from mirror_pose_ros.fitting.fitter import observations_from_scene
from mirror_pose_ros.synth.scene import make_scene
from mirror_pose_ros.types import Camera

pytestmark = pytest.mark.ros

SIZE = (1920, 1080)


def _warn_level():
    from mirror_pose_ros.ros import common
    return common.WARN


@pytest.fixture(scope='module')
def scene(body_model):
    return make_scene(body_model, np.random.default_rng(11), frames=40, motion='squat')


@pytest.fixture
def node(scene):
    import rclpy
    from rclpy.parameter import Parameter

    from mirror_pose_ros.ros import convert
    from mirror_pose_ros.ros.pose_fitting import PoseFitting

    context = rclpy.Context()
    rclpy.init(context=context)
    node = PoseFitting(context=context, parameter_overrides=[
        Parameter('shape', value='windows'), Parameter('mesh_every', value=0)])
    node.diags = []
    node.pub['diag'].publish = lambda m: node.diags.extend(
        (s.level, s.message) for s in m.status)
    node.stream = Stream(node, scene)
    # The node's clock is the stream's (the wall clock on a loaded machine made frames
    # stale at random): time moves by one frame interval a send, a fit takes none.
    node._now = node.stream.clock
    node.session.clock = node.stream.clock
    stamp = convert.sec_to_stamp(node.stream.clock())
    node.on_camera(convert.camera_to_msg(Camera(scene.K), SIZE, stamp))
    node.on_plane(convert.plane_to_msg(scene.plane_normal, 0.0, stamp))
    yield node
    node.destroy_node()
    rclpy.try_shutdown(context=context)


class Stream:
    """Observations of the scene stamped as a live camera would: 10 ms before they are
    handed to the node, received 2 ms after the stamp, on a clock of its own that moves
    one frame interval a send (``interval``; the node reads the same clock)."""

    def __init__(self, node, scene):
        self.node, self.obs, self.i = node, observations_from_scene(scene), 0
        self.interval, self.t = 1 / 30, 1000.0

    def clock(self):
        return self.t

    def send(self, stamp=None, kp=None):
        from mirror_pose_ros.ros import convert

        o = self.obs[self.i % len(self.obs)]
        self.i += 1
        self.t += self.interval
        stamp = self.t - 0.010 if stamp is None else stamp
        real, mirror = (o.real, o.mirror) if kp is None else kp
        msg = convert.people_to_polygon([real, mirror], convert.sec_to_stamp(stamp))
        before = len(self.node.diags)
        self.node.on_observation(msg, stamp + 0.002)
        return [m for _, m in self.node.diags[before:]]

    def fitted(self, n):
        return sum('fitted' in m for _ in range(n) for m in self.send())


def test_calibration_twice_with_one_stamp(node):
    from mirror_pose_ros.ros import convert

    assert node.stream.fitted(3) == 3
    stamp = node.stream.clock() - 0.3
    cam = convert.camera_to_msg(Camera(np.array(node.session.camera.K)), SIZE,
                                convert.sec_to_stamp(stamp))
    node.on_camera(cam)
    node.on_camera(cam)  # the same stamp again: both due at the next frame
    plane = convert.plane_to_msg(node.session.normal, 0.0, convert.sec_to_stamp(stamp))
    node.on_plane(plane)
    node.on_plane(plane)
    assert node.stream.fitted(2) == 2


def test_one_far_future_stamp_does_not_stop_the_stream(node):
    assert node.stream.fitted(2) == 2
    refused = node.stream.send(stamp=node.stream.clock() + 3600.0)
    assert refused and 'ahead of the clock' in refused[0]
    assert node.stream.fitted(3) == 3


def test_a_1ms_duplicate_does_not_make_every_frame_stale(node):
    # At 30 fps, two frames stamped 1 ms apart: the interval is not taken from them, so
    # the frames after them are on time, not stale.
    assert node.stream.fitted(3) == 3
    t = node.stream.clock() + node.stream.interval - 0.010
    node.stream.send(stamp=t - 0.001)
    node.stream.send(stamp=t)
    assert node.stream.fitted(4) == 4


@pytest.mark.parametrize('field,change', [
    ('focal inf', lambda m: m.k.__setitem__(0, float('inf'))),
    ('focal 1e30', lambda m: (m.k.__setitem__(0, 1e30), m.k.__setitem__(4, 1e30))),
    ('K zeros', lambda m: setattr(m, 'k', [0.0] * 9)),
    ('principal point NaN', lambda m: m.k.__setitem__(2, float('nan'))),
    ('principal point (0, 0)', lambda m: (m.k.__setitem__(2, 0.0), m.k.__setitem__(5, 0.0))),
    ('size 0 x 0', lambda m: (setattr(m, 'width', 0), setattr(m, 'height', 0))),
])
def test_bad_camera_info_is_refused_and_the_last_good_one_kept(node, field, change):
    from mirror_pose_ros.ros import convert

    assert node.stream.fitted(2) == 2
    K = np.array(node.session.camera.K)
    msg = convert.camera_to_msg(Camera(K), SIZE, convert.sec_to_stamp(node.stream.clock()))
    change(msg)
    node.on_camera(msg)
    warns = [m for level, m in node.diags if level == _warn_level()]
    assert warns and 'camera_info ignored: camera_info' in warns[-1], (field, warns)
    assert node.stream.fitted(3) == 3
    assert np.allclose(node.session.camera.K, K)


@pytest.mark.parametrize('quaternion', [(float('nan'), 0, 0, 1), (0, 0, 0, float('inf')),
                                        (0, 0, 0, 0), (0.3, 0, 0, 0.3)])
def test_bad_plane_quaternions_are_refused_with_a_warning(node, quaternion):
    from mirror_pose_ros.ros import convert

    normal = np.array(node.session.normal)
    msg = convert.plane_to_msg(normal, 0.0, convert.sec_to_stamp(node.stream.clock()))
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in quaternion)
    node.on_plane(msg)
    level, text = node.diags[-1]
    assert level == _warn_level()
    assert text.startswith('mirror/plane ignored: mirror/plane orientation')
    assert np.allclose(node.session.normal, normal)


def test_confidences_outside_0_1_are_fitted_and_counted(node, scene):
    """1.06 and -1 as detectors and annotators write them: fitted, counted per kind in
    the fitted frames' diagnostics."""
    o = observations_from_scene(scene)[0]
    real = o.real.copy()
    real[3, 2], real[4, 2], real[5, 2] = 1.06, -1.0, -1.0
    out = node.stream.send(kp=(real, o.mirror))
    assert out and out[0].startswith('fitted'), out
    assert node.repairs.counts == {'confidence > 1': 1, 'confidence < 0': 2}
    assert node.repairs.examples['confidence > 1'] == 'confidence 1.0600 at joint 3'


@pytest.mark.parametrize('what,edit', [
    ('x 1e30', lambda kp: kp.__setitem__((4, 0), 1e30)),
    ('y far below the image', lambda kp: kp.__setitem__((4, 1), 5000.0)),
])
def test_out_of_range_keypoints_are_refused_naming_the_field(node, scene, what, edit):
    assert node.stream.fitted(1) == 1
    o = observations_from_scene(scene)[0]
    real = o.real.copy()
    real[3:5, 2] = 0.9
    edit(real)
    refused = node.stream.send(kp=(real, o.mirror))
    assert refused and refused[0].startswith('observation dropped: keypoints'), refused
    assert node.stream.fitted(2) == 2


def test_markers_are_drawn_only_for_a_subscriber(node):
    """fit/markers (RViz's skeletons and plane, ~1 ms a frame) is published only while
    someone subscribes to it; the fits go on either way."""
    from visualization_msgs.msg import MarkerArray
    sent = []
    publish = node.pub['markers'].publish
    node.pub['markers'].publish = lambda m: (sent.append(m), publish(m))
    assert node.stream.fitted(3) == 3 and sent == []
    sub = node.create_subscription(MarkerArray, 'fit/markers', lambda m: None, 10)
    assert node.stream.fitted(3) == 3 and len(sent) == 3
    node.destroy_subscription(sub)
    assert node.stream.fitted(2) == 2 and len(sent) == 3


def test_observations_are_subscribed_once_a_camera_info_publisher_is_matched():
    """The observation subscription waits for a matched camera_info publisher (frames that
    arrive before the camera can only be held, 30 at most, then dropped), or for
    camera_wait_s without one."""
    import time

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import CameraInfo

    from mirror_pose_ros.ros import common
    from mirror_pose_ros.ros.pose_fitting import PoseFitting

    def observing(n):
        return any(s.topic_name == '/observation' for s in n.subscriptions)

    context = rclpy.Context()
    rclpy.init(context=context)
    nodes = []
    try:
        nodes += [PoseFitting(context=context, parameter_overrides=[
            Parameter('shape', value='windows'), Parameter('camera_wait_s', value=wait)])
            for wait in (60.0, 0.5)]
        executor = SingleThreadedExecutor(context=context)
        for n in nodes:
            executor.add_node(n)

        def spin(seconds):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.02)
        spin(1.0)
        assert not observing(nodes[0]) and observing(nodes[1])  # (0.5 s without one)
        camera = rclpy.create_node('camera', context=context)
        nodes.append(camera)
        camera.create_publisher(CameraInfo, 'camera_info', common.LATCHED)
        executor.add_node(camera)
        spin(1.0)
        assert observing(nodes[0])
        executor.shutdown()
    finally:
        # (destroyed, not left to the context: an observation subscription left on the
        # graph was counted by the later pipeline tests as the fitting node's, and they
        # streamed before it was there)
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=context)


def test_tf_frames_follow_the_parameter_and_only_for_a_listener(node):
    """/tf: nothing without a subscriber; tf:=body one frame, tf:=joints the skeleton's
    tree (24 frames), tf:=off none; set while running."""
    from rclpy.parameter import Parameter

    sent = []
    tf = node.pub['tf']
    tf.publish = sent.append
    assert node.stream.fitted(2) == 2 and sent == []  # (no subscriber yet)
    tf.get_subscription_count = lambda: 1
    assert node.stream.fitted(1) == 1
    assert [t.child_frame_id for t in sent[-1].transforms] == ['body_b0']
    assert sent[-1].transforms[0].header.frame_id == 'camera_optical'
    node.set_parameters([Parameter('tf', value='joints')])
    assert node.stream.fitted(1) == 1
    transforms = sent[-1].transforms
    assert len(transforms) == 24 and len(sent) == 2
    by_child = {t.child_frame_id: t.header.frame_id for t in transforms}
    assert by_child['body_b0_left_knee'] == 'body_b0_left_hip'
    assert by_child['body_b0_left_hip'] == 'body_b0'
    node.set_parameters([Parameter('tf', value='off')])
    assert node.stream.fitted(1) == 1 and len(sent) == 2
