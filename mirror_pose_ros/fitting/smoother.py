"""Offline smoothing of a fitted track: each frame refitted between both neighbours.

A live stream's temporal terms can only look back: a frame is pulled towards the previous
one, so a limb that one view loses (behind another person, out of the mirror) is held
where it was and drifts in depth, the one view's ambiguity. Offline, the frames after are
known too. :func:`smooth_track` minimises, over a track's run of consecutive frames,

    sum_t data_t(theta_t) + weight * sum_t (w_pose |theta_t - theta_(t-1)|^2
                                            + w_transl |T_t - T_(t-1)|^2)

(data_t: the frame's own objective, both views, priors, its plane's pull to the stream's;
w_pose, w_transl the config's ``smooth_pose`` and ``smooth_transl``) by block coordinate
descent: sweeps over the frames, forwards then backwards, each frame's warm stage solved
with the temporal target the mean of its neighbours (two terms of weight w are one of 2w
towards their mean, up to a constant). Beta and the camera stay the fitter's. A frame's
body-pose components whose keypoints one view or none saw can be held harder
(``hidden_gain``; :func:`pose_weights`).

Shapes: a track's states are the fitter's state dicts ({name: (1, D) tensor}); keypoint
arrays (25, 3) BODY_25 (x, y, confidence).
"""

import copy
from dataclasses import dataclass
from typing import Callable, List, Optional

import numpy as np
import torch

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.types import FitResult, Observation

FLIP25 = kpfmt.FLIP['body25']


@dataclass
class TrackFrame:
    """One fitted frame of a track: its index in the clip (consecutive indices are
    neighbours), the observation it was fitted to, the fitter's state after it and its
    result (whose extras the smoothed result keeps)."""

    index: int
    obs: Observation
    state: dict
    result: Optional[FitResult] = None


def influence(model) -> np.ndarray:
    """(69, 25) how far each body-pose component moves each keypoint at the rest pose, per
    radian (metres), from finite differences of the model (cached on it): a joint's
    rotation moves the keypoints below it in the tree."""
    cached = getattr(model, '_pose_influence', None)
    if cached is not None:
        return cached
    eps = 1e-3
    pose = torch.zeros(70, 69, dtype=torch.float64)
    pose[1:] = eps * torch.eye(69, dtype=torch.float64)
    with torch.no_grad():
        kp = model(betas=torch.zeros(70, model.num_betas, dtype=torch.float64), body_pose=pose,
               global_orient=torch.zeros(70, 3, dtype=torch.float64),
               transl=torch.zeros(70, 3, dtype=torch.float64)).keypoints.numpy()
    out = np.linalg.norm(kp[1:] - kp[:1], axis=-1) / eps   # (69, 25)
    model._pose_influence = out
    return out


def pose_weights(infl, real, mirror, gain):
    """(69,) multipliers of a frame's pose temporal term: 1 + gain x the share of each
    component's influence (``infl`` (69, 25)) on keypoints seen by fewer than two views
    (real, mirror: (25, 3), the mirror as a detector labels it, or None)."""
    seen = (real[:, 2] > 0).astype(float)
    if mirror is not None:
        seen = seen + (mirror[FLIP25, 2] > 0)
    weak = (seen < 2).astype(float)                       # (25,)
    total = infl.sum(1)
    share = np.where(total > 0, infl @ weak / np.maximum(total, 1e-12), 0.0)
    return 1.0 + gain * share


class Refit:
    """A track's frame refitted between neighbouring states, with a copy of its fitter
    (the fitter itself is not changed; make one per use: it holds the fitter's camera and
    stream terms as they are now).

    Args:
        fitter: the track's fitter (its beta, stream plane, camera and config).
        iters, weight, hidden_gain: as :func:`smooth_track`'s.
    """

    def __init__(self, fitter, iters: int = 4, weight: float = 2.0,
                 hidden_gain: float = 3.0):
        stage = dict(fitter.config['stages'][fitter.form.family + '_warm'][0])
        stage['iters'] = int(iters)
        stage.pop('broyden', None)  # (exact steps: a refit starts near its answer)
        self.stage, self.weight, self.hidden_gain = stage, float(weight), float(hidden_gain)
        self.f = copy.copy(fitter)  # (its own weights, below)
        self.f._predicted = None
        self.base = dict(fitter.w)
        self.infl = influence(fitter.model64) if hidden_gain > 0 else None

    def data(self, obs: Observation, state: dict):
        """(the observation with left/right swaps undone against ``state``, its fitting
        data, its pose weights (1, 69) or None) of a frame."""
        fixed, _ = self.f._correct_swaps(obs, state)
        pw = None if self.infl is None else torch.as_tensor(
            pose_weights(self.infl, fixed.real, fixed.mirror, self.hidden_gain))[None]
        return fixed, self.f._data(fixed), pw

    def solve(self, state: dict, data, pw, neighbours: List[dict]) -> dict:
        """The frame's state refitted from ``state`` with its temporal target the mean of
        the ``neighbours``' states (1 or 2), their terms at ``weight`` x the stream's each:
        a new state."""
        n = len(neighbours)
        target = dict(state)
        for k in ('body_pose', 'transl'):
            target[k] = sum(nb[k] for nb in neighbours) / n
        if pw is not None:
            target['pose_weight'] = pw
        b = self.base
        self.f.w = dict(b, smooth_pose=b['smooth_pose'] * n * self.weight,
                        smooth_transl=b['smooth_transl'] * n * self.weight)
        try:
            st = {k: v.clone() for k, v in state.items()}
            self.f._run_stage(st, data, self.stage, target)
        finally:
            self.f.w = b
        return st

    def result(self, state: dict, fixed: Observation, like: Optional[FitResult]):
        """The refitted state's FitResult (``like``'s iterations, time and extras, and
        ``extras['smoothed']``)."""
        res = self.f._result(state, fixed, like.iterations if like else 0,
                             like.time_ms if like else 0.0)
        if like is not None:
            res.extras.update(like.extras)
        res.extras['smoothed'] = True
        return res


