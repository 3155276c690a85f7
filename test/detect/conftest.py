import importlib.util
import os

import cv2
import numpy as np
import pytest


def skimage_photo(name):
    """A photograph scikit-image ships in its wheel (public domain), RGB."""
    spec = importlib.util.find_spec('skimage')
    path = os.path.join(spec.submodule_search_locations[0], 'data', name)
    return cv2.cvtColor(cv2.imread(path), cv2.COLOR_BGR2RGB)


@pytest.fixture(scope='session')
def astronaut():
    return skimage_photo('astronaut.png')


@pytest.fixture(scope='session')
def rendered(body_model, tmp_path_factory):
    """A 12-frame scene rendered to pixels (body model and reflection), as an .mp4, with
    its ground truth."""
    from mirror_pose_ros.synth.render import render_scene, write_video
    from mirror_pose_ros.synth.scene import make_scene
    # Seed 3's draw: both bodies in full view (some draws hide the reflection behind the
    # person, as real footage can).
    scene = make_scene(body_model, np.random.default_rng(3), frames=12)
    frames = [img for _, img in render_scene(body_model, scene)]
    path = tmp_path_factory.mktemp('clip') / 'clip.mp4'
    write_video(path, frames, 30, scene.image_size)
    return scene, frames, path
