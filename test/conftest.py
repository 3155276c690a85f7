"""Test-wide setup: ROS safety before anything can import rclpy; shared fixtures."""

import os
from pathlib import Path

import pytest

from mirror_pose_ros.ros.env import apply_ros_safety

apply_ros_safety()

SHM = Path('/dev/shm')


def _fastdds_files():
    return set(SHM.glob('fastdds_*')) | set(SHM.glob('sem.fastdds_*')) if SHM.is_dir() else set()


@pytest.fixture(scope='session', autouse=True)
def clean_fastdds_shm():
    """Remove the Fast DDS shared-memory files this test run created (and only those)."""
    before = _fastdds_files()
    yield
    for path in _fastdds_files() - before:
        try:
            os.unlink(path)
        except OSError:
            pass


@pytest.fixture(scope='session')
def body_model():
    from mirror_pose_ros.body.io import load_body_model

    return load_body_model()