def smooth_track(fitter, frames: List[TrackFrame], sweeps: int = 4, iters: int = 4,
                 weight: float = 2.0, hidden_gain: float = 3.0,
                 progress: Optional[Callable[[int, int], None]] = None) -> List[FitResult]:
    """Smooth one track's fits (see the module).

    Args:
        fitter: the track's fitter after its pass (its beta, stream plane, camera and
            config; left unchanged).
        frames: the track's :class:`TrackFrame` in clip order.
        sweeps: passes over the frames (alternately forwards and backwards); 0 returns
            the results as they are.
        iters: Levenberg-Marquardt steps of a frame's refit.
        weight: the temporal terms' weight over the live stream's (its ``smooth_pose``,
            ``smooth_transl``).
        hidden_gain: see :func:`pose_weights` (0: every component alike). (The defaults
            are config ``sequence_smooth``'s.)
        progress: ``progress(done, total)`` after each frame of each sweep (total: sweeps x
            frames); an exception it raises (a deferred Ctrl-C) stops the smoothing there.
    Returns:
        one FitResult per frame, in order (``extras['smoothed']`` True where refitted).
    """
    if sweeps <= 0 or not frames:
        return [f.result for f in frames]
    refit = Refit(fitter, iters, weight, hidden_gain)
    states = [{k: v.detach().clone() for k, v in fr.state.items()} for fr in frames]
    data = [refit.data(fr.obs, st) for fr, st in zip(frames, states)]
    neighbours = [[j for j in (i - 1, i + 1) if 0 <= j < len(frames)
                   and abs(frames[j].index - frames[i].index) == 1]
                  for i in range(len(frames))]
    refitted = [False] * len(frames)
    visited, total = 0, sweeps * len(frames)
    for sweep in range(sweeps):
        order = range(len(frames)) if sweep % 2 == 0 else range(len(frames) - 1, -1, -1)
        for i in order:
            if neighbours[i]:
                states[i] = refit.solve(states[i], data[i][1], data[i][2],
                                        [states[j] for j in neighbours[i]])
                refitted[i] = True
            visited += 1
            if progress is not None:
                progress(visited, total)
    return [refit.result(st, fixed, fr.result) if done else fr.result
            for fr, st, (fixed, _, _), done in zip(frames, states, data, refitted)]


def state_of(result: FitResult) -> dict:
    """A fitter state {name: (1, D) float64 tensor} from a result's parameters (the plane
    as [n, d] where it has one)."""
    b = result.real
    plane = None if result.plane_normal is None else \
        np.append(np.asarray(result.plane_normal, float), float(result.plane_offset))
    return state_from(b.betas, b.global_orient, b.body_pose, b.transl, plane)


def state_from(betas, global_orient, body_pose, transl, plane=None) -> dict:
    """A fitter state {name: (1, D) float64 tensor} from its parameters (sequences of
    numbers; ``plane`` (4,) [n, d] or None)."""
    state = {k: torch.as_tensor(np.asarray(v, dtype=np.float64))[None] for k, v in (
        ('betas', betas), ('global_orient', global_orient), ('body_pose', body_pose),
        ('transl', transl))}
    if plane is not None:
        state['plane'] = torch.as_tensor(np.asarray(plane, dtype=np.float64))[None]
    return state


def smooth_options(config) -> dict:
    """The fitter config's ``sequence_smooth`` as :func:`smooth_track`'s keyword
    arguments ({} where absent: its defaults)."""
    opts = dict(config.get('sequence_smooth') or {})
    unknown = set(opts) - {'sweeps', 'iters', 'weight', 'hidden_gain'}
    if unknown:
        raise ValueError(f'sequence_smooth: unknown keys {sorted(unknown)}')
    return opts


class SceneLog:
    """A scene's fits as they are made, per track, for :meth:`smooth` after the clip:
    :meth:`record` after each :meth:`~.scene.SceneFitter.fit` (its pairs and results)."""

    def __init__(self):
        self.frames = {}  # {track id: [TrackFrame]}

    def record(self, scene, index: int, pairs: dict, results: dict) -> None:
        """Frame ``index``'s {track id: Observation} pairs and {track id: FitResult}."""
        for tid, res in results.items():
            state = scene.tracks[tid].fitter.previous_state
            if state is None or tid not in pairs:
                continue
            self.frames.setdefault(tid, []).append(TrackFrame(
                index, pairs[tid], {k: v.detach().clone() for k, v in state.items()}, res))

    def smooth(self, scene, fits: list, **opts) -> list:
        """``fits`` (per frame {track id: FitResult}, as recorded) with every track
        smoothed (:func:`smooth_track`, ``opts`` its keywords); a new list."""
        out = [dict(f) for f in fits]
        for tid, frames in self.frames.items():
            for fr, res in zip(frames, smooth_track(scene.tracks[tid].fitter, frames, **opts)):
                out[fr.index][tid] = res
        return out
