"""Annotation-free focal length: the focal that lets one SMPL body explain both views.

A mirror pair's epipolar geometry is only its epipole v0 (the fundamental matrix is
[v0]x), so point correspondences alone do not fix f: a wrong f reconstructs a
projectively distorted person. An articulated body of rigid bones cannot follow that
distortion in both views at once, so the reprojection cost of ``reflect`` fits, as a
function of f, has its minimum near the true focal. We search f on a log grid and refine
with a parabola in log f. For a clip (the default) each grid point is one warm-started
sequence fit of up to ``frames`` consecutive frames (both directions), with one beta and
temporal smoothness: the cost curve is then far less noisy than with cold fits of single frames
(which may land in different local minima at neighbouring focals), and cheaper. For
unrelated images (``sequence=False``) each frame is fitted cold on its own.
"""

import logging

import numpy as np

from mirror_pose_ros.fitting.fitter import MirrorFitter
from mirror_pose_ros.geometry.intrinsics import normal_from_vp
from mirror_pose_ros.types import Camera

LOG = logging.getLogger(__name__)
GRID = (0.5, 0.62, 0.77, 0.95, 1.18, 1.46, 1.8)  # x image width


def reprojection_cost(model, observations, focal, v0, sequence=True):
    """Mean data cost (both views, no temporal terms) of reflect fits with this focal:
    one warm-started sequence fit (forwards and backwards, each frame's lower cost: a
    frame where one pass sits in a wrong local minimum would otherwise add noise of ~10%
    to the curve), or (``sequence=False``) cold fits of each frame."""
    cam = Camera.from_focal(focal, observations[0].image_size, source='auto')
    fitter = MirrorFitter(model, cam, 'reflect', normal_prior=normal_from_vp(v0, cam.K))
    if sequence:
        results = fitter.fit_sequence(observations, shape_first=0, backward=True)
    else:
        results = fitter.fit_sequence(observations, independent=True)
    costs = [r.extras['cost'] for r in results if r is not None]
    return float(np.mean(costs)) if costs else float('inf')


def focal_by_fit(model, observations, v0, frames=30, grid=GRID, progress=None,
                 sequence=True, extend=2):
    """Estimate the focal length (px) from keypoints alone.

    Args:
        observations: :class:`~mirror_pose_ros.types.Observation` list.
        v0: (3,) vanishing point of the mirror normal.
        frames: frames used: the first ``frames`` of a clip (``sequence``), or that many
            spread over unrelated images (cold fits, ~8 are enough there).
        sequence: the observations are consecutive frames of one clip.
        extend: grid points that may be added beyond an end of the grid where the cost is
            lowest there.
    Returns:
        (focal, {'grid': [[f, cost], ...], 'frames': n}).
    """
    if not observations:
        raise ValueError('no observations to estimate the focal length from')
    if sequence:
        sample = list(observations[:frames])
    else:
        idx = np.linspace(0, len(observations) - 1, min(frames, len(observations)))
        sample = [observations[i] for i in sorted(set(idx.astype(int)))]
    width = observations[0].image_size[0]
    table = []
    for g in grid:
        table.append((g * width, reprojection_cost(model, sample, g * width, v0, sequence)))
        if progress:
            progress(len(table), len(grid))
    # A minimum at an end of the grid: extend the grid that way (at most `extend` steps of
    # the grid's outer ratio), so the parabola has a point on each side.
    for _ in range(extend):
        table.sort()
        k = int(np.argmin([c for _, c in table]))
        if 0 < k < len(table) - 1:
            break
        ratio = table[1][0] / table[0][0] if k == 0 else table[-1][0] / table[-2][0]
        f_new = table[0][0] / ratio if k == 0 else table[-1][0] * ratio
        table.append((f_new, reprojection_cost(model, sample, f_new, v0, sequence)))
    table.sort()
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
                          'frames': len(sample), 'sequence': sequence}
