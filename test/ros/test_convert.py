import numpy as np
import pytest

from mirror_pose_ros.ros import convert
from mirror_pose_ros.types import BodyParams, Camera, Observation


def test_observation_roundtrip():
    rng = np.random.default_rng(0)
    obs = Observation(real=rng.uniform(0, 100, (25, 3)), mirror=rng.uniform(0, 100, (25, 3)),
                      image_size=(640, 480))
    msg = convert.observation_to_msg(obs, convert.sec_to_stamp(12.25))
    assert len(msg.polygon.points) == 50
    back = convert.msg_to_observation(msg, (640, 480))
    assert np.allclose(back.real, obs.real, atol=1e-4) and back.stamp == pytest.approx(12.25)


def test_bad_keypoint_messages_are_refused_with_a_reason():
    msg = convert.people_to_polygon([np.ones((24, 3))], convert.sec_to_stamp(0))
    with pytest.raises(ValueError, match='whole number'):
        convert.polygon_to_people(msg)
    nan = np.ones((25, 3))
    nan[3, 0] = np.nan
    with pytest.raises(ValueError, match='NaN'):
        convert.polygon_to_people(convert.people_to_polygon([nan], convert.sec_to_stamp(0)))
    three = convert.people_to_polygon([np.ones((25, 3))] * 3, convert.sec_to_stamp(0))
    with pytest.raises(ValueError, match='2 people'):
        convert.msg_to_observation(three, (10, 10))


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
