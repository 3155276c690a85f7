"""Nodes as a user starts them: one shell each, the console scripts, no ROS variable set
but the domain (what a user's shell profile or the test's wrapper sets)."""

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mirror_pose_ros.ros.env import apply_node_defaults

pytestmark = pytest.mark.ros
NODES = ('video_publisher', 'keypoint_detector', 'keypoint_ingestion', 'mirror_calibration',
         'pose_fitting', 'mcap_recorder')
BIN = Path(sys.executable).parent


def _shell_env(**extra):
    """A new shell's environment: no ROS_* or RMW_* variable but ROS_DOMAIN_ID (the test
    run's own, set by its wrapper: make test, python -m mirror_pose_ros.ros.env)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(('ROS_', 'RMW_'))}
    env['ROS_DOMAIN_ID'] = os.environ['ROS_DOMAIN_ID']
    env.update(extra)
    return env


def test_node_defaults_keep_localhost_and_the_users_domain():
    env = apply_node_defaults({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'})
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 'ROS_DOMAIN_ID' not in env and 'ROS_LOG_DIR' not in env  # ROS's own: 0, ~/.ros
    assert apply_node_defaults({'ROS_DOMAIN_ID': '7'})['ROS_DOMAIN_ID'] == '7'
    env = apply_node_defaults({'MIRROR_POSE_DISCOVERY_RANGE': 'SUBNET'})
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'  # (opted out, explicitly)


def test_every_node_prints_its_parameters_with_defaults_and_exits_0(tmp_path):
    for name in NODES:
        out = subprocess.run([str(BIN / name), '--help'], env=_shell_env(ROS_LOG_DIR=str(
            tmp_path)), capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, (name, out.stderr[-1000:])
        assert out.stdout.startswith(f'{name}: ') and 'parameters (default):' in out.stdout
        assert '--ros-args -p NAME:=VALUE' in out.stdout
    assert "  source (''): video file" in subprocess.run(
        [str(BIN / 'video_publisher'), '-h'], env=_shell_env(ROS_LOG_DIR=str(tmp_path)),
        capture_output=True, text=True, timeout=120).stdout


def test_a_parameter_without_ros_args_is_one_line_with_the_right_syntax(tmp_path):
    out = subprocess.run([str(BIN / 'video_publisher'), 'source:=gym.mp4'],
                         env=_shell_env(ROS_LOG_DIR=str(tmp_path)), capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip() == ('video_publisher: error: source:=gym.mp4 is a ROS '
                                  'parameter: pass it as --ros-args -p source:=gym.mp4')


def test_nodes_started_in_separate_shells_meet_and_fit(body_model, tmp_path):
    """Ingestion (a folder), calibration, fitting and the recorder, each its own console
    script in a fresh environment: they find each other and fit/smpl comes out, on the
    bodies of the clip (the recorder's fit/joints3d scored against the truth)."""
    from mirror_pose_ros.eval import metrics
    from mirror_pose_ros.ros.demo import mcap_counts
    from mirror_pose_ros.ros.demo_report import observation_stamps
    from mirror_pose_ros.synth.scene import make_scene
    from mirror_pose_ros.synth.write import write_scene
    from test.ros.test_pipeline import _joints_by_stamp
    scene = make_scene(body_model, np.random.default_rng(6), frames=20)
    annots = write_scene(scene, tmp_path / 'clip')
    mcap = tmp_path / 'shells.mcap'
    shells = {
        'mcap_recorder': ['-p', f'output:={mcap}'],
        'pose_fitting': ['-p', 'skip_stale:=false', '-p', 'queue_depth:=50'],
        'mirror_calibration': [],
        'keypoint_ingestion': ['-p', 'source:=folder', '-p', f'folder:={annots}',
                               '-p', 'rate:=10.0', '-p', 'wait_for_subscribers:=3']}
    procs, logs = {}, {}
    try:
        for name, params in shells.items():
            logs[name] = open(tmp_path / f'{name}.log', 'w')
            procs[name] = subprocess.Popen(
                [str(BIN / name), '--ros-args', *params],
                env=_shell_env(ROS_LOG_DIR=str(tmp_path / 'roslog')), stdout=logs[name],
                stderr=subprocess.STDOUT)
        log = tmp_path / 'keypoint_ingestion.log'
        deadline = time.time() + 120
        while time.time() < deadline and 'observations published' not in log.read_text():
            time.sleep(0.2)
        time.sleep(3.0)  # the last fits and their recording
    finally:
        for name in shells:  # the recorder first: it writes everything it received
            if procs.get(name) is not None and procs[name].poll() is None:
                procs[name].send_signal(2)
                try:
                    procs[name].wait(timeout=20)
                except subprocess.TimeoutExpired:  # (a node that ignores Ctrl-C: the test
                    procs[name].kill()             # fails below, nothing is left running)
                    procs[name].wait()
        for fh in logs.values():
            fh.close()
    assert all(p.returncode in (0, -2) for p in procs.values()), {
        n: p.returncode for n, p in procs.items()}  # each stopped by its Ctrl-C
    tail = (tmp_path / 'pose_fitting.log').read_text()[-2000:]
    counts = mcap_counts(mcap)
    assert counts.get('/observation') == 20, tail
    assert counts.get('/fit/smpl', 0) >= 15, tail
    frame_of = {round(t, 6): i for i, t in enumerate(observation_stamps(mcap))}
    fits = _joints_by_stamp(mcap)
    stamps = sorted(fits)
    pa = metrics.pa_mpjpe(np.stack([fits[t] for t in stamps]),
                          scene.kp3d[[frame_of[t] for t in stamps]])
    assert pa.mean() < 30.0
