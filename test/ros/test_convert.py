import numpy as np
import pytest

from mirror_pose_ros.io.observations import decode, encode, Entry
from mirror_pose_ros.ros import convert
from mirror_pose_ros.types import BodyParams, Camera, Observation


def test_observation_roundtrip():
    rng = np.random.default_rng(0)
    scale = np.array([100.0, 100.0, 1.0])  # pixels, confidence in [0, 1]
    obs = Observation(real=rng.uniform(0, 1, (25, 3)) * scale,
                      mirror=rng.uniform(0, 1, (25, 3)) * scale, image_size=(640, 480))
    msg = convert.observation_to_msg(obs, convert.sec_to_stamp(12.25))
    assert len(msg.polygon.points) == 50
    back = convert.msg_to_observation(msg, (640, 480))
    assert np.allclose(back.real, obs.real, atol=1e-4) and back.stamp == pytest.approx(12.25)
    assert np.allclose(back.mirror, obs.mirror, atol=1e-4)


def test_bad_keypoint_messages_are_refused_with_a_reason():
    msg = convert.people_to_polygon([np.ones((24, 3))], convert.sec_to_stamp(0))
    with pytest.raises(ValueError, match='whole number'):
        convert.polygon_to_people(msg)
    nan = np.ones((25, 3))
    nan[3, 0] = np.nan
    with pytest.raises(ValueError, match='NaN'):
        convert.polygon_to_people(convert.people_to_polygon([nan], convert.sec_to_stamp(0)))
    three = convert.people_to_polygon([np.ones((25, 3))] * 3, convert.sec_to_stamp(0))
    with pytest.raises(ValueError, match='75 points: neither one pair'):
        convert.msg_to_observation(three, (10, 10))


def _entry(track, kind, seed):
    rng = np.random.default_rng(seed)
    kp = np.c_[rng.uniform(0, 600, (25, 2)), rng.uniform(0.2, 1.0, 25)]
    mirror = np.c_[rng.uniform(0, 600, (25, 2)), rng.uniform(0.2, 1.0, 25)]
    return Entry(track, kind, kp, mirror if kind == 'pair' else None)


def test_several_people_ride_in_51_point_blocks_and_one_pair_keeps_50():
    stamp = convert.sec_to_stamp(2.5)
    one = convert.entries_to_msg([_entry(0, 'pair', 0)], stamp)
    assert len(one.polygon.points) == 50  # what every existing consumer reads
    entries = [_entry(7, 'pair', 1), _entry(3, 'pair', 2), _entry(9, 'unpaired', 3)]
    msg = convert.entries_to_msg(entries, stamp)
    assert len(msg.polygon.points) == 3 * 51
    back = convert.msg_to_entries(msg, (640, 480))
    assert [(e.track, e.kind) for e in back] == [(7, 'pair'), (3, 'pair'), (9, 'unpaired')]
    for a, b in zip(entries, back):
        assert np.allclose(a.real, b.real, atol=1e-4)
        assert (a.mirror is None) == (b.mirror is None)
        if a.mirror is not None:
            assert np.allclose(a.mirror, b.mirror, atol=1e-4)
    # a single-pair consumer takes the pair of the lowest track id
    obs = convert.msg_to_observation(msg, (640, 480))
    assert np.allclose(obs.real, entries[1].real, atol=1e-4) and obs.stamp == 2.5
    # one pair of another track keeps its id (blocks, not the 50-point form)
    assert len(convert.entries_to_msg([_entry(4, 'pair', 0)], stamp).polygon.points) == 51


@pytest.mark.parametrize('edit, match', [
    (lambda p: p.__setitem__((0, 2), 0.5), 'header z'),
    (lambda p: p.__setitem__((51, 0), 7.0), 'twice'),
    (lambda p: p.__setitem__((0, 1), 4.0), 'kind'),
    (lambda p: p.__setitem__((0, 0), -2.0), 'integers'),
    (lambda p: p.__setitem__((0, 0), 1.5), 'integers'),
    (lambda p: p.__setitem__((5, 2), np.nan), r'NaN or inf \(nan at joint 4, c\)'),
])
def test_malformed_blocks_are_refused_naming_the_field(edit, match):
    pts = encode([_entry(7, 'pair', 1), _entry(3, 'pair', 2)])
    edit(pts)
    with pytest.raises(ValueError, match=match):
        decode(pts, (640, 480))
    only_unpaired = convert.entries_to_msg([_entry(2, 'unpaired', 0)], convert.sec_to_stamp(0))
    with pytest.raises(ValueError, match='no person/reflection pair'):
        convert.msg_to_observation(only_unpaired, (640, 480))


def test_block_confidences_outside_0_1_are_clamped_and_counted():
    from mirror_pose_ros.validation import Repairs
    pts = encode([_entry(7, 'pair', 1), _entry(3, 'pair', 2)])
    pts[5, 2], pts[51 + 30, 2] = 3.0, -1.0  # block 0 person joint 4; block 1 reflection 4
    repairs = Repairs()
    first, second = decode(pts, (640, 480), repairs)
    assert first.real[4, 2] == 1.0 and second.mirror[4, 2] == 0.0
    assert repairs.counts == {'confidence > 1': 1, 'confidence < 0': 1}
    assert repairs.examples['confidence > 1'] == 'confidence 3.0000 at joint 4'


def test_plane_roundtrip_and_camera_info():
    n = np.array([0.6, -0.1, -0.79])
    n /= np.linalg.norm(n)
    msg = convert.plane_to_msg(n, -2.5, convert.sec_to_stamp(1.0))
    normal, offset = convert.msg_to_plane(msg)
    assert np.allclose(normal, n) and offset == pytest.approx(-2.5)
    cam = Camera.from_focal(1234.0, (1920, 1080))
    info = convert.camera_to_msg(cam, (1920, 1080), convert.sec_to_stamp(0))
    back, size = convert.msg_to_camera(info)
    assert np.allclose(back.K, cam.K) and size == (1920, 1080) and info.p[0] == 1234.0


