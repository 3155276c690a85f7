"""Nodes as child processes (the demo, the tools): their command line, start and stop."""

import os
import signal
import subprocess
import sys


def node_command(name, params=None):
    """``python -m mirror_pose_ros.ros.NAME --ros-args -p k:=v ...``."""
    cmd = [sys.executable, '-m', f'mirror_pose_ros.ros.{name}', '--ros-args']
    for k, v in (params or {}).items():
        cmd += ['-p', f'{k}:={v}']
    return cmd


def start_node(name, params=None, log=None):
    """Start node ``name`` with ``params``, its output to the open file ``log`` (None:
    discarded). Returns the Popen."""
    out = subprocess.DEVNULL if log is None else log
    return subprocess.Popen(node_command(name, params), env=dict(os.environ), stdout=out,
                            stderr=subprocess.STDOUT)


def stop_nodes(procs, logs=(), order=None):
    """SIGINT each still-running process of ``procs`` {name: Popen} (in ``order`` when
    given: a recorder first writes everything it received), SIGKILL after 15 s; then close
    the log files."""
    for name in order or list(procs):
        proc = procs.get(name)
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
    for fh in (logs.values() if isinstance(logs, dict) else logs):
        fh.close()
