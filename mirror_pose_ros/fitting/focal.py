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
# Joints the estimate ignores: where detectors and body models place them differently
# (BlazePose's heel and foot index are not the model's heel and big toe; faces differ
# too). A wrong focal absorbs such an offset better than it absorbs the perspective error:
# on renders through BlazePose the feet alone made the estimate 11% long on average (8
# clips; seed 6: 2833 px with them, 2185 px without, true 1938 px; docs/video.md).
IGNORED = ('nose', 'left_eye', 'right_eye', 'left_ear', 'right_ear', 'left_big_toe',
           'left_small_toe', 'left_heel', 'right_big_toe', 'right_small_toe', 'right_heel')


def core_joints(observations, ignored=IGNORED):
    """The observations with the ``ignored`` joints' confidences set to 0."""
    import dataclasses

    from mirror_pose_ros.body.keypoints import BODY25
    idx = [BODY25.index(n) for n in ignored]

    def strip(kp):
        if kp is None:
            return None
        kp = np.array(kp, dtype=np.float64)
        kp[idx, 2] = 0.0
        return kp
    return [dataclasses.replace(o, real=strip(o.real), mirror=strip(o.mirror))
            for o in observations]


def frame_costs(model, observations, focal, v0, sequence=True):
    """(N,) data cost of each frame (both views, no temporal terms; inf where a frame is
    not fitted) of reflect fits with this focal: one warm-started sequence fit (forwards
    and backwards, each frame's lower cost: a frame where one pass sits in a wrong local
    minimum would otherwise add noise of ~10% to the curve), or (``sequence=False``)
    cold fits of each frame."""
    cam = Camera.from_focal(focal, observations[0].image_size, source='auto')
    fitter = MirrorFitter(model, cam, 'reflect', normal_prior=normal_from_vp(v0, cam.K))
    if sequence:
        results = fitter.fit_sequence(observations, shape_first=0, backward=True)
    else:
        results = fitter.fit_sequence(observations, independent=True)
    return np.array([r.extras['cost'] if r is not None else np.inf for r in results])


def reprojection_cost(model, observations, focal, v0, sequence=True):
    """Mean of :func:`frame_costs` over the fitted frames (inf when none is)."""
    costs = frame_costs(model, observations, focal, v0, sequence)
    costs = costs[np.isfinite(costs)]
    return float(np.mean(costs)) if len(costs) else float('inf')


def clip_windows(observations, frames=30, windows=3):
    """Runs of consecutive frames spread over a clip: ``windows`` runs of ``frames //
    windows`` (at least 5) from its start to its end, or the whole clip when it is short.
    (The first 30 frames alone were measured to mislead on real footage: a few seconds of
    one pose constrain the focal little, and a detector's biases then pick it.)"""
    n = len(observations)
    if n <= frames:
        return [list(observations)]
    size = max(frames // windows, 5)
    starts = sorted(set(np.linspace(0, n - size, windows).round().astype(int).tolist()))
    return [list(observations[s:s + size]) for s in starts]


def _minimum(fs, cs):
    """The focal of the lowest mean cost, refined by a parabola in log f."""
    k = int(np.argmin(cs))
    focal = fs[k]
    if 0 < k < len(fs) - 1 and np.all(np.isfinite(cs[k - 1:k + 2])):
        x = np.log(fs[k - 1:k + 2])
        a, b, _ = np.polyfit(x, cs[k - 1:k + 2], 2)
        if a > 0:
            focal = float(np.exp(np.clip(-b / (2 * a), x[0], x[2])))
    return float(focal), k


def focal_by_fit(model, observations, v0, frames=30, grid=GRID, progress=None,
                 sequence=True, extend=2, windows=3, resamples=200, ignored=()):
    """Estimate the focal length (px) from keypoints alone, with its uncertainty.

    Args:
        observations: :class:`~mirror_pose_ros.types.Observation` list.
        v0: (3,) vanishing point of the mirror normal.
        frames: frames used: ``windows`` runs of consecutive frames spread over a clip
            (``sequence``), or that many spread over unrelated images (cold fits, ~8 are
            enough there).
        sequence: the observations are consecutive frames of one clip.
        extend: grid points that may be added beyond an end of the grid where the cost is
            lowest there.
        resamples: bootstrap resamples of the frames for the interval.
        ignored: BODY_25 joint names left out: :data:`IGNORED` (face and feet) for a
            detector's keypoints (``fit VIDEO`` does); none for keypoints that are the
            body model's own (exact synthetic ones: there the feet help, 8% vs 3% error
            on test_focal's clip).
    Returns:
        (focal, info): info has 'grid' [[f, mean cost], ...], 'frames', 'windows',
        'sequence', 'interval_px' [lo, hi] (the 16th-84th percentiles of the estimate over
        frames resampled with replacement: where the cost curve is flat, this is wide) and
        'at_edge' (the cost was still falling at the last focal tried: not determined).
    """
    if not observations:
        raise ValueError('no observations to estimate the focal length from')
    observations = core_joints(observations, ignored) if ignored else list(observations)
    if sequence:
        runs = clip_windows(observations, frames, windows)
    else:
        idx = np.linspace(0, len(observations) - 1, min(frames, len(observations)))
        runs = [[observations[i] for i in sorted(set(idx.astype(int)))]]
    width = observations[0].image_size[0]
    table = {}

    def evaluate(f):
        table[f] = np.concatenate([frame_costs(model, run, f, v0, sequence) for run in runs])
        if progress:
            progress(len(table), len(grid))
    for g in grid:
        evaluate(g * width)
    # A minimum at an end of the grid: extend the grid that way (at most `extend` steps of
    # the grid's outer ratio), so the parabola has a point on each side.
    for _ in range(extend):
        fs = sorted(table)
        k = int(np.argmin([_mean(table[f]) for f in fs]))
        if 0 < k < len(fs) - 1:
            break
        ratio = fs[1] / fs[0] if k == 0 else fs[-1] / fs[-2]
        evaluate(fs[0] / ratio if k == 0 else fs[-1] * ratio)
    fs = np.array(sorted(table))
    per_frame = np.stack([table[f] for f in fs])           # (G, N)
    cs = np.array([_mean(row) for row in per_frame])
    focal, k = _minimum(fs, cs)
    rng = np.random.default_rng(0)
    n = per_frame.shape[1]
    boot = [_minimum(fs, np.array([_mean(row[pick]) for row in per_frame]))[0]
            for pick in (rng.integers(0, n, n) for _ in range(resamples))]
    return focal, {'grid': [[float(f), float(c)] for f, c in zip(fs, cs)],
                   'frames': n, 'windows': len(runs), 'sequence': sequence,
                   'interval_px': [float(np.percentile(boot, 16)),
                                   float(np.percentile(boot, 84))],
                   'at_edge': bool(k in (0, len(fs) - 1))}


def _mean(costs):
    finite = costs[np.isfinite(costs)]
    return float(np.mean(finite)) if len(finite) else float('inf')