def test_smpl_joint_state_roundtrip():
    rng = np.random.default_rng(1)

    def params():
        return BodyParams(rng.normal(size=10), rng.normal(size=3), rng.normal(size=69),
                          rng.normal(size=3))
    real, mirror = params(), params()
    msg = convert.smpl_to_msg(real, mirror, convert.sec_to_stamp(0))
    assert len(msg.name) == 2 * 85 and msg.name[0] == 'betas_0' and \
        'mirror/transl_z' in msg.name
    r, m = convert.msg_to_smpl(msg)
    for a, b in ((r, real), (m, mirror)):
        for field in ('betas', 'global_orient', 'body_pose', 'transl'):
            assert np.allclose(getattr(a, field), getattr(b, field))


def test_points_splicer_serializes_a_mesh_marker_as_the_middleware_would():
    """12 corner points spliced into a MarkerArray read back as the same message built
    from Point objects (header, colour, points, the fields after the points); 0 points
    too; a holder that is not inside the message is refused."""
    from geometry_msgs.msg import Point
    from rclpy.serialization import deserialize_message, serialize_message
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker, MarkerArray

    def marker():
        m = Marker(type=Marker.TRIANGLE_LIST, id=2, ns='mirror_pose', text='after points',
                   color=ColorRGBA(r=0.2, g=0.8, b=0.2, a=1.0))
        m.header.stamp, m.header.frame_id = convert.sec_to_stamp(3.5), 'camera_optical'
        m.colors = [ColorRGBA(r=1.0, a=0.5)]
        return m
    pts = np.random.default_rng(1).normal(size=(12, 3))
    m = marker()
    data = convert.PointsSplicer(MarkerArray(markers=[m]), m).serialize(pts)
    back = deserialize_message(data, MarkerArray)
    ref = marker()
    ref.points = [Point(x=x, y=y, z=z) for x, y, z in pts.tolist()]
    assert back == deserialize_message(serialize_message(MarkerArray(markers=[ref])),
                                       MarkerArray)
    assert back.markers[0].points[7].y == pts[7, 1] and back.markers[0].text == 'after points'
    empty = deserialize_message(convert.PointsSplicer(MarkerArray(markers=[m]), m).serialize(
        np.zeros((0, 3))), MarkerArray)
    assert empty.markers[0].points == [] and empty.markers[0].colors[0].a == 0.5
    with pytest.raises(ValueError, match='sentinel'):
        convert.PointsSplicer(MarkerArray(markers=[marker()]), m)


def test_pose_array_splicer_serializes_as_the_middleware_would():
    """25 keypoints spliced into a PoseArray read back as points_to_pose_array's message
    (header stamp and frame id, positions, identity orientations) at several stamps, with
    another frame id, and with 0 points."""
    from geometry_msgs.msg import PoseArray
    from rclpy.serialization import deserialize_message
    pts = np.random.default_rng(2).normal(size=(25, 3))
    for frame_id in ('camera_optical', 'a_longer_frame_name'):
        splicer = convert.PoseArraySplicer(frame_id)
        for t in (0.0, 1797427629.726, 2.1e9):
            stamp = convert.sec_to_stamp(t)
            back = deserialize_message(splicer.serialize(pts, stamp), PoseArray)
            assert back == convert.points_to_pose_array(pts, stamp, frame_id)
            assert (back.header.stamp.sec, back.header.stamp.nanosec) == \
                (stamp.sec, stamp.nanosec)
            assert back.poses[24].position.z == pts[24, 2] and back.poses[3].orientation.w == 1.0
    empty = deserialize_message(splicer.serialize(np.zeros((0, 3)), stamp), PoseArray)
    assert empty.poses == [] and empty.header.frame_id == 'a_longer_frame_name'


def test_stamp_rounding_carries_into_the_seconds():
    """101.99999999999999 s (100.7 + 1.3) once became 101 s 0 ns, a stamp 1 s early."""
    stamp = convert.sec_to_stamp(100.7 + 1.3)
    assert (stamp.sec, stamp.nanosec) == (102, 0)
    stamp = convert.sec_to_stamp(3.25)
    assert (stamp.sec, stamp.nanosec) == (3, 250000000)
    assert convert.stamp_to_sec(convert.sec_to_stamp(1797404682.123456789)) == \
        pytest.approx(1797404682.123456789, abs=1e-6)


def test_body_frames_ride_in_one_tf_message():
    from mirror_pose_ros.body.frames import body_frames
    joints = np.arange(72, dtype=float).reshape(24, 3) / 10
    frames = body_frames('body_b1', np.array([0.0, 0.5, 0.0]), np.zeros(69), joints,
                         with_joints=True)
    msg = convert.frames_to_tf(frames, convert.sec_to_stamp(12.5), 'cam')
    assert len(msg.transforms) == 24
    root, knee = msg.transforms[0], msg.transforms[4]
    assert root.child_frame_id == 'body_b1' and root.header.frame_id == 'cam'
    assert knee.child_frame_id == 'body_b1_left_knee'
    assert knee.header.frame_id == 'body_b1_left_hip'
    assert root.header.stamp.sec == 12 and root.header.stamp.nanosec == 500_000_000
    t = root.transform.translation
    assert (t.x, t.y, t.z) == (0.0, 0.1, 0.2)
    t = knee.transform.translation
    assert np.allclose([t.x, t.y, t.z], frames[4][2])
    q = root.transform.rotation
    assert np.allclose([q.x, q.y, q.z, q.w], frames[0][3])
