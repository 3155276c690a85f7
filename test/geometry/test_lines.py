"""Scene lines (geometry/lines.py) on a rendered gym floor: the seams perpendicular to the
mirror meet at v0, the others give v1 and with it the focal length."""

import cv2
import numpy as np

from mirror_pose_ros.geometry.lines import detect_segments, scene_edges


def test_focal_from_the_floor_seams_of_a_render(rendered_frame):
    scene, bgr = rendered_frame
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    v0 = scene.K @ scene.plane_normal             # the mirror normal's vanishing point
    edges, info = scene_edges(rgb, v0)
    true = scene.K[0, 0]
    assert abs(info['focal_px'] / true - 1) < 0.03
    assert info['perpendicular'] >= 10 and info['parallel'] >= 10
    # The 'perpendicular' segments do point at v0 (within 3 px at their ends).
    a, b = edges['perpendicular'][:, 0], edges['perpendicular'][:, 1]
    p = v0[:2] / v0[2]
    d, e = b - a, p - a
    cross = np.abs(d[:, 0] * e[:, 1] - d[:, 1] * e[:, 0]) / np.linalg.norm(d, axis=1)
    assert np.median(cross) < 3.0


def test_no_lines_no_focal_and_boxes_masked(rendered_frame):
    scene, bgr = rendered_frame
    blank = np.full((1080, 1920, 3), 128, np.uint8)
    edges, info = scene_edges(blank, scene.K @ scene.plane_normal)
    assert info['focal_px'] is None and info['segments'] == 0
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    everything = detect_segments(rgb)
    assert len(everything) > 50
    assert len(detect_segments(rgb, boxes=[(0, 0, 1920, 1080)])) == 0
