"""Captures (MCAP as mcap_recorder writes them) read back and refitted offline."""

import json
import subprocess
import sys

import numpy as np
import pytest

from mirror_pose_ros.io.annotations import read_folder
from mirror_pose_ros.io.capture import capture_to_annotations, read_capture

pytestmark = pytest.mark.ros


def _mcap_writer(fh):
    """A started MCAP writer on ``fh`` (rosbag2-style: ros2msg schemas, cdr) and its
    /observation and /camera_info channels {topic: id}."""
    from geometry_msgs.msg import PolygonStamped
    from mcap.writer import Writer
    from sensor_msgs.msg import CameraInfo

    from mirror_pose_ros.ros.msgdefs import message_definition
    writer = Writer(fh)
    writer.start(profile='ros2', library='test')
    channels = {}
    for topic, cls in (('/observation', PolygonStamped), ('/camera_info', CameraInfo)):
        name = f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}'
        schema = writer.register_schema(name=name, encoding='ros2msg',
                                        data=message_definition(name).encode())
        channels[topic] = writer.register_channel(topic=topic, message_encoding='cdr',
                                                  schema_id=schema)
    return writer, channels


def _write_entries(path, K, image_size, frames):
    """A capture of a crowd's stream: the camera, then one /observation of tracked entries
    (:class:`~mirror_pose_ros.io.observations.Entry`) per frame of ``frames``, at 30 fps."""
    from rclpy.serialization import serialize_message

    from mirror_pose_ros.ros import convert
    from mirror_pose_ros.types import Camera
    with open(path, 'wb') as fh:
        writer, channels = _mcap_writer(fh)
        writer.add_message(channels['/camera_info'], log_time=0, publish_time=0,
                           data=serialize_message(convert.camera_to_msg(
                               Camera(K), image_size, convert.sec_to_stamp(100.0))))
        for t, entries in enumerate(frames):
            ns = int((100.0 + t / 30) * 1e9)
            writer.add_message(channels['/observation'], log_time=ns, publish_time=ns,
                               data=serialize_message(convert.entries_to_msg(
                                   entries, convert.sec_to_stamp(100.0 + t / 30))))
        writer.finish()
    return path


def _write_capture(path, scene, extra=(), flush_every=None):
    """A rosbag2-style MCAP (ros2msg schemas, cdr) of a scene's observations and its camera,
    serialized by rclpy as the recorder receives them; ``extra``: (stamp s, people list)
    observations written after the scene's (bad or duplicated ones). ``flush_every``: a
    chunk every this many observations and no summary, as a killed recorder leaves it."""
    from rclpy.serialization import serialize_message

    from mirror_pose_ros.ros import convert
    from mirror_pose_ros.types import Camera

    ends = []  # file size after each flush
    with open(path, 'wb') as fh:
        writer, channels = _mcap_writer(fh)

        def put(topic, msg, t):
            ns = int(t * 1e9)
            writer.add_message(channels[topic], log_time=ns, publish_time=ns,
                               data=serialize_message(msg))
        # A first, wrong camera, then the calibration's final one: the last one counts.
        wrong = Camera(scene.K * np.array([[2.0], [2.0], [1.0]]))
        put('/camera_info', convert.camera_to_msg(wrong, scene.image_size,
                                                  convert.sec_to_stamp(100.0)), 100.0)
        put('/camera_info', convert.camera_to_msg(Camera(scene.K), scene.image_size,
                                                  convert.sec_to_stamp(100.1)), 100.1)
        order = list(range(scene.frames))
        order[2], order[3] = order[3], order[2]  # out of order on the wire
        for i, t in enumerate(order):
            stamp = 100.0 + t / 30.0
            put('/observation', convert.people_to_polygon(
                [scene.kp2d[t], scene.mirror_kp2d[t]], convert.sec_to_stamp(stamp)), stamp)
            if flush_every and (i + 1) % flush_every == 0:
                writer.flush()
                ends.append(fh.tell())
        for stamp, people in extra:
            put('/observation', convert.people_to_polygon(
                people, convert.sec_to_stamp(stamp)), stamp)
        if flush_every:
            return path, ends
        writer.finish()
    return path


@pytest.fixture(scope='module')
def scene(body_model):
    from mirror_pose_ros.synth.scene import make_scene
    return make_scene(body_model, np.random.default_rng(4), frames=12)


