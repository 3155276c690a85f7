"""keypoint_detector in this process (no DDS traffic): real BlazePose on a rendered frame,
Image and CompressedImage, the newest-frame-only rule, and bad images."""

import time
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

pytestmark = pytest.mark.ros


@pytest.fixture
def make_node():
    import rclpy
    context = rclpy.Context()
    rclpy.init(context=context)
    nodes = []

    def make(detector=None):
        from mirror_pose_ros.ros.keypoint_detector import KeypointDetector
        node = KeypointDetector(detector=detector, context=context)
        node.sent, node.warnings = [], []
        node.pub.publish = node.sent.append
        node.diag.publish = lambda m: node.warnings.extend(
            s.message for s in m.status if s.level != b'\x00')  # not OK
        nodes.append(node)
        return node
    yield make
    for node in nodes:
        node.close()
        node.destroy_node()
    rclpy.try_shutdown(context=context)


def _wait(cond, timeout=30):
    deadline = time.time() + timeout
    while not cond() and time.time() < deadline:
        time.sleep(0.01)


def test_rendered_frame_as_image_and_as_jpeg(make_node, rendered_frame):
    from mirror_pose_ros.ros import convert
    scene, bgr = rendered_frame
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    node = make_node()
    stamp = convert.sec_to_stamp(12.5)
    node._receive(convert.rgb_to_image(rgb, stamp))
    _wait(lambda: len(node.sent) == 1)
    node._receive(convert.rgb_to_compressed(rgb, convert.sec_to_stamp(12.6)))
    _wait(lambda: len(node.sent) == 2)
    assert [convert.stamp_to_sec(m.header.stamp) for m in node.sent] == [12.5, 12.6]
    for msg in node.sent:
        people = convert.polygon_to_people(msg)
        assert len(people) == 2
        # each is one of the two bodies, by its hips (BODY_25 8: mid-hip), within 5% of
        # the image height
        hips = sorted(p[8, 0] for p in people)
        truth = sorted([scene.clean2d[0][8, 0], scene.mirror_clean2d[0][8, 0]])
        assert np.allclose(hips, truth, atol=54)
    assert node.stats.processed == 2


def test_newest_frame_only_while_the_detector_is_busy(make_node):
    """Frames that arrive while the detector works on one: only the newest waits. Gated by
    events, not sleeps: the nine arrive while the first is held in the detector."""
    import threading

    from mirror_pose_ros.ros import convert
    busy, release = threading.Event(), threading.Event()

    class Gated:
        name = 'gated'

        def __call__(self, rgb):
            busy.set()
            assert release.wait(10)
            return []
    node = make_node(Gated())
    img = np.zeros((8, 8, 3), np.uint8)
    node._receive(convert.rgb_to_image(img, convert.sec_to_stamp(100)))
    assert busy.wait(10)  # the first frame is in the detector
    for i in range(1, 10):
        node._receive(convert.rgb_to_image(img, convert.sec_to_stamp(100 + i)))
    release.set()
    _wait(lambda: node.stats.processed >= 2, 10)
    _wait(lambda: False, 0.3)  # (a third frame, were one wrongly kept, would come now)
    stamps = [convert.stamp_to_sec(m.header.stamp) for m in node.sent]
    # The first frame, then only the newest (the last one): the eight between are dropped.
    assert stamps == [100.0, 109.0]
    assert node.mailbox.dropped == 8 and node.mailbox.received == 10


def test_bad_images_are_warned_and_skipped(make_node):
    from sensor_msgs.msg import CompressedImage, Image

    from mirror_pose_ros.ros import convert
    node = make_node(SimpleNamespace(name='none', __call__=None))
    node.detector = lambda rgb: []
    node.process(Image(encoding='yuv422', width=4, height=4, step=8, data=bytes(32)), 0.0)
    node.process(Image(encoding='rgb8', width=4, height=4, step=12, data=bytes(20)), 0.0)
    node.process(CompressedImage(format='jpeg', data=b'not a jpeg'), 0.0)
    assert node.errors == 3 and node.sent == []
    assert "encoding 'yuv422' not supported" in node.warnings[0]
    assert 'is not a whole image' in node.warnings[1]
    assert 'not decodable' in node.warnings[2]
    node.process(convert.rgb_to_image(np.zeros((4, 4, 3), np.uint8), convert.sec_to_stamp(1)),
                 0.0)
    assert len(node.sent) == 1  # and it goes on


def test_image_round_trip_of_every_encoding():
    from sensor_msgs.msg import Image

    from mirror_pose_ros.ros import convert
    rgb = np.random.default_rng(0).integers(0, 255, (5, 7, 3), dtype=np.uint8)
    for enc in ('rgb8', 'bgr8'):
        assert np.array_equal(convert.image_to_rgb(convert.rgb_to_image(rgb, None, 'c', enc)),
                              rgb)
    bgra = np.concatenate([rgb[..., ::-1], np.full((5, 7, 1), 255, np.uint8)], 2)
    padded = np.zeros((5, 32), np.uint8)  # a row step larger than the row
    padded[:, :28] = bgra.reshape(5, 28)
    msg = Image(encoding='bgra8', width=7, height=5, step=32, data=padded.tobytes())
    assert np.array_equal(convert.image_to_rgb(msg), rgb)


def test_the_onnx_backend_by_parameter(tmp_path):
    """backend:=onnx onnx_model:=M.onnx (the test's spot model): keypoints where the spot
    is; an unloadable model is a one-line start-up error."""
    import rclpy
    from rclpy.parameter import Parameter

    from mirror_pose_ros.ros import convert
    from mirror_pose_ros.ros.keypoint_detector import KeypointDetector
    from test.detect.test_onnx import _export
    model = _export('yolo', tmp_path / 'yolo.onnx')
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = KeypointDetector(context=context, parameter_overrides=[
            Parameter('backend', value='onnx'), Parameter('onnx_model', value=str(model))])
        sent = []
        node.pub.publish = sent.append
        img = np.zeros((480, 640, 3), np.uint8)
        img[90:111, 490:511] = 255
        node.process(convert.rgb_to_image(img, convert.sec_to_stamp(5.0)), 0.0)
        node.close()
        node.destroy_node()
        people = convert.polygon_to_people(sent[0])
        assert len(people) == 1 and people[0][0, :2] == pytest.approx([500, 40], abs=2.0)
        (tmp_path / 'bad.onnx').write_bytes(b'junk')
        with pytest.raises(RuntimeError, match='not a loadable ONNX model'):
            KeypointDetector(context=context, parameter_overrides=[
                Parameter('backend', value='onnx'),
                Parameter('onnx_model', value=str(tmp_path / 'bad.onnx'))])
    finally:
        rclpy.try_shutdown(context=context)
