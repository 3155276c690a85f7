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
