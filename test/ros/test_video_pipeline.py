"""Pixels end to end, each node its own process: video_publisher plays a rendered clip as
a camera topic (JPEG on image/compressed: raw 6 MB frames lose many to Fast DDS's
fragmentation, measured 9 of 30 best-effort and 23 of 30 reliable), keypoint_detector
finds both bodies, ingestion pairs them, calibration and fitting run unchanged."""

import time

import numpy as np
import pytest

from test.conftest import render_clip

pytestmark = [pytest.mark.ros, pytest.mark.slow]
FRAMES, RATE = 30, 10.0


def _spin_until(executor, done, timeout):
    deadline = time.time() + timeout
    while not done() and time.time() < deadline:
        executor.spin_once(timeout_sec=0.05)


def test_image_topic_to_fitted_bodies(body_model, tmp_path):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray
    from rclpy.executors import SingleThreadedExecutor

    from mirror_pose_ros.ros import common, convert
    from mirror_pose_ros.ros.processes import start_node, stop_nodes

    scene, _, clip = render_clip(body_model, tmp_path / 'clip.mp4', 3, FRAMES)
    logs = {n: open(tmp_path / f'{n}.log', 'w') for n in (
        'pose_fitting', 'mirror_calibration', 'keypoint_ingestion', 'keypoint_detector',
        'video_publisher')}
    procs = {}
    context = rclpy.Context()
    rclpy.init(context=context)
    probe = rclpy.create_node('video_probe', context=context)
    fitted, detector, ingestion, joints = [], {}, {}, {}

    def on_fit(msg):
        fitted.append((convert.stamp_to_sec(msg.header.stamp), time.time()))
        joints[fitted[-1][0]] = np.array([(p.position.x, p.position.y, p.position.z)
                                          for p in msg.poses])

    def on_diag(msg):
        for s in msg.status:
            if s.name in ('keypoint_detector', 'keypoint_ingestion') and \
                    s.level == common.OK:
                (detector if s.name == 'keypoint_detector' else ingestion).update(
                    {v.key: v.value for v in s.values})
    from geometry_msgs.msg import PolygonStamped
    seen = {'keypoints': [], 'observation': []}
    for topic in seen:
        probe.create_subscription(PolygonStamped, topic, lambda m, t=topic: seen[t].append(
            convert.stamp_to_sec(m.header.stamp)), common.STREAM)
    probe.create_subscription(PoseArray, 'fit/joints3d', on_fit, common.STREAM)
    probe.create_subscription(DiagnosticArray, 'diagnostics', on_diag, 50)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(probe)
    try:
        # Every observation fitted, however loaded the machine (live use skips stale ones).
        procs['pose_fitting'] = start_node('pose_fitting', {
            'shape': 'windows', 'skip_stale': False, 'queue_depth': 50}, logs['pose_fitting'])
        procs['mirror_calibration'] = start_node('mirror_calibration', {
            'image_width': 1920, 'image_height': 1080}, logs['mirror_calibration'])
        procs['keypoint_ingestion'] = start_node('keypoint_ingestion', {},
                                                 logs['keypoint_ingestion'])
        procs['keypoint_detector'] = start_node('keypoint_detector', {},
                                                logs['keypoint_detector'])
        # Ready when the publishers have matched their readers (the graph shows a reader
        # before its writer matched it; on a loaded machine seconds before): keypoints to
        # ingestion and this probe, observation to calibration, fitting and this probe.
        _spin_until(ex, lambda: int(detector.get('subscribers', 0)) >= 2 and
                    int(ingestion.get('subscribers', 0)) >= 3 and
                    probe.count_subscribers('image/compressed') >= 1, 120)
        first = round(time.time() + 2.0, 3)  # frame i stamped first + i / RATE
        procs['video_publisher'] = start_node('video_publisher', {
            'source': str(clip), 'rate': RATE, 'wait_for_subscribers': 1, 'compressed': True,
            'first_stamp': first}, logs['video_publisher'])
        _spin_until(ex, lambda: procs['video_publisher'].poll() is not None, 60)
        # Until the detector has said what it did, and everything it found is fitted.
        _spin_until(ex, lambda: detector.get('frames_in') == str(FRAMES) and
                    int(detector['frames_out']) == len(seen['keypoints']) and
                    len(fitted) >= len(seen['observation']), 30)
        _spin_until(ex, lambda: False, 1.5)  # the last diagnostics
    finally:
        stop_nodes(procs, logs)
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
    latency = np.array([r - s for s, r in fitted]) * 1e3
    print(f'\nvideo pipeline: {FRAMES} frames at {RATE:.0f} fps -> {len(seen["keypoints"])} '
          f'keypoints, {len(seen["observation"])} observations, {len(fitted)} fitted; '
          f'detector {detector}; image-to-fit latency p50 {np.median(latency):.0f} ms, '
          f'p99 {np.percentile(latency, 99):.0f} ms')
    # Every frame the publisher played reached the detector, which processed or dropped it
    # (newest first, never a backlog: how many it drops depends on the load of this shared
    # machine; the publisher skips a frame it could not make ready in time, 3 of 30 under
    # two busy processes, and counts it)
    import re
    played = int(re.search(r'finished: (\d+) frames published, (\d+) skipped',
                           (tmp_path / 'video_publisher.log').read_text()).group(1))
    assert played >= FRAMES * 2 // 3
    assert int(detector['frames_in']) == played
    assert int(detector['frames_out']) + int(detector['dropped']) == played
    # (at least a third processed: a shared machine's load dropped 13 of 30 under a busy
    # neighbour; throughput is tools/bench_detect.py's to measure, not a test's)
    assert len(seen['keypoints']) == int(detector['frames_out']) >= FRAMES // 3
    # Every detected frame paired (both bodies in view throughout) and fitted.
    assert len(seen['observation']) == len(seen['keypoints'])
    assert sorted(s for s, _ in fitted) == seen['observation']
    # The bodies sit on the truth: each fit scored against its own frame's keypoints
    # (through pixels, BlazePose's landmarks: ~30 mm PA-MPJPE on such clips, docs/benchmarks;
    # a swapped or mis-stamped fit is hundreds of mm off).
    from mirror_pose_ros.eval import metrics
    stamps = sorted(joints)
    idx = np.array([int(round((t - first) * RATE)) for t in stamps])
    assert idx.min() >= 0 and idx.max() < FRAMES and len(set(idx)) == len(idx)
    pred = np.stack([joints[t] for t in stamps])
    pa = metrics.pa_mpjpe(pred, scene.kp3d[idx])
    # (the person's place, up to the unobservable scale: a fit of the swapped views sits
    # where the reflection is, and a near-symmetric pose's PA-MPJPE cannot tell)
    place = metrics.scale_aligned_mrpe(pred, scene.kp3d[idx])
    print(f'video pipeline: PA-MPJPE {pa.mean():.1f} mm (median {np.median(pa):.1f}), '
          f'scale-aligned root error median {np.median(place):.0f} mm')
    assert np.median(pa) < 75.0  # (48 mm median, 53 mean when written)
    # (449 mm when written, the swapped views 1937 mm with a PA-MPJPE of 47 mm)
    assert np.median(place) < 900.0


