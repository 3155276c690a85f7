"""Several people through the nodes as separate processes (DDS on loopback): ID-less
keypoints of 3 people -> ingestion pairs them with their reflections -> the fitting node
fits each tracked pair and publishes humans/bodies/<id>/... and humans/bodies/tracked."""

import pytest

from mirror_pose_ros.ros.demo_crowd import run_crowd_demo

pytestmark = pytest.mark.ros


def test_three_people_each_fitted_under_their_own_body_id(tmp_path):
    # 10 fps: every frame fitted on a loaded machine (rates: mirror-pose demo --people 3).
    # With occlusion (synth/occlusion.py). Before the tracks shared the mirror's offset
    # (fitting/scene.py), this clip's second person was fitted 12% too big, so 0.5-1.3 m
    # too far and nearer person 2's hip: two bodies mapped to person 2.
    report = run_crowd_demo(tmp_path, people=3, seed=1, frames=40, rate=10.0,
                            log=lambda m: None)
    assert report['frames_in'] == 40
    assert report['frames_out_steady'] >= report['frames_steady'] - 1
    bodies = report['bodies']
    assert len(bodies) == 3 and all(name.startswith('b') for name in bodies)
    assert sorted(b['person'] for b in bodies.values()) == [0, 1, 2]  # one each
    for b in bodies.values():
        # (MPJPE carries each track's stature guess; the live path's ran 28-100 mm on this
        # clip depending on which frames the stream skipped; PA-MPJPE 12-36 mm)
        assert b['frames'] >= 35 and b['mpjpe_mm'] < 150.0 and b['pa_mpjpe_mm'] < 45.0
    assert (tmp_path / 'capture.mcap').stat().st_size > 0
    # the other bodies' fit times on each frame's diagnostics: track:ms of the two others
    from mirror_pose_ros.io.capture import _decoded_messages
    messages, _ = _decoded_messages(tmp_path / 'capture.mcap', ['/diagnostics'])
    fitted = [{v.key: v.value for v in st.values} for _, msg in messages
              for st in msg.status if st.name == 'pose_fitting' and st.message == 'fitted']
    with_others = [kv for kv in fitted if 'bodies_ms' in kv]
    assert len(with_others) >= 30
    for kv in with_others:
        others = dict(item.split(':') for item in kv['bodies_ms'].split(','))
        assert kv['track'] not in others and len(others) == int(kv['bodies']) - 1
        assert all(float(ms) > 0 for ms in others.values())
    # /tf: one message a fitted frame, a frame body_<id> per body fitted in it, at its
    # pelvis (a few cm from the BODY_25 mid-hip its joints3d give), the z of REP-103's
    # body frame (up) along the body's spine
    import numpy as np
    tf, _ = _decoded_messages(tmp_path / 'capture.mcap', ['/tf'])
    assert len(tf) >= 35 and report['tf_messages'] == len(tf)
    from mirror_pose_ros.ros.demo_crowd import format_crowd
    assert f'TF: frames body_{min(bodies)}, ' in format_crowd(report)
    names = {t.child_frame_id for _, msg in tf for t in msg.transforms}
    assert names == {f'body_{b}' for b in bodies}
    assert all(t.header.frame_id == 'camera_optical' for _, msg in tf for t in msg.transforms)
    # every body of every frame fitted once /tf had its listener (the recorder's reader is
    # matched a moment after the stream starts on a loaded machine: frames fitted before
    # have no TF, by design), from the frames' own diagnostics ('bodies': fitted in it)
    first = min((m.transforms[0].header.stamp.sec, m.transforms[0].header.stamp.nanosec)
                for _, m in tf)
    expected = sum(int(v.value) for _, msg in messages for st in msg.status
                   if st.name == 'pose_fitting' and st.message == 'fitted'
                   and (msg.header.stamp.sec, msg.header.stamp.nanosec) >= first
                   for v in st.values if v.key == 'bodies')
    assert expected >= 0.8 * sum(b['frames'] for b in bodies.values())
    assert sum(len(m.transforms) for _, m in tf) >= expected
    by_stamp = {(m.transforms[0].header.stamp.sec, m.transforms[0].header.stamp.nanosec):
                m.transforms for _, m in tf}
    joints, _ = _decoded_messages(tmp_path / 'capture.mcap', ['/fit/joints3d'])
    near, up = [], []
    for _, m in joints:  # the primary body's keypoints: which frame of that stamp is it?
        if (m.header.stamp.sec, m.header.stamp.nanosec) < first:
            continue  # (fitted before /tf had its listener: no TF, as above)
        kp = np.array([(p.position.x, p.position.y, p.position.z) for p in m.poses])
        found = by_stamp[(m.header.stamp.sec, m.header.stamp.nanosec)]
        pos = np.array([(t.transform.translation.x, t.transform.translation.y,
                         t.transform.translation.z) for t in found])
        k = int(np.linalg.norm(pos - kp[8], axis=1).argmin())
        x, y, z, w = (getattr(found[k].transform.rotation, a) for a in 'xyzw')
        z_axis = np.array([2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)])
        spine = (kp[1] - kp[8]) / np.linalg.norm(kp[1] - kp[8])
        near.append(np.linalg.norm(pos[k] - kp[8]))
        up.append(z_axis @ spine)
    assert len(near) >= 30
    assert np.median(near) < 0.08 and np.median(up) > 0.9, (np.median(near), np.median(up))


@pytest.mark.parametrize('args, message', [
    (['--people', '9'], '--people must be 1 to 6'),
    (['--people', '3', '--pixels'], '--people takes neither --annots nor --pixels'),
])
def test_demo_people_refuses_bad_arguments_in_one_line(args, message):
    import subprocess
    import sys
    proc = subprocess.run([sys.executable, '-m', 'mirror_pose_ros.cli', 'demo', *args],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f'mirror-pose demo: error: {message}']
