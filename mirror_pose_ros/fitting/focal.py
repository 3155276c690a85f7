"""Annotation-free focal length: the focal that lets one SMPL body explain both views.

A mirror pair's epipolar geometry is only its epipole v0 (the fundamental matrix is
[v0]x), so point correspondences alone do not fix f: a wrong f reconstructs a
projectively distorted person. An articulated body of rigid bones cannot follow that
distortion in both views at once, so the reprojection cost of ``reflect`` fits, as a
function of f, has its minimum near the true focal. We search f on a log grid with
cold per-frame fits on a few frames, then refine with a parabola in log f.
"""

import logging

import numpy as np

from mirror_pose_ros.fitting.fitter import MirrorFitter
from mirror_pose_ros.geometry.intrinsics import normal_from_vp
from mirror_pose_ros.types import Camera

LOG = logging.getLogger(__name__)
GRID = (0.5, 0.62, 0.77, 0.95, 1.18, 1.46, 1.8)  # x image width


def reprojection_cost(model, observations, focal, v0):
    """Median data cost (both views) of cold reflect fits with this focal."""
    cam = Camera.from_focal(focal, observations[0].image_size, source='auto')
    fitter = MirrorFitter(model, cam, 'reflect', normal_prior=normal_from_vp(v0, cam.K))
    costs = []
    for obs in observations:
        fitter.reset()
        try:
            res = fitter.fit_frame(obs)
        except ValueError:
            continue
        costs.append(res.extras['cost'])
    return float(np.median(costs)) if costs else float('inf')


def focal_by_fit(model, observations, v0, frames=8, grid=GRID, progress=None):
    """Estimate the focal length (px) from keypoints alone.

    Args:
        observations: :class:`~mirror_pose_ros.types.Observation` list (a clip).
        v0: (3,) vanishing point of the mirror normal.
    Returns:
        (focal, {'grid': [[f, cost], ...], 'frames': n}).
    """
    if not observations:
        raise ValueError('no observations to estimate the focal length from')
    idx = np.linspace(0, len(observations) - 1, min(frames, len(observations))).astype(int)
    sample = [observations[i] for i in sorted(set(idx))]
    width = observations[0].image_size[0]
    table = []
    for g in grid:
        table.append((g * width, reprojection_cost(model, sample, g * width, v0)))
        if progress:
            progress(len(table), len(grid))
    fs = np.array([t[0] for t in table])
    cs = np.array([t[1] for t in table])
    k = int(np.argmin(cs))
    focal = fs[k]
    if 0 < k < len(fs) - 1 and np.all(np.isfinite(cs[k - 1:k + 2])):
        x = np.log(fs[k - 1:k + 2])
        a, b, _ = np.polyfit(x, cs[k - 1:k + 2], 2)
        if a > 0:
            focal = float(np.exp(np.clip(-b / (2 * a), x[0], x[2])))
    return float(focal), {'grid': [[float(f), float(c)] for f, c in table],
                          'frames': len(sample)}
