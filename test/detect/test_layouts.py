"""Detector layouts to BODY_25, by name, checked by hand."""

import numpy as np
import pytest

from mirror_pose_ros.body.keypoints import BODY25
from mirror_pose_ros.detect.layouts import BLAZEPOSE33, COCO_WHOLEBODY, to_body25


def test_blazepose_to_body25_maps_by_name_and_derives_neck_and_mid_hip():
    kp = np.zeros((33, 3))
    kp[:, 0] = np.arange(33) * 10.0
    kp[:, 1] = 5.0
    kp[:, 2] = 0.9
    kp[BLAZEPOSE33.index('right_hip'), 2] = 0.4
    out = to_body25(kp, 'blazepose33')
    b = BODY25.index
    assert out[b('nose'), 0] == 0.0
    assert out[b('left_wrist'), 0] == 150.0 and out[b('right_wrist'), 0] == 160.0
    assert out[b('left_big_toe'), 0] == 310.0   # left_foot_index
    assert out[b('right_heel'), 0] == 300.0
    assert out[b('neck'), 0] == 115.0 and out[b('neck'), 2] == 0.9   # (110 + 120) / 2
    assert out[b('mid_hip'), 0] == 235.0 and out[b('mid_hip'), 2] == 0.4  # the lower conf
    assert out[b('left_small_toe'), 2] == 0.0 and out[b('right_small_toe'), 2] == 0.0


def test_wholebody_feet_and_a_missing_hip():
    kp = np.ones((133, 3))
    kp[COCO_WHOLEBODY.index('left_hip'), 2] = 0.0
    kp[COCO_WHOLEBODY.index('right_small_toe'), 0] = 42.0
    out = to_body25(kp, 'coco_wholebody')
    assert out[BODY25.index('right_small_toe'), 0] == 42.0
    assert out[BODY25.index('mid_hip')].tolist() == [0.0, 0.0, 0.0]


def test_wrong_shape_or_layout_is_refused():
    with pytest.raises(ValueError, match=r'blazepose33 keypoints are \(\.\.\., 33, 3\)'):
        to_body25(np.zeros((17, 3)), 'blazepose33')
    with pytest.raises(ValueError, match='unknown keypoint layout'):
        to_body25(np.zeros((17, 3)), 'openpose')