def test_read_capture_orders_dedupes_and_skips_bad_messages(tmp_path, scene):
    kp = scene.kp2d
    nan = kp[0].copy()
    nan[3, 0] = np.nan
    path = _write_capture(tmp_path / 'c.mcap', scene, extra=[
        (100.0 + 5 / 30.0, [kp[9], scene.mirror_kp2d[9]]),     # a repeated stamp
        (101.0, [kp[0], kp[1], kp[2]]),                         # three people
        (101.1, [nan, scene.mirror_kp2d[0]])])                  # NaN
    cap = read_capture(path)
    assert len(cap['stamps']) == 12 and np.all(np.diff(cap['stamps']) > 0)
    np.testing.assert_allclose(cap['stamps'][3], 100.1, atol=1e-6)
    # Frame order restored, the first message of a stamp kept (frame 5, not 9's keypoints).
    np.testing.assert_allclose(cap['real'], scene.kp2d, atol=1e-4)  # float32 on the wire
    np.testing.assert_allclose(cap['mirror'], scene.mirror_kp2d, atol=1e-4)
    reasons = sorted(r for _, r in cap['skipped'])
    assert reasons == ['75 points, not two BODY_25 people', 'duplicate stamp',
                       'keypoints contain NaN or inf']
    np.testing.assert_allclose(cap['K'], scene.K)  # the last camera_info
    assert cap['image_size'] == tuple(scene.image_size)


def test_capture_to_annotations_round_trip(tmp_path, scene):
    cap = capture_to_annotations(_write_capture(tmp_path / 'c.mcap', scene), tmp_path / 'a')
    frames, errors = read_folder(cap['folder'])
    assert not errors and [f.name for f in frames] == [f'{i:06d}' for i in range(12)]
    for t, fr in enumerate(frames):
        assert [p.person_id for p in fr.people] == [0, 1]
        np.testing.assert_allclose(fr.people[1].keypoints, scene.mirror_kp2d[t], atol=1e-4)
        np.testing.assert_allclose(fr.K, scene.K)
    stamp = json.load(open(cap['folder'] / '000007.json'))['stamp']
    assert stamp == pytest.approx(100.0 + 7 / 30.0, abs=1e-6)


def test_a_capture_cut_short_is_read_to_its_last_complete_chunk(tmp_path, scene):
    """A recorder killed mid-chunk leaves no summary or index and a half-written last chunk:
    the seeking reader (and so rosbags) reads nothing; the capture reader recovers every
    complete chunk."""
    from mcap.reader import make_reader

    # Chunks of 5 observations: 10 of the 12 written when the recorder was killed.
    path, ends = _write_capture(tmp_path / 'killed.mcap', scene, flush_every=5)
    from mcap.exceptions import McapError
    with pytest.raises(McapError):
        with open(path, 'rb') as fh:
            list(make_reader(fh).iter_messages())
    cap = read_capture(path)
    assert cap['truncated'] and len(cap['stamps']) == 10
    data = path.read_bytes()
    path.write_bytes(data[:(ends[0] + ends[1]) // 2])  # the second chunk half written
    cap = read_capture(path)
    assert cap['truncated'] and len(cap['stamps']) == 5
    np.testing.assert_allclose(cap['real'][:2], scene.kp2d[:2], atol=1e-4)
    whole = read_capture(_write_capture(tmp_path / 'whole.mcap', scene))
    assert not whole['truncated'] and len(whole['stamps']) == 12


def test_read_capture_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match='no such capture'):
        read_capture(tmp_path / 'missing.mcap')
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'not an mcap file at all')
    with pytest.raises(ValueError, match='not a readable MCAP'):
        read_capture(junk)


