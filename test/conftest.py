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


@pytest.fixture(scope='session')
def rendered_frame(body_model):
    """One frame of a synthetic scene rendered to pixels (body model and reflection, BGR),
    with the scene (its ground truth)."""
    import numpy as np

    from mirror_pose_ros.synth.render import render_scene
    from mirror_pose_ros.synth.scene import make_scene
    scene = make_scene(body_model, np.random.default_rng(3), frames=2)
    return scene, next(render_scene(body_model, scene, frames=[0]))[1]


def render_clip(body_model, path, seed, frames, fps=30):
    """A synthetic scene rendered to a video file: (scene, BGR frames, path)."""
    import numpy as np

    from mirror_pose_ros.synth.render import render_scene, write_video
    from mirror_pose_ros.synth.scene import make_scene
    scene = make_scene(body_model, np.random.default_rng(seed), frames=frames)
    images = [img for _, img in render_scene(body_model, scene)]
    write_video(path, images, fps, scene.image_size)
    return scene, images, path


@pytest.fixture(scope='session')
def rendered(body_model, tmp_path_factory):
    """12 frames of seed 3's scene as an .mp4, with its ground truth. (Seed 3's draw has both
    bodies in full view; some draws hide the reflection behind the person, as real
    footage can.)"""
    return render_clip(body_model, tmp_path_factory.mktemp('clip') / 'clip.mp4', 3, 12)