def test_live_command_plays_a_clip_to_fitted_bodies_in_one_process(body_model, tmp_path):
    """`mirror-pose live CLIP --record`: the frames handed to the detector in the process,
    the fits recorded, on the truth; it stops by itself with a summary once the clip was
    played (paced at 10 fps: every frame detected even on a loaded machine is not asked,
    a third at least; throughput is tools/bench_live_video.py's to measure)."""
    import os
    import subprocess
    import sys

    from mirror_pose_ros.eval import metrics
    from test.ros.test_pipeline import _joints_by_stamp
    scene, _, clip = render_clip(body_model, tmp_path / 'clip.mp4', 3, FRAMES)
    mcap = tmp_path / 'live.mcap'
    out = subprocess.run([sys.executable, '-m', 'mirror_pose_ros.cli', 'live', str(clip),
                          '--rate', str(RATE), '--record', str(mcap), '--status-every', '0'],
                         env=dict(os.environ), capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr[-2000:]
    done = [ln for ln in out.stdout.splitlines() if ln.startswith('live: done after')]
    assert done, out.stdout
    import re
    played, late = map(int, re.search(r'in (\d+) \(late (\d+)\)', done[0]).groups())
    assert played + late == FRAMES and played >= FRAMES * 2 // 3, done[0]  # (late: skipped)
    assert 'recorded to' in out.stdout and 'detector stages p50 / p99: wait' in out.stdout
    fits = _joints_by_stamp(mcap)
    assert len(fits) >= FRAMES // 3, out.stdout
    stamps = sorted(fits)
    # frame i is stamped first + i / RATE: the first fitted frame is at most a few in
    idx = np.round((np.array(stamps) - stamps[0]) * RATE).astype(int)
    best = min(range(8), key=lambda k: np.median(metrics.pa_mpjpe(
        np.stack([fits[t] for t in stamps]), scene.kp3d[np.clip(idx + k, 0, FRAMES - 1)])))
    pa = metrics.pa_mpjpe(np.stack([fits[t] for t in stamps]),
                          scene.kp3d[np.clip(idx + best, 0, FRAMES - 1)])
    assert np.median(pa) < 75.0, pa