def test_cli_fit_refits_a_capture(tmp_path, scene):
    """`mirror-pose fit capture.mcap`: the observations fitted offline with the recorded
    camera taken as known, scored against the scene's ground truth."""
    from mirror_pose_ros.eval import metrics

    path = _write_capture(tmp_path / 'c.mcap', scene)
    out = tmp_path / 'fit'
    cmd = [sys.executable, '-m', 'mirror_pose_ros.cli', 'fit', str(path), '--out', str(out),
           '--quiet']
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert '12 observations (0 skipped)' in run.stderr
    summary = json.load(open(out / 'summary.json'))
    assert summary['frames_fitted'] == 12 and summary['focal_source'] == 'given'
    assert summary['focal_px'] == pytest.approx(scene.K[0, 0])
    pred = np.stack([np.asarray(json.load(open(out / 'keypoints3d' / f'{t:06d}.json'))[0][
        'keypoints3d'])[:, :3] for t in range(12)])
    # Scale-free pose error of the bench's reflect-seq is 11-21 mm on seeds 0-7.
    assert metrics.pa_mpjpe(pred, scene.kp3d).mean() < 30.0
    bad = subprocess.run(cmd[:4] + [str(tmp_path / 'none.mcap'), '--out', str(out)],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and 'no such capture file' in bad.stderr


def test_a_capture_of_several_people_is_refitted_body_by_body(tmp_path, body_model):
    """A crowd's stream as the fitting node receives it (tracked entries, 3 people) in a
    capture: each track's pair is written as personIDs 2k and 2k + 1 of one slot k (the
    first track's 0 and 1), and `fit` fits all three."""
    from mirror_pose_ros.detect.pairing import RoleTracker
    from mirror_pose_ros.io.observations import Entry
    from mirror_pose_ros.offline import fit_folder, FitOptions
    from mirror_pose_ros.synth.crowd import make_crowd
    from mirror_pose_ros.synth.scene import NoiseConfig
    crowd = make_crowd(body_model, np.random.default_rng(2), people=3, frames=24,
                       noise=NoiseConfig(hidden_drop=0.0))
    tracker, tracks, frames = RoleTracker(), [], []
    for dets in crowd.frames:
        pairs = tracker.update(dets)
        tracks.append(sorted(p.real_track for p in pairs))
        frames.append([Entry(p.real_track, 'pair', dets[p.real], p.mirror_kp) for p in pairs])
    path = _write_entries(tmp_path / 'crowd.mcap', crowd.scene.K, crowd.scene.image_size,
                          frames)
    cap = capture_to_annotations(path, tmp_path / 'annots')
    assert len({tid for ids in tracks for tid in ids}) == 3
    assert sorted(cap['slots'].values()) == [0, 1, 2]
    assert cap['slots'][tracks[0][0]] == 0
    frames, errors = read_folder(tmp_path / 'annots')
    assert not errors and len(frames) == len(tracks)
    for t, fr in enumerate(frames):
        ids = sorted(p.person_id for p in fr.people)
        assert ids == sorted(i for tid in tracks[t] for i in (
            2 * cap['slots'][tid], 2 * cap['slots'][tid] + 1))
    summary = fit_folder(tmp_path / 'annots', tmp_path / 'run', body_model,
                         FitOptions(K=crowd.scene.K), progress=False)
    assert set(summary['bodies']) == {'0', '1', '2'}
    assert set(summary['scene_statures_m']) == {'0', '1', '2'}


def test_a_track_keeps_its_slot_when_the_first_one_leaves(tmp_path):
    """Hand-built tracks: 5 is in frames 0-9, 7 in 0-19, 9 comes at frame 12. 7 stays in
    slot 1 (ids 2, 3) throughout; 9 takes the freed slot 0. (Before, slot 0 was each frame's
    lowest track: from frame 10 on 7 moved to ids 0, 1, one person in two slots.)"""
    from mirror_pose_ros.io.observations import Entry
    rng = np.random.default_rng(0)

    def body(x):  # 25 points round x, confidence 0.9
        kp = np.column_stack([x + rng.uniform(0, 50, 25), rng.uniform(100, 400, 25),
                              np.full(25, 0.9)])
        return kp, kp + [300.0, 0.0, 0.0]
    present = {5: range(0, 10), 7: range(0, 20), 9: range(12, 20)}
    x_of = {5: 100.0, 7: 500.0, 9: 900.0}
    written, frames = {}, []
    for t in range(20):
        frames.append([])
        for track in (tr for tr, when in present.items() if t in when):
            real, mirror = body(x_of[track])
            written[t, track] = real
            frames[-1].append(Entry(track, 'pair', real, mirror))
    K = np.array([[1500.0, 0, 960], [0, 1500.0, 540], [0, 0, 1]])
    path = _write_entries(tmp_path / 'c.mcap', K, (1920, 1080), frames)
    cap = capture_to_annotations(path, tmp_path / 'annots')
    assert cap['slots'] == {5: 0, 7: 1, 9: 0}
    frames, errors = read_folder(tmp_path / 'annots')
    assert not errors and len(frames) == 20
    for t, fr in enumerate(frames):
        by_id = {p.person_id: p.keypoints for p in fr.people}
        expect = {2: 7} | ({0: 5} if t < 10 else {0: 9} if t >= 12 else {})
        assert sorted(by_id) == sorted(i for pid in expect for i in (pid, pid + 1)), t
        for pid, track in expect.items():
            np.testing.assert_allclose(by_id[pid], written[t, track], atol=1e-3)
