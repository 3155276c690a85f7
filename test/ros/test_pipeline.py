"""The nodes as separate processes exchanging real messages over DDS (loopback only)."""

import os
import subprocess
import sys
import time

import numpy as np
import pytest

from mirror_pose_ros.ros.demo import run_demo

pytestmark = pytest.mark.ros


@pytest.fixture(scope='module')
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp('demo')
    # 10 fps and a deep queue: every frame is fitted even on a loaded machine (the
    # throughput at 30 fps is measured by tools/bench_pipeline.py, not here).
    return out, run_demo(out, seed=3, frames=30, rate=10.0, log=lambda m: None,
                         queue_depth=50, skip_stale=False)


def test_pipeline_end_to_end_and_mcap_readback(demo):
    out, report = demo
    assert report['frames_in'] == 30 and report['frames_out'] == 30
    # Steady state = frames stamped 1 s or more after the first: 20 of the 30 at 10 fps.
    assert report['frames_out_steady'] == 20
    counts = report['mcap_messages']
    assert counts['/observation'] == 30 and counts['/fit/smpl'] == 30
    assert counts['/fit/joints3d'] == 30 and counts['/camera_info'] >= 1
    assert counts['/tf'] == 30  # one pair's body frame too (body_b0, msg_docs/humans_bodies.md)
    # The live path (focal from the mirror edges, normal from the incremental v0, each
    # frame warm-started from the last) within 10% (+1 mm) of the same clip fitted offline
    # as the bench's reflect-seq row's passes do (15.7 / 12.1 vs 15.8 / 12.1 mm when
    # written); the offline smoothing after them, which looks ahead, lower still (17.4 /
    # 12.0 live, 15.5 / 11.9 passes, 12.3 / 9.2 smoothed at 2026-12-24)
    assert report['offline_passes_mpjpe_mm'] < 30.0
    assert report['mpjpe_mm'] <= 1.1 * report['offline_passes_mpjpe_mm'] + 1.0
    assert report['pa_mpjpe_mm'] <= 1.1 * report['offline_passes_pa_mpjpe_mm'] + 1.0
    assert report['offline_mpjpe_mm'] < report['offline_passes_mpjpe_mm']
    assert report['normal_err_deg'] < 3.0 and report['focal_err_pct'] < 3.0
    # The capture refitted offline (mirror-pose fit capture.mcap, the live calibration's
    # camera): every frame, the offline fit's scale-free error, and one scale for the whole
    # clip where the live stream rescaled at its shape lock (scale-aligned MRPE 24.0 vs
    # live 76.6 mm when written).
    assert report['refit_frames'] == 30
    assert report['refit_pa_mpjpe_mm'] <= 1.1 * report['offline_pa_mpjpe_mm'] + 1.0
    assert report['refit_mrpe_scaled_mm'] < 0.6 * report['mrpe_scaled_mm']
    # rosbags reads the same file (rosbag2-style MCAP: ros2msg schemas, cdr).
    from rosbags.highlevel import AnyReader
    from pathlib import Path
    with AnyReader([Path(report['mcap'])]) as reader:
        seen, shapes = {}, []
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            seen[conn.topic] = seen.get(conn.topic, 0) + 1
            if conn.topic == '/fit/smpl':
                assert len(msg.name) == 170 and msg.name[0] == 'betas_0'
            if conn.topic == '/diagnostics':
                for st in msg.status:
                    kv = {v.key: v.value for v in st.values}
                    if 'shape' in kv:
                        shapes.append((kv['shape'], float(kv['stature_m'])))
    assert seen == counts
    # Every fitted frame says whether its scale is provisional: 'learning' (the shape
    # windows' running beta) until the worker's shape pass over the first 15 frames is
    # adopted, at the first frame stamped 0.3 s after the 15th (frame 17 at 10 fps; with
    # skip_stale off the stream waits for it there), then 'locked' at one stature.
    states = [a for a, _ in shapes]
    n = states.index('locked')
    assert len(shapes) == 30 and n == 17
    assert states == ['learning'] * n + ['locked'] * (30 - n)
    assert len({b for a, b in shapes[n:]}) == 1 and 1.4 < shapes[-1][1] < 2.1
    # ... which the demo reports (and prints: 'shape: locked from 1.70 s in, stature ...')
    assert report['shape'] == 'locked' and report['stature_m'] == shapes[-1][1]
    assert report['shape_locked_after_s'] == pytest.approx(1.7, abs=1e-3)
    assert abs(report['stature_m'] - report['stature_true_m']) < 0.15


