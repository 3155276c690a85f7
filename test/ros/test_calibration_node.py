"""mirror_calibration in this process (no DDS traffic): the vanishing point of every pair
of a several-people observation, not only the first pair's."""

import numpy as np
import pytest

from mirror_pose_ros.eval import metrics
from mirror_pose_ros.io.observations import Entry

pytestmark = pytest.mark.ros


@pytest.fixture(scope='module')
def crowd(body_model):
    from mirror_pose_ros.synth.crowd import make_crowd
    from mirror_pose_ros.synth.scene import NoiseConfig
    # (unoccluded: the scene as written, before synth/occlusion.py)
    return make_crowd(body_model, np.random.default_rng(1), people=3, frames=30,
                      noise=NoiseConfig(hidden_drop=0.0))


def _calibrate(crowd, people):
    """The node fed the crowd's first ``people`` pairs (true pairing, track ids 0..):
    (its normal (3,), the correspondences it holds)."""
    import rclpy
    from rclpy.parameter import Parameter

    from mirror_pose_ros.geometry import intrinsics as intr
    from mirror_pose_ros.ros import convert
    from mirror_pose_ros.ros.mirror_calibration import MirrorCalibration
    w, h = crowd.scene.image_size
    context = rclpy.Context()
    rclpy.init(context=context)
    node = MirrorCalibration(context=context, parameter_overrides=[
        Parameter('image_width', value=int(w)), Parameter('image_height', value=int(h)),
        Parameter('focal', value=float(crowd.scene.K[0, 0])),
        Parameter('update_every', value=1)])
    planes = []
    node.plane_pub.publish = planes.append  # (what it would publish)
    try:
        for t, (dets, truth) in enumerate(zip(crowd.frames, crowd.truth)):
            by = {kv: kp for kp, kv in zip(dets, truth)}
            entries = [Entry(k, 'pair', by[k, 0], by[k, 1]) for k in range(people)
                       if (k, 0) in by and (k, 1) in by]
            if entries:
                node.on_observation(convert.entries_to_msg(
                    entries, convert.sec_to_stamp(t / 30.0)))
        assert planes, 'no mirror/plane published'
        node.vp.update()  # (it republishes on material changes only: its last estimate)
        return intr.normal_from_vp(node.vp.estimate.v, node.camera.K), len(node.vp.a)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_every_pair_goes_into_the_vanishing_point(crowd):
    """Three pairs a frame: about three times the correspondences of the first pair alone,
    and a normal at least as close to the mirror's."""
    n_one, count_one = _calibrate(crowd, 1)
    n_all, count_all = _calibrate(crowd, 3)
    assert count_all > 2.5 * count_one
    truth = crowd.scene.plane_normal
    err_all = metrics.normal_angle_deg(n_all, truth)
    # (0.04 deg from every pair, 0.09 from the first alone when written)
    assert err_all <= metrics.normal_angle_deg(n_one, truth) and err_all < 0.5
