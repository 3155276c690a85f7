import importlib.util
import os

import cv2
import pytest


def skimage_photo(name):
    """A photograph scikit-image ships in its wheel (public domain), RGB."""
    spec = importlib.util.find_spec('skimage')
    path = os.path.join(spec.submodule_search_locations[0], 'data', name)
    return cv2.cvtColor(cv2.imread(path), cv2.COLOR_BGR2RGB)


@pytest.fixture(scope='session')
def astronaut():
    return skimage_photo('astronaut.png')