def _spin_until(executor, done, timeout):
    """Spin until done() is true or timeout seconds pass."""
    deadline = time.time() + timeout
    while not done() and time.time() < deadline:
        executor.spin_once(timeout_sec=0.1)


def _publisher_node():
    import rclpy
    context = rclpy.Context()
    rclpy.init(context=context)
    return context, rclpy.create_node('fault_injector', context=context)


def test_ingestion_survives_bad_keypoint_messages(tmp_path):
    """Wrong point counts, NaN, one person, three people, repeated stamps: warned, skipped,
    and the node keeps publishing good frames."""
    import rclpy
    from geometry_msgs.msg import PolygonStamped
    from rclpy.executors import SingleThreadedExecutor

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.ros import common, convert
    from mirror_pose_ros.synth.scene import make_scene

    scene = make_scene(load_body_model(), np.random.default_rng(1), frames=10)
    proc = subprocess.Popen([sys.executable, '-m', 'mirror_pose_ros.ros.keypoint_ingestion'],
                            env=dict(os.environ), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    context, node = _publisher_node()
    try:
        got = []
        node.create_subscription(PolygonStamped, 'observation', lambda m: got.append(m),
                                 common.STREAM)
        warnings, values = _diagnostics(node)
        pub = node.create_publisher(PolygonStamped, 'keypoints', common.STREAM)
        ex = SingleThreadedExecutor(context=context)
        ex.add_node(node)
        _spin_until(ex, lambda: pub.get_subscription_count() >= 1, 30)
        time.sleep(0.5)
        t = 100.0
        for i in range(4):  # good frames first: the node accumulates the mirror's v0
            t += 0.1
            pub.publish(convert.people_to_polygon([scene.kp2d[i], scene.mirror_kp2d[i]],
                                                  convert.sec_to_stamp(t)))
        nan = scene.kp2d[5].copy()
        nan[2, 0] = np.nan
        bad = [
            [scene.kp2d[4][:24]],                       # wrong number of points
            [nan, scene.mirror_kp2d[5]],                # NaN
            [scene.kp2d[6]],                            # one person only
        ]
        for people in bad:
            t += 0.1
            pub.publish(convert.people_to_polygon(people, convert.sec_to_stamp(t)))
        pub.publish(convert.people_to_polygon([scene.kp2d[7], scene.mirror_kp2d[7]],
                                              convert.sec_to_stamp(100.4)))  # out of order
        pub.publish(convert.people_to_polygon(
            [np.zeros((25, 3)), scene.mirror_kp2d[8], scene.kp2d[8]],
            convert.sec_to_stamp(t + 1)))  # three people (one empty), reflection first
        _spin_until(ex, lambda: len(got) >= 5, 15)
        # 400 people (10,000 points: pairing them all once blocked the node for 35 s), an
        # hour ahead of the clock (it once refused every later frame), a confidence of 2
        # (clamped to 1 and counted: detectors write a little over 1).
        pub.publish(convert.people_to_polygon([scene.kp2d[4]] * 400,
                                              convert.sec_to_stamp(t + 1.1)))
        pub.publish(convert.people_to_polygon([scene.kp2d[9], scene.mirror_kp2d[9]],
                                              convert.sec_to_stamp(time.time() + 3600)))
        over = scene.kp2d[9].copy()
        over[0, 2] = 2.0
        pub.publish(convert.people_to_polygon([over, scene.mirror_kp2d[9]],
                                              convert.sec_to_stamp(t + 1.2)))
        pub.publish(convert.people_to_polygon([scene.kp2d[9], scene.mirror_kp2d[9]],
                                              convert.sec_to_stamp(t + 1.3)))
        _spin_until(ex, lambda: len(got) >= 7 and 'repaired confidence > 1' in values, 15)
        assert proc.poll() is None, 'the node must keep running'
        # Four good frames, the three-person one, the repaired one and the last, in the
        # right roles.
        assert len(got) == 7, warnings
        three = convert.msg_to_observation(got[-3], (1920, 1080))
        vis = three.real[:, 2] > 0
        assert np.allclose(three.real[vis, :2], scene.kp2d[8][vis, :2], atol=1e-3)
        repaired = convert.msg_to_observation(got[-2], (1920, 1080))
        assert repaired.real[0, 2] == pytest.approx(1.0)
        assert values['repaired confidence > 1'] == '1'
        text = ' | '.join(warnings)
        for expected in ('whole number', 'NaN', 'need the person and the reflection',
                         'not after the previous', 'more than max_people',
                         'ahead of the clock'):
            assert expected in text
    finally:
        proc.send_signal(2)
        proc.wait(timeout=15)
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_fitting_ignores_zero_focal_camera_info():
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import CameraInfo

    from mirror_pose_ros.ros import common

    proc = subprocess.Popen([sys.executable, '-m', 'mirror_pose_ros.ros.pose_fitting'],
                            env=dict(os.environ), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    context, node = _publisher_node()
    try:
        warnings, _ = _diagnostics(node)
        pub = node.create_publisher(CameraInfo, 'camera_info', common.LATCHED)
        ex = SingleThreadedExecutor(context=context)
        ex.add_node(node)
        # Both directions matched (camera_info in, diagnostics out), or the warning can be
        # published before our subscription hears it (seen once on a loaded machine).
        _spin_until(ex, lambda: pub.get_subscription_count() >= 1 and
                    node.count_publishers('diagnostics') >= 1, 40)
        pub.publish(CameraInfo(width=1920, height=1080, k=[0.0] * 9))
        _spin_until(ex, lambda: any('camera_info ignored' in w for w in warnings), 30)
        assert any('camera_info ignored' in w for w in warnings), warnings
        assert proc.poll() is None
    finally:
        proc.send_signal(2)
        proc.wait(timeout=15)
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def _joints_by_stamp(path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out = {}
    with open(path, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=['/fit/joints3d']):
            t = round(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, 6)
            out[t] = np.array([(p.position.x, p.position.y, p.position.z) for p in msg.poses])
    return out


@pytest.mark.parametrize('mode', ['timed', 'lockstep'])
def test_replaying_recorded_inputs_reproduces_the_outputs(demo, tmp_path, mode):
    """The recorded inputs (observation, camera_info, mirror/plane) played back through a
    fresh fitting node (stale-frame skipping off, as for any replay that must reproduce)
    give the recorded outputs again: at the recorded timing with a deep queue, or in
    lockstep (each observation once the fitting node answered the last: as fast as it
    keeps up) with a queue of one observation."""
    out, report = demo
    env = dict(os.environ)
    replay = tmp_path / 'replay.mcap'
    # timed: a queue deep enough for any backlog; lockstep: a queue of 1, which plain
    # as-fast-as-possible playback overflows (2 of 30 frames fitted), and lockstep never does.
    fitting_params = ['-p', 'skip_stale:=false', '-p',
                      'queue_depth:=50' if mode == 'timed' else 'queue_depth:=1']
    player_params = ['-p', 'lockstep:=true'] if mode == 'lockstep' else []
    cmds = {
        'recorder': [sys.executable, '-m', 'mirror_pose_ros.ros.mcap_recorder', '--ros-args',
                     '-p', f'output:={replay}', '-p', 'topics:=["fit/joints3d"]'],
        'fitting': [sys.executable, '-m', 'mirror_pose_ros.ros.pose_fitting', '--ros-args',
                    *fitting_params],
    }
    procs = {k: subprocess.Popen(v, env=env, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL) for k, v in cmds.items()}
    import rclpy
    from geometry_msgs.msg import PoseArray
    from rclpy.executors import SingleThreadedExecutor

    from mirror_pose_ros.ros import common
    context, probe = _publisher_node()
    seen = []
    probe.create_subscription(PoseArray, 'fit/joints3d', seen.append, common.STREAM)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(probe)
    player = None
    try:
        # Ready: the fitting node subscribes to observation once its model is loaded, and
        # the recorder (and this probe) to its output. The graph shows a subscription before
        # the fitting node's publisher has matched it (a fresh clone's run lost the first
        # output once): the player's start_delay gives the matching 2 s.
        _spin_until(ex, lambda: probe.count_subscribers('observation') >= 1 and
                    probe.count_subscribers('fit/joints3d') >= 2, 60)
        player = subprocess.Popen([sys.executable, '-m', 'mirror_pose_ros.ros.mcap_player',
                                   '--ros-args', '-p', f'input:={report["mcap"]}', '-p',
                                   'start_delay:=2.0', *player_params], env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        _spin_until(ex, lambda: len(seen) >= 30, 60)  # every output, as the recorder sees
        _spin_until(ex, lambda: False, 0.5)           # them; its last write
    finally:
        if player is not None:
            player.send_signal(2)
            player.wait(timeout=15)
        for name in ('recorder', 'fitting'):
            procs[name].send_signal(2)
            procs[name].wait(timeout=15)
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
    original = _joints_by_stamp(report['mcap'])
    replayed = _joints_by_stamp(replay)
    common = sorted(set(original) & set(replayed))
    assert len(common) == len(original) == 30
    diff = np.array([np.abs(original[t] - replayed[t]).max() for t in common])
    # Same inputs, same order, same warm-start path, and calibration updates applied at
    # stamped frame boundaries (not on arrival): equal to float32 round-off throughout.
    assert diff[:8].max() < 1e-3, diff
    assert diff.max() < 1e-3, diff
    # ... and those outputs are bodies on the truth (the i-th observation is frame i)
    from mirror_pose_ros.eval import metrics
    from mirror_pose_ros.ros.demo_report import observation_stamps
    frame_of = {round(t, 6): i for i, t in enumerate(observation_stamps(report['mcap']))}
    kp3d = np.load(out / 'clip' / 'gt.npz')['kp3d']
    pa = metrics.pa_mpjpe(np.stack([replayed[t] for t in common]),
                          kp3d[[frame_of[t] for t in common]])
    assert pa.mean() < 30.0  # (12.6 mm: the demo's)


def test_fitting_node_restarted_mid_stream_resumes_from_latched_calibration():
    """Kill the fitting node mid-stream and start it again: the latched camera_info and
    mirror/plane reach the new process and outputs resume."""
    import rclpy
    from geometry_msgs.msg import PolygonStamped
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.ros import common, convert
    from mirror_pose_ros.synth.scene import make_scene

    scene = make_scene(load_body_model(), np.random.default_rng(2), frames=24)
    env = dict(os.environ)
    fit_cmd = [sys.executable, '-m', 'mirror_pose_ros.ros.pose_fitting', '--ros-args', '-p',
               'queue_depth:=50', '-p', 'skip_stale:=false']
    cal = subprocess.Popen([sys.executable, '-m', 'mirror_pose_ros.ros.mirror_calibration',
                            '--ros-args', '-p', f'focal:={scene.K[0, 0]}'], env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    fit = subprocess.Popen(fit_cmd, env=env, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    context, node = _publisher_node()
    try:
        outputs = []
        node.create_subscription(JointState, 'fit/smpl', lambda m: outputs.append(
            convert.stamp_to_sec(m.header.stamp)), common.STREAM)
        pub = node.create_publisher(PolygonStamped, 'observation', common.STREAM)
        ex = SingleThreadedExecutor(context=context)
        ex.add_node(node)

        def wait_for_subscribers(count):
            _spin_until(ex, lambda: pub.get_subscription_count() >= count, 40)

        def stream(frames):
            for t in frames:
                pub.publish(convert.people_to_polygon(
                    [scene.kp2d[t], scene.mirror_kp2d[t]], convert.sec_to_stamp(50 + t / 10)))
                end = time.time() + 0.1
                while time.time() < end:
                    ex.spin_once(timeout_sec=0.02)

        def settle(expected):
            _spin_until(ex, lambda: len(outputs) >= expected, 30)

        wait_for_subscribers(2)  # calibration and fitting
        time.sleep(1.0)
        stream(range(12))
        settle(12)
        first = len(outputs)
        fit.send_signal(2)
        fit.wait(timeout=15)
        fit = subprocess.Popen(fit_cmd, env=env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
        wait_for_subscribers(2)
        time.sleep(1.0)
        stream(range(12, 24))
        settle(first + 12)
        assert first == 12
        assert len(outputs) - first == 12, 'the restarted node fits every new frame'
        assert cal.poll() is None
    finally:
        for proc in (fit, cal):
            proc.send_signal(2)
            proc.wait(timeout=15)
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_folder_source_keeps_its_schedule_when_the_timer_is_late(tmp_path):
    """A late timer tick publishes every frame that fell due, with scheduled stamps
    t0 + i / rate, instead of letting all later stamps drift behind the clock."""
    import rclpy
    from rclpy.parameter import Parameter

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.ros import convert
    from mirror_pose_ros.ros.keypoint_ingestion import KeypointIngestion
    from mirror_pose_ros.synth.scene import make_scene
    from mirror_pose_ros.synth.write import write_scene

    folder = write_scene(make_scene(load_body_model(), np.random.default_rng(2), frames=8),
                         tmp_path / 'clip')
    context = rclpy.Context()
    rclpy.init(context=context)
    node = KeypointIngestion(context=context, parameter_overrides=[
        Parameter('source', value='folder'), Parameter('folder', value=str(folder)),
        Parameter('rate', value=30.0), Parameter('wait_for_subscribers', value=0)])
    try:
        stamps = []
        real_publish = node.pub.publish
        node.pub.publish = lambda msg: (stamps.append(convert.stamp_to_sec(msg.header.stamp)),
                                        real_publish(msg))
        node.publish_next()              # the first tick starts the clock: frame 0
        assert node.published == 1
        node.schedule.t0 -= 0.1          # 100 ms later: frames 1, 2, 3 are due too
        node.publish_next()
        assert node.published == 4
        node.publish_next()              # nothing new is due yet
        assert node.published == 4
        assert np.allclose(np.diff(stamps[1:]), 1 / 30.0, atol=1e-6)  # (t0 was moved)
        node.schedule.t0 -= 1.0          # long overdue: the rest, then the timer stops
        node.publish_next()
        assert node.published == 8 and node.timer.is_canceled()
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_fitting_mesh_marker_holds_the_model_triangles(body_model):
    """The serialized mesh marker: one TRIANGLE_LIST whose corners are the body model's
    vertices at the published faces (a 4000-face subset), in order."""
    import torch
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import Marker, MarkerArray

    from mirror_pose_ros.ros import convert
    from mirror_pose_ros.ros.markers import MeshMarker
    from mirror_pose_ros.types import BodyParams

    node = MeshMarker(body_model, 4000)
    params = BodyParams(betas=np.zeros(10), body_pose=np.full(69, 0.1),
                        global_orient=np.array([np.pi, 0, 0]),
                        transl=np.array([0.1, -0.2, 3.0]))
    data = node.serialize(2, params, (0.2, 0.8, 0.2), convert.sec_to_stamp(4.0),
                          'camera_optical')
    (m,) = deserialize_message(data, MarkerArray).markers
    with torch.no_grad():
        v = body_model(betas=torch.zeros(1, 10), body_pose=torch.full((1, 69), 0.1),
                       global_orient=torch.tensor([[np.pi, 0.0, 0.0]]),
                       transl=torch.tensor([[0.1, -0.2, 3.0]]),
                       return_vertices=True).vertices[0].numpy()
    faces = body_model.faces.numpy()
    assert m.type == Marker.TRIANGLE_LIST and m.header.stamp.sec == 4
    assert len(node.faces) == len(faces[::len(faces) // 4000])
    assert len(m.points) == 3 * len(node.faces)
    corners = np.array([(p.x, p.y, p.z) for p in m.points[-3:]])
    assert np.allclose(corners, v[node.faces[-1]], atol=1e-6)
    assert 2.0 < np.mean([p.z for p in m.points]) < 4.0  # 3 m in front of the camera


def test_composed_pipeline_fits_the_stream(tmp_path, body_model):
    """`mirror-pose pipeline` (all nodes in one process, multi-threaded executor) on a
    30-frame clip at 10 fps: the recorder's MCAP holds the 30 observations and a fit for
    at least 20 of them (27-30 here; stale frames after the cold start or a machine stall
    are skipped by design; with the default 5 ms GIL switch interval one fit took 2-3 s and
    1 of 30 came out)."""
    from mirror_pose_ros.ros.demo import mcap_counts
    from mirror_pose_ros.synth.scene import make_scene
    from mirror_pose_ros.synth.write import write_scene

    scene = make_scene(body_model, np.random.default_rng(1), frames=30)
    annots = write_scene(scene, tmp_path / 'clip')
    mcap = tmp_path / 'composed.mcap'
    log = tmp_path / 'pipeline.log'
    _play_folder(annots, mcap, log)
    assert 'pipeline: 30 observations published from' in log.read_text()
    counts = mcap_counts(mcap)
    assert counts['/observation'] == 30, log.read_text()[-2000:]
    assert counts.get('/fit/joints3d', 0) >= 20, log.read_text()[-2000:]
    # The fitted bodies against the truth: the i-th recorded observation is frame i.
    from mirror_pose_ros.eval import metrics
    from mirror_pose_ros.ros.demo_report import observation_stamps
    frame_of = {round(t, 6): i for i, t in enumerate(observation_stamps(mcap))}
    fits = _joints_by_stamp(mcap)
    stamps = sorted(fits)
    assert all(t in frame_of for t in stamps)
    pa = metrics.pa_mpjpe(np.stack([fits[t] for t in stamps]),
                          scene.kp3d[[frame_of[t] for t in stamps]])
    assert pa.mean() < 30.0, pa  # (keypoints in: ~12 mm, the demo's)


def test_composed_pipeline_pairs_an_id_less_crowd_folder(tmp_path, body_model):
    """`mirror-pose pipeline --folder` on three people and their reflections without ids,
    shuffled: every frame's observation carries the three pairs (51-point blocks), not
    one pair of 50 points, and each pair keeps its track over the clip."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from mirror_pose_ros.io.observations import decode
    from mirror_pose_ros.synth.crowd import make_crowd
    from mirror_pose_ros.synth.scene import NoiseConfig
    from test.test_offline import _crowd_folder
    crowd = make_crowd(body_model, np.random.default_rng(4), people=3, frames=12,
                       noise=NoiseConfig(hidden_drop=0.0))
    _crowd_folder(crowd, tmp_path / 'annots', 'easymocap', np.random.default_rng(0))
    mcap = tmp_path / 'crowd.mcap'
    _play_folder(tmp_path / 'annots', mcap, tmp_path / 'pipeline.log')
    tracks = []
    with open(mcap, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=['/observation']):
            pts = np.array([(p.x, p.y, p.z) for p in msg.polygon.points])
            assert len(pts) == 3 * 51
            tracks.append(sorted(e.track for e in decode(pts) if e.kind == 'pair'))
    assert tracks == [[0, 1, 2]] * 12


def _play_folder(folder, mcap, log):
    """`mirror-pose pipeline --folder FOLDER --rate 10 --record MCAP`, which stops by itself
    once the folder was played and its fits are out."""
    with open(log, 'w') as fh:
        proc = subprocess.Popen([sys.executable, '-m', 'mirror_pose_ros.cli', 'pipeline',
                                 '--folder', str(folder), '--rate', '10', '--record',
                                 str(mcap)], env=dict(os.environ), stdout=fh,
                                stderr=subprocess.STDOUT)
        try:
            proc.wait(timeout=120)
        finally:
            if proc.poll() is None:
                proc.send_signal(2)
                proc.wait(timeout=20)
    assert proc.returncode == 0, log.read_text()[-2000:]


def _diagnostics(node):
    """([every status message], {the ingestion's last 'ingesting' values}), filled as
    ``node`` receives diagnostics."""
    from diagnostic_msgs.msg import DiagnosticArray
    warnings, values = [], {}

    def on_diag(m):
        warnings.extend(s.message for s in m.status)
        values.update({v.key: v.value for s in m.status if s.message == 'ingesting'
                       for v in s.values})
    node.create_subscription(DiagnosticArray, 'diagnostics', on_diag, 50)
    return warnings, values
