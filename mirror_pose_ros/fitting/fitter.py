"""Staged mirror-aware fitting: one fitter, interchangeable formulations.

Formulations (all on the same inputs):

* ``single``: the real person only (single-view SMPLify-style baseline);
* ``paper-nosym`` / ``paper-nonormal`` / ``paper``: Fang et al. 2021 -- two bodies with a
  shared beta and theta' = S(theta), free R', T'; + L_s; + L_n;
* ``reflect`` (ours): one body and an explicit mirror plane (n, d); the reflection is
  generated exactly, J' = (I - 2 n n^T) J + 2 d n.

``fit_frame`` fits one observation (warm-started when ``previous`` is given);
``fit_sequence`` runs frames in order, warm-starting each from the last, with one beta and
one plane per sequence (running means the per-frame estimates are pulled towards) and
temporal smoothness. Stage schedules and weights come from ``config/fitting.yaml``.
"""

import collections
import copy
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import yaml

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.body.limits import body_pose_limits, neutral_body_pose
from mirror_pose_ros.body.model import flip_pose
from mirror_pose_ros.fitting import init as finit
from mirror_pose_ros.fitting.solver import LevenbergMarquardt, levenberg_marquardt, \
    levenberg_marquardt_rows
from mirror_pose_ros.geometry.intrinsics import normal_from_vp
from mirror_pose_ros.geometry.vanishing import correspondence_lines, epipolar_distance, \
    estimate_vanishing_point, vanishing_point
from mirror_pose_ros.geometry.camera import project
from mirror_pose_ros.geometry.mirror import matrix_to_axis_angle, reflect_body_params, \
    reflect_points
from mirror_pose_ros.types import BodyParams, Camera, FitResult, Observation

LOG = logging.getLogger(__name__)
METHODS = ('single', 'paper-nosym', 'paper-nonormal', 'paper', 'reflect')
FLIP25 = kpfmt.FLIP['body25']
FLIP24 = kpfmt.FLIP['smpl24']
DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / 'config' / 'fitting.yaml'
TORSO_MASK = np.zeros(25, dtype=bool)
TORSO_MASK[finit.TORSO] = True
FLIP25_PAIRS = [(i, j) for i, j in enumerate(FLIP25) if i < j]
LEGS_MASK = np.zeros(25, dtype=bool)
LEGS_MASK[finit.LEGS] = True


def load_config(path=None):
    """The fitting configuration (weights, stage schedules) as a dict."""
    if path is None:
        # The source tree, else the installed share folder (colcon / ament).
        import os
        import sys
        prefixes = [sys.prefix] + os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
        candidates = [DEFAULT_CONFIG] + [Path(p) / 'share' / 'mirror_pose_ros' / 'config' /
                                         'fitting.yaml' for p in prefixes if p]
        path = next((c for c in candidates if c.is_file()), DEFAULT_CONFIG)
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'fitting configuration {path} not found')
    with open(path) as fh:
        return yaml.safe_load(fh)


class Monitor:
    """Stopping rules of one optimization stage: non-finite loss, relative change."""

    def __init__(self, rel_tol=1e-6):
        self.rel_tol = rel_tol
        self.evaluations = 0
        self.last = None
        self.failed = False

    def record(self, loss):
        self.evaluations += 1
        value = float(loss.detach())
        if not math.isfinite(value):
            self.failed = True
        self.last = value
        return value


@dataclass
class _Data:
    """Observation tensors of one frame (B = 1)."""

    real: torch.Tensor          # (1, 25, 3)
    mirror: torch.Tensor        # (1, 25, 3) detector labels, or None
    scale_real: torch.Tensor    # (1,) person height in px / 1000
    scale_mirror: torch.Tensor  # (1,)
    X3d: torch.Tensor = None    # (1, 25, 3) triangulated keypoints (reflect init)
    w3d: torch.Tensor = None    # (1, 25)

    def take(self, rows):
        """The observations of batch rows ``rows`` (N,) long, one per row (B = N)."""
        def pick(t):
            return None if t is None else t[rows] if t.shape[0] > 1 else t
        return _Data(pick(self.real), pick(self.mirror), pick(self.scale_real),
                     pick(self.scale_mirror), pick(self.X3d), pick(self.w3d))


def _person_scale(kp):
    vis = kp[kp[:, 2] > 0]
    if len(vis) < 2:
        return 0.3
    return max(np.ptp(vis[:, 1]), np.ptp(vis[:, 0]), 50.0) / 1000.0


def _unit(v):
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-9)


class MirrorFitter:
    """Fit SMPL bodies to a person and their reflection.

    Args:
        model: :class:`~mirror_pose_ros.body.model.BodyModel`.
        camera: :class:`~mirror_pose_ros.types.Camera`.
        method: one of METHODS.
        normal_prior: (3,) mirror normal from vanishing points (camera frame), or None.
        height: the subject's known stature in metres (fixes beta's scale), or None.
        config: dict from :func:`load_config` (default: config/fitting.yaml).
    """

    def __init__(self, model, camera, method='reflect', normal_prior=None, height=None,
                 config=None):
        if method not in METHODS:
            raise ValueError(f'unknown method {method!r}; choose from {METHODS}')
        if not isinstance(camera, Camera):
            raise ValueError('camera must be a mirror_pose_ros.types.Camera')
        self.model = model
        self.camera = camera
        self.method = method
        self.config = config or load_config()
        self.w = self.config['weights']
        self.K = torch.as_tensor(camera.K, dtype=torch.float32)
        self.K64 = torch.as_tensor(camera.K, dtype=torch.float64)
        self.model64 = model.double_precision()
        self.normal_prior = None if normal_prior is None else \
            np.asarray(normal_prior, dtype=np.float64) / np.linalg.norm(normal_prior)
        self.height = height
        lo, hi = body_pose_limits()
        self.lo = torch.as_tensor(lo, dtype=torch.float32)
        self.hi = torch.as_tensor(hi, dtype=torch.float32)
        self.lo64, self.hi64 = torch.as_tensor(lo), torch.as_tensor(hi)
        self.neutral = torch.as_tensor(neutral_body_pose(), dtype=torch.float32)[None]
        with torch.no_grad():
            rest = model()  # betas = 0, zero pose: the start of the reflect initialization
        self.rest_kp = rest.keypoints[0].numpy().astype(np.float64)
        self.rest_root = rest.rest_root[0].numpy().astype(np.float64)
        self._stature_ids = self._stature_vertices()
        self.fixed_betas = None
        self._shape_locked = False  # fixed_betas came from _lock_shape (reset clears it)
        self._window_cfg = self._parse_window_config(self.config, method)  # parsed once
        self.reset()

    def set_camera(self, camera):
        """New intrinsics for the same stream (a refined calibration); the warm start stays."""
        self.camera = camera
        self.K = torch.as_tensor(camera.K, dtype=torch.float32)
        self.K64 = torch.as_tensor(camera.K, dtype=torch.float64)

    # ----------------------------------------------------------------- sequence state
    def reset(self):
        """Forget the stream: running beta / plane means and the previous frame (and a
        beta the stream locked, :meth:`_lock_shape`; one given by :meth:`set_shape`
        stays)."""
        if self._shape_locked:
            self.fixed_betas = None
        self._shape_locked = False
        self.seq_betas = None if self.fixed_betas is None else self.fixed_betas.clone()
        self.seq_plane = None
        self.seq_count = 0
        self.previous_state = None
        self._recent_costs = collections.deque(maxlen=30)
        self._last_reinit_check = -10 ** 9
        window = self._window_config()
        self._shape_buf = collections.deque(maxlen=window['span'] if window else 1)
        self._shape_windows = 0
        self._last_window = 0
        self._window_job = None
        self._last_window_betas = None

    def shape_status(self):
        """(state, stature m or None) of the stream's beta: 'locked' (fixed from the shape
        windows, :meth:`_lock_shape`), 'fixed' (given: :meth:`set_shape`), 'learning' (still
        estimated: a later change rescales the scene, so root positions so far are at a
        provisional scale) or 'none' (no frame fitted yet)."""
        if self.seq_betas is None:
            return 'none', None
        state = 'locked' if self._shape_locked else \
            'fixed' if self.fixed_betas is not None else 'learning'
        return state, float(self.stature(self.seq_betas.double())[0])

    def set_shape(self, betas):
        """Fix the body shape, (S,) or (1, S), for this and later streams (None: free).

        For a shape known in advance: from a first pass over the sequence
        (:meth:`fit_sequence`'s ``shape_first``) or the user's own calibration.
        """
        self.fixed_betas = None if betas is None else \
            torch.as_tensor(betas, dtype=torch.float32).reshape(1, -1).clone()
        self.seq_betas = None if betas is None else self.fixed_betas.clone()

    def adopt_shape(self, betas):
        """Lock the running stream's beta to ``betas`` (S,) or (1, S), estimated elsewhere
        (a live stream's shape pass in a worker process, :mod:`~mirror_pose_ros.fitting.
        shape_worker`): as :meth:`_lock_shape` does with the windows' beta, the previous
        frame is rescaled to the new stature (so the next warm start is consistent), the
        windows stop, and :meth:`reset` (a new stream) frees beta again."""
        new = torch.as_tensor(betas, dtype=torch.float64).reshape(1, -1)
        if not torch.isfinite(new).all():
            raise ValueError('adopt_shape: non-finite betas')
        self._window_job = None  # a window still being solved would overwrite it
        self.previous_state = self._fix_stream_shape(self.previous_state, new)

    def lock_windows_shape(self):
        """Lock the running stream's beta to its last finished shape window's (the
        fallback when a live stream's shape pass fails; :meth:`_lock_shape`), the previous
        frame rescaled to match. Returns whether beta is locked (False: no window yet)."""
        self.previous_state, _ = self._lock_shape(self.previous_state)
        return self._shape_locked

    def stream_state(self):
        """Everything a warm-started stream carries from frame to frame (for --resume)."""
        def copy_(v):
            return None if v is None else {k: t.clone() for k, t in v.items()} \
                if isinstance(v, dict) else v.clone()
        return {'previous_state': copy_(self.previous_state), 'seq_betas': copy_(self.seq_betas),
                'seq_plane': copy_(self.seq_plane), 'seq_count': self.seq_count,
                'recent_costs': list(self._recent_costs),
                'last_reinit_check': self._last_reinit_check,
                'shape_buf': [(copy.copy(d), copy_(st)) for d, st in self._shape_buf],
                'shape_windows': self._shape_windows, 'last_window': self._last_window,
                'window_job': None if self._window_job is None else {
                    'inputs': self._window_job.inputs, **{
                        k: getattr(self._window_job, k)
                        for k in ('x', 'r', 'cost', 'lam', 'evaluations', 'steps', 'done')}}}

    def restore_stream_state(self, saved):
        """Continue a stream from :meth:`stream_state`."""
        self.previous_state = saved['previous_state']
        self.seq_betas, self.seq_plane = saved['seq_betas'], saved['seq_plane']
        self.seq_count = int(saved['seq_count'])
        self._recent_costs = collections.deque(saved['recent_costs'], maxlen=30)
        self._last_reinit_check = saved['last_reinit_check']
        self._shape_buf.extend(saved.get('shape_buf', []))
        self._shape_windows = int(saved.get('shape_windows', 0))
        self._last_window = int(saved.get('last_window', 0))
        job = saved.get('window_job')
        self._window_job = None
        if job is not None:
            self._window_job = self._new_window_job(*job['inputs'], saved=job)

    def _stature_vertices(self):
        v = self.model.v_template.detach().numpy()
        return int(np.argmax(v[:, 1])), int(np.argmin(v[:, 1]))

    def stature(self, betas):
        """Stature (m) of shaped bodies, linear in beta. betas: (B, S) -> (B,)."""
        top, bottom = self._stature_ids
        model = self.model64
        v = model.v_template[[top, bottom]] + torch.einsum(
            'vcl,bl->bvc', model.shapedirs[[top, bottom]], betas.to(model.v_template.dtype))
        return v[:, 0, 1] - v[:, 1, 1]

    # ------------------------------------------------------------------ public API
    def fit_frame(self, obs, previous=None):
        """Fit one observation.

        Args:
            obs: :class:`~mirror_pose_ros.types.Observation`.
            previous: the state of the previous frame (``self.previous_state`` after a fit)
                to warm-start from, or None for a cold start.
        Returns:
            :class:`~mirror_pose_ros.types.FitResult`.
        """
        t0 = time.perf_counter()
        needs_mirror = self.method != 'single'
        if needs_mirror and (obs.mirror is None or (obs.mirror[:, 2] > 0).sum() < 4):
            raise ValueError(f'{self.method} needs the reflection (at least 4 keypoints)')
        if (obs.real[:, 2] > 0).sum() < 4:
            raise ValueError('fewer than 4 visible keypoints of the real person')
        applied = False
        if self._window_job is not None:
            previous, applied = self._apply_window(previous)
        cfg = self._window_config()
        if cfg is not None and cfg['lock_after'] and self.seq_count >= cfg['lock_after'] \
                and self._window_job is None and self._last_window_betas is not None:
            # (a window still being solved finishes first, at its own pace: no stall)
            previous, locked = self._lock_shape(previous)
            applied = applied or locked
        obs, swaps = self._correct_swaps(obs, previous)
        data = self._data(obs)
        state, iterations, cost = self._solve(obs, data, previous)
        reinit = False
        if previous is not None:
            state, cost, reinit, extra = self._maybe_reinitialize(obs, data, previous, state,
                                                                  cost)
            iterations += extra
        self._recent_costs.append(cost)
        self._update_sequence(state)
        window = False
        if self._window_config() is not None:
            window = self._shape_window(state, data)
        self.previous_state = {k: v.detach().clone() for k, v in state.items()}
        result = self._result(state, obs, iterations, (time.perf_counter() - t0) * 1000.0)
        result.extras['reinitialized'] = reinit
        result.extras['swaps_corrected'] = swaps
        result.extras['cost'] = cost
        result.extras['shape_window'] = window      # a window started on this frame
        result.extras['shape_applied'] = applied    # this frame started from a new beta
        if self.seq_plane is not None:  # the stream's one plane: running mean of the fits
            n = self.seq_plane[:3].double()
            result.extras['stream_plane'] = ((n / n.norm()).numpy(), float(self.seq_plane[3]))
        return result

    # ------------------------------------------------------- windowed shape estimation
    def _window_config(self):
        """The sequence shape-window settings (reflect, shape not fixed), or None."""
        return None if self.fixed_betas is not None else self._window_cfg

    @staticmethod
    def _parse_window_config(config, method):
        cfg = config.get('shape_window')
        if method != 'reflect' or not cfg or not cfg.get('frames'):
            return None
        return {'frames': int(cfg['frames']), 'every': int(cfg.get('every', 10)),
                'span': int(cfg.get('span', 30)), 'iters': int(cfg.get('iters', 5)),
                'first': int(cfg.get('first', cfg['frames'])),
                'steps': int(cfg.get('steps', 10 ** 6)),
                'lock_after': int(cfg.get('lock_after', 0))}

    def _shape_window(self, state, data):
        """Re-estimate the stream's beta and plane jointly over several past frames.

        The body's proportions are seen in every frame, its scale in none: one frame's
        keypoints pin beta weakly, and a per-frame estimate pulled towards the running
        mean stays near the prior mean. Here one beta and one plane are fitted to W frames
        spread over the last ``span`` (their body poses fixed; each frame's root rotation
        and translation free, so the body may grow or shrink with the mirror's distance),
        with the shape prior counted once. The solve is spread over the following frames
        (``steps`` Levenberg-Marquardt steps a frame, so no frame pays for all of it); the
        next frame after it finishes starts from it (:meth:`_apply_window`). The stream's
        beta is the mean of the windows' estimates. Returns whether a window started.
        """
        cfg = self._window_config()
        self._shape_buf.append((data, {k: v.detach().double().clone()
                                       for k, v in state.items()}))
        if self._window_job is not None:
            lm = self._window_job
            for _ in range(cfg['steps']):
                if lm.step() or lm.steps >= cfg['iters']:
                    lm.done = True
                    break
            return False
        count = len(self._shape_buf)
        due = self.seq_count - self._last_window >= cfg['every'] or \
            (self._shape_windows == 0 and count >= cfg['first'])
        if count < cfg['first'] or not due:
            return False
        self._last_window = self.seq_count
        pick = np.unique(np.linspace(0, count - 1, min(cfg['frames'], count)).round().astype(int))
        frames = [self._shape_buf[i] for i in pick]
        self._window_job = self._new_window_job(frames, state)
        return True

    def _lock_shape(self, previous):
        """Fix the stream's beta from its shape windows (live streams: the first frame
        ``lock_after`` frames in with no window being solved): the last window's beta alone
        (the one the offline shape pass keeps, see :meth:`estimate_shape`) becomes the
        stream's for good, so the scene is rescaled once instead of at every window. A
        window still being solved is completed first (none is, when fit_frame calls).
        ``previous`` is rescaled to match. Returns (previous, whether beta changed)."""
        previous = self._finish_window(previous)
        if self._last_window_betas is None:
            return previous, False  # no window finished yet: wait for one
        return self._fix_stream_shape(previous, self._last_window_betas.double()), True

    def _fix_stream_shape(self, previous, new):
        """Make ``new`` (1, S) the stream's beta for good (until :meth:`reset`); returns
        ``previous`` (or None) rescaled from the running beta to it."""
        if previous is not None and self.seq_betas is not None:
            previous = self._rescaled(previous, self.seq_betas.double(), new)
        self.fixed_betas = new.float().clone()
        self.seq_betas = new.float().clone()
        self._shape_locked = True
        return previous

    def _finish_window(self, previous):
        """Complete the shape window being solved, if any, and apply it (to ``previous``,
        which is returned, see :meth:`_apply_window`)."""
        lm = self._window_job
        if lm is None:
            return previous
        cfg = self._window_config()
        while not lm.done and lm.steps < cfg['iters']:
            lm.step()
        lm.done = True
        return self._apply_window(previous)[0]

    def _rescaled(self, previous, old, new):
        """``previous`` with the body's shape old -> new (1, S) and the scene scaled by the
        stature ratio about the camera centre (root, plane offset), so every image point
        stays where it was."""
        ratio = self.stature(new) / self.stature(old)                     # (1,)
        prev = {k: v.detach().clone() for k, v in previous.items()}
        with torch.no_grad():
            j_old = self.model64.shaped_joints(old)[:, 0]                  # (1, 3) root
            j_new = self.model64.shaped_joints(new)[:, 0]
        root = prev['transl'].double() + j_old
        prev['transl'] = (ratio[:, None] * root - j_new).to(prev['transl'].dtype)
        prev['betas'] = new.to(prev['betas'].dtype).clone()
        if 'plane' in prev:
            prev['plane'] = prev['plane'].clone()
            prev['plane'][0, 3] = prev['plane'][0, 3] * ratio[0].to(prev['plane'].dtype)
        return prev

    def estimate_shape(self, observations):
        """One beta for a clip: a warm-started pass over ``observations`` with the shape
        windows, then the last window's beta alone (completed if still being solved). The
        last window spans the most frames, with poses fitted at the earlier windows' beta,
        so it supersedes them (the first has 3 frames and the cold start's poses, fitted at
        the mean shape); a live stream averages its windows instead. Returns (1, S).
        The same pass, a frame at a time: :meth:`shape_pass_add` ... :meth:`shape_pass_end`
        (the live stream's worker fits the frames as they arrive)."""
        self.reset()
        for obs in observations:
            self.shape_pass_add(obs)
        return self.shape_pass_end()

    def shape_pass_add(self, obs):
        """One more frame of a shape pass (:meth:`estimate_shape`; :meth:`reset` starts
        one): fitted warm-started from the last; a frame that cannot be fitted is skipped
        and resets the warm start, as :meth:`fit_sequence` does."""
        self._fit_or_skip(obs, self.previous_state)

    def _fit_or_skip(self, obs, previous):
        """:meth:`fit_frame`, or None (logged; the warm start reset) for a frame that
        cannot be fitted."""
        try:
            return self.fit_frame(obs, previous)
        except ValueError as exc:
            LOG.warning('frame %s skipped: %s', obs.frame, exc)
            self.previous_state = None
            return None

    def shape_pass_end(self):
        """The shape pass's beta (1, S): its last window's, completed if still being
        solved; without a window, the running beta. ValueError if no frame was fitted."""
        self._finish_window(None)
        if self._last_window_betas is not None:
            return self._last_window_betas.float().clone()
        if self.seq_betas is None:
            raise ValueError('shape pass: no frame could be fitted')
        return self.seq_betas.clone()

    def _new_window_job(self, frames, state, saved=None):
        state = {k: v.detach().clone() for k, v in state.items()}
        x0, residual_fn, jacobian_fn = self._window_problem(frames, state)
        lm = LevenbergMarquardt(residual_fn, x0, jacobian_fn=jacobian_fn)
        lm.inputs = (frames, state)  # to save and rebuild the job (stream_state)
        if saved is not None:
            for key in ('x', 'r', 'cost', 'lam', 'evaluations', 'steps', 'done'):
                setattr(lm, key, saved[key])
        return lm

    def _apply_window(self, previous):
        """Take a finished window's beta and plane; rescale ``previous`` to match.

        A new stature rescales the scene: scaling the body, its distance and the mirror's
        by the same factor about the camera centre leaves every image point in place, so
        the previous frame's root and plane offset are scaled by the stature ratio and the
        warm start stays consistent. Returns (previous, applied).
        """
        lm = self._window_job
        if lm is None or not lm.done:
            return previous, False
        self._window_job = None
        if not math.isfinite(lm.cost):
            LOG.warning('shape window: non-finite cost, beta kept')
            return previous, False
        nb = self.model.num_betas
        old = self.seq_betas.double()
        self._shape_windows += 1
        a = 1.0 / self._shape_windows
        self._last_window_betas = lm.x[:nb][None].clone()
        new = lm.x[:nb][None] if self._shape_windows == 1 else (1 - a) * old + a * lm.x[:nb]
        self.seq_betas = new.float()
        plane = lm.x[nb:nb + 4].clone()
        plane[:3] = _unit(plane[:3])
        if previous is None:
            self.seq_plane = plane.float()
            return previous, True
        prev = self._rescaled(previous, old, self.seq_betas.double())
        if 'plane' in prev:
            plane[3] = prev['plane'][0, 3].double()
            prev['plane'] = plane[None].to(prev['plane'].dtype)
        self.seq_plane = plane.float()
        return prev, True

    def _window_problem(self, frames, state):
        """The shape window's least-squares problem over ``frames`` [(data, state)].

        Parameters x: beta (S), plane (4), then per frame root rotation (3) and
        translation (3). Returns x0 (P,), residual_fn ((B, P) -> (B, M)) and jacobian_fn
        ((P,), (M,) -> (M, P)), the latter with S + 10 evaluations instead of P + 1.
        """
        w_n = len(frames)
        per_frame = 2 * 2 * 25  # reprojection residuals of one frame (both views)
        real = torch.cat([f[0].real for f in frames])              # (W, 25, 3)
        mirror = torch.cat([f[0].mirror for f in frames])
        sc_r = torch.cat([f[0].scale_real for f in frames])        # (W,)
        sc_m = torch.cat([f[0].scale_mirror for f in frames])
        pose = torch.cat([f[1]['body_pose'] for f in frames])      # (W, 69)
        nb = self.model.num_betas
        x0 = torch.cat([state['betas'].detach().double()[0], state['plane'].detach().double()[0],
                        torch.cat([torch.cat([f[1]['global_orient'], f[1]['transl']], 1)
                                   for f in frames]).reshape(-1)])
        w = self.w
        K = self.K64
        # The problem is solved over several frames (a few steps a frame) while the stream
        # goes on: its residual layout must not change under it, so it keeps the normal
        # prior and stature of its start (a mirror/plane arriving mid-solve once added 3
        # rows that the solver's cached residual lacked). Later windows take the new ones.
        normal_prior = None if self.normal_prior is None else \
            torch.as_tensor(np.array(self.normal_prior, dtype=np.float64))
        height = self.height

        shared = nb + 4  # beta and plane; then per frame: orient (3), transl (3)

        def residual_fn(x):
            r = x.shape[0]
            betas, plane = x[:, :nb], x[:, nb:shared]
            per = x[:, shared:].reshape(r * w_n, 6)
            kp = self.model64(betas=betas.repeat_interleave(w_n, 0),
                              body_pose=pose.repeat(r, 1), global_orient=per[:, :3],
                              transl=per[:, 3:]).keypoints                # (R*W, 25, 3)
            n = _unit(plane[:, :3]).repeat_interleave(w_n, 0)
            d = plane[:, 3].repeat_interleave(w_n, 0)
            kp_m = reflect_points(kp, n, d)[:, FLIP25]
            res = [_reprojection(project(kp, K), real.repeat(r, 1, 1), sc_r.repeat(r),
                                 w['data_sigma']).reshape(r, w_n, -1),
                   _reprojection(project(kp_m, K), mirror.repeat(r, 1, 1), sc_m.repeat(r),
                                 w['data_sigma']).reshape(r, w_n, -1)]
            res = [torch.cat(res, dim=2).reshape(r, -1),  # frame-major: (R, W * 100)
                   100.0 * (plane[:, :3].norm(dim=-1, keepdim=True) - 1.0),
                   math.sqrt(w['betas']) * betas]
            if normal_prior is not None:
                np_t = normal_prior.expand(r, 3)
                res.append(math.sqrt(w['normal_prior'] * w_n) *
                           torch.cross(_unit(plane[:, :3]), np_t, dim=-1))
            if height is not None:
                res.append(math.sqrt(w['height'] * w_n) *
                           (self.stature(betas) - height)[:, None])
            return torch.cat(res, dim=1)

        def jacobian_fn(x, r0):
            # Frame i's residuals depend on the shared parameters and on frame i's own
            # six: one difference per shared parameter, and one per per-frame slot moving
            # that slot in every frame at once (the frames' blocks do not interact).
            h = 1e-6 * (1.0 + x.abs())
            steps = torch.zeros(shared + 6, x.numel(), dtype=x.dtype)
            steps[torch.arange(shared), torch.arange(shared)] = h[:shared]
            for k in range(6):
                idx = shared + k + 6 * torch.arange(w_n)
                steps[shared + k, idx] = h[idx]
            diff = residual_fn(x[None] + steps) - r0[None]                  # (S+6, M)
            jac = torch.zeros(r0.numel(), x.numel(), dtype=x.dtype)
            jac[:, :shared] = (diff[:shared] / h[:shared, None]).T
            for i in range(w_n):
                rows = slice(i * per_frame, (i + 1) * per_frame)
                cols = shared + 6 * i + torch.arange(6)
                jac[rows, cols] = (diff[shared:, rows] / h[cols, None]).T
            return jac

        return x0, residual_fn, jacobian_fn

    def _correct_swaps(self, obs, previous):
        """Undo a detector's left/right swaps before fitting. Returns (observation, count).

        Warm start: a left/right pair whose swapped labels land much nearer the previous
        fit's projection is swapped back. Cold start (two views): a pair that is off the
        mirror's epipolar lines as labelled but on them when swapped is swapped in one of
        the views, and we cannot tell which: it is dropped from both.
        """
        if self.method == 'single' and previous is None:
            return obs, 0
        real, mirror = obs.real.copy(), None if obs.mirror is None else obs.mirror.copy()
        count = 0
        if previous is not None:
            pred_real, pred_mirror = self._predict_2d(previous)
            views = [(real, pred_real, FLIP25_PAIRS)]
            if mirror is not None and pred_mirror is not None:
                views.append((mirror, pred_mirror, FLIP25_PAIRS))
            for kp, pred, pairs in views:
                margin = 60.0 * _person_scale(kp)  # px: 60 per 1000 px of body height
                for a, b in pairs:
                    if kp[a, 2] <= 0 or kp[b, 2] <= 0:
                        continue
                    as_is = (np.linalg.norm(kp[a, :2] - pred[a]) +
                             np.linalg.norm(kp[b, :2] - pred[b]))
                    swapped = (np.linalg.norm(kp[b, :2] - pred[a]) +
                               np.linalg.norm(kp[a, :2] - pred[b]))
                    if swapped + margin < as_is and swapped < 0.5 * as_is:
                        kp[[a, b]] = kp[[b, a]]
                        count += 1
        elif mirror is not None:
            n = self._mirror_view_hint(obs)
            v0 = self.camera.K @ n
            mas = mirror[FLIP25]
            gate = self.w.get('epipolar_gate', 40.0) * _person_scale(mirror)
            for a, b in FLIP25_PAIRS:
                if min(real[a, 2], real[b, 2], mas[a, 2], mas[b, 2]) <= 0:
                    continue
                d = epipolar_distance(real[[a, b, a, b], :2], mas[[a, b, b, a], :2], v0)
                if max(d[0], d[1]) > gate and max(d[2], d[3]) < gate:
                    ma, mb = FLIP25[a], FLIP25[b]
                    real[[a, b], 2] = 0.0
                    mirror[[ma, mb], 2] = 0.0
                    count += 1
        if count == 0:
            return obs, 0
        return Observation(real=real, mirror=mirror, image_size=obs.image_size,
                           stamp=obs.stamp, frame=obs.frame), count

    def _predict_2d(self, state):
        """Projected BODY_25 keypoints of a state: real (25, 2), mirror (25, 2) or None."""
        with torch.no_grad():
            kp = self.model(betas=state['betas'], body_pose=state['body_pose'],
                            global_orient=state['global_orient'],
                            transl=state['transl']).keypoints
            real = project(kp, self.K)[0].numpy().astype(np.float64)
            if 'plane' in state:
                n, d = self._plane(state)
                mirror = project(reflect_points(kp, n, d)[:, FLIP25], self.K)
            elif 'mirror_orient' in state:
                mirror = project(self.model(betas=state['betas'],
                                            body_pose=flip_pose(state['body_pose']),
                                            global_orient=state['mirror_orient'],
                                            transl=state['mirror_transl']).keypoints, self.K)
            else:
                return real, None
        return real, mirror[0].numpy().astype(np.float64)

    def _maybe_reinitialize(self, obs, data, previous, state, cost):
        """Refit from scratch when the warm-started fit looks lost; keep the better fit.

        Two signs of a lost track: a cost spike (over 4x the stream's recent median), judged
        on the frame alone; or (reflect) several keypoints far from this frame's mirror
        triangulation -- a warm start can hold a wrong local minimum, e.g. an arm flipped
        while one view did not see it -- judged with the temporal terms, so a refit must
        also be plausible next to the previous frame.
        """
        spike = len(self._recent_costs) >= 3 and \
            cost > float(self.config.get('spike_factor', 10.0)) * float(
                np.median(self._recent_costs))
        far = 0
        if self.method == 'reflect' and self.seq_count - self._last_reinit_check >= \
                int(self.config.get('reinit_every', 1)):
            self._last_reinit_check = self.seq_count  # checked at most every N frames
            far = self._far_from_triangulation(obs, state)
        if not spike and far < 3:
            return state, cost, False, 0
        self._reinit_reason = 'spike' if spike else 'far'
        if spike:
            cold, iters, cold_cost = self._solve(obs, self._data(obs), None)
        else:
            cold, iters, cold_cost = self._refit_from_triangulation(obs, state, previous)
        if spike:
            better = cold_cost < cost
        else:
            prev = {k: v.detach() for k, v in previous.items()}
            with torch.no_grad():
                full_warm = float(self._objective(state, data, {}, prev)[0][0])
                full_cold = float(self._objective(cold, data, {}, prev)[0][0])
            better = full_cold < full_warm and self._far_from_triangulation(obs, cold) < far
        if better:
            return cold, cold_cost, True, iters
        return state, cost, False, iters

    def _solve(self, obs, data, previous):
        """Run the stages from a cold or warm start. Returns state, evaluations, and the
        cost without temporal terms (comparable between cold and warm solutions)."""
        iterations = 0
        if previous is None:
            state, iterations = self._cold_start(obs, data)
            stages = self.config['stages'][self._family()]
        else:
            state = {k: v.detach().clone() for k, v in previous.items()}
            shape_frame = self.seq_count % int(self.config.get('shape_every', 1)) == 0 and \
                self._window_config() is None
            stages = self.config['stages'][self._family() + ('_warm_shape' if shape_frame
                                                             else '_warm')]
        prev = None if previous is None else {k: v.detach() for k, v in previous.items()}
        self._init_pose = state['body_pose'].detach().clone() if self.method.startswith(
            'paper') and previous is None else None
        for stage in stages:
            iterations += self._run_stage(state, data, stage, prev)
        with torch.no_grad():
            cost, _ = self._objective(state, data, {}, None)
        return state, iterations, float(cost[0])

    def _far_from_triangulation(self, obs, state, far_m=0.2):
        """How many keypoints of the fit are far from this frame's mirror triangulation.

        Triangulates the keypoints seen in both views with the fitted plane normal, aligns
        the scale, and counts keypoints farther than ``far_m`` from the fit.
        """
        mirror_as_real = obs.mirror[FLIP25]
        both = (obs.real[:, 2] > 0) & (mirror_as_real[:, 2] > 0)
        n = _unit(state['plane'][:, :3])[0].double().numpy()
        dist = epipolar_distance(obs.real[:, :2], mirror_as_real[:, :2], self.camera.K @ n)
        both &= dist < self.w.get('epipolar_gate', 40.0) * _person_scale(obs.mirror)
        if both.sum() < 6:
            return 0
        X, _, _ = finit.triangulate_with_mirror(obs.real[both, :2], mirror_as_real[both, :2],
                                                self.camera.K, n)
        with torch.no_grad():
            kp = self.model(betas=state['betas'], body_pose=state['body_pose'],
                            global_orient=state['global_orient'],
                            transl=state['transl']).keypoints[0].numpy().astype(np.float64)
        fit = kp[both]
        scale = float((X * fit).sum() / max((X * X).sum(), 1e-12))
        return int((np.linalg.norm(scale * X - fit, axis=1) > far_m).sum())

    def fit_sequence(self, observations, independent=False, progress=None, shape_first=None,
                     backward=None):
        """Fit frames in order; warm-started unless ``independent``. Returns FitResults.

        A frame that cannot be fitted (ValueError) gives None and resets the warm start.
        ``shape_first`` (default: config ``shape_first``; reflect sequences only): a first
        warm-started pass over that many frames estimates beta (the shape windows), then
        the whole sequence is fitted with that one beta fixed. Live streams cannot look
        ahead and refine beta as they go; each change of beta rescales the scene, so a
        sequence fitted offline is more consistent with one shape throughout.
        ``backward`` (default: config ``sequence_backward``; warm-started sequences): also
        fit the frames in reverse order, warm-started from the end, and keep for each
        frame the pass of lower cost (data and priors, no temporal terms) summed over the
        frames within ``sequence_backward_window`` of it (0: that frame alone; a window
        switches passes less often, so fewer seams in the trajectory). A warm start
        carries a wrong early solution forward for many frames (a cold fit of an
        ambiguous first frame); the reverse pass starts from frames where the track has
        settled. Doubles the fitting time; ``extras['pass']`` says which pass a frame took.
        """
        if shape_first is None:
            shape_first = int(self.config.get('shape_first', 0))
        if backward is None:
            backward = bool(self.config.get('sequence_backward', False))
        if shape_first and not independent and self._window_config() is not None and \
                len(observations) > 1:
            betas = self.estimate_shape(observations[:shape_first])
            try:
                self.set_shape(betas)
                return self.fit_sequence(observations, progress=progress, shape_first=0,
                                         backward=backward)
            finally:
                self.set_shape(None)
        results = self._fit_pass(observations, independent, progress)
        if backward and not independent and len(observations) > 2:
            reverse = self._fit_pass(observations[::-1], False, None)[::-1]
            half = int(self.config.get('sequence_backward_window', 0))
            cf = [None if r is None else r.extras['cost'] for r in results]
            cb = [None if r is None else r.extras['cost'] for r in reverse]
            for t, (fw, bw) in enumerate(zip(results, reverse)):
                if fw is not None:
                    fw.extras['pass'] = 'forward'
                if prefers_reverse(cf, cb, t, half):
                    bw.extras['pass'] = 'backward'
                    results[t] = bw
        return results

    def _fit_pass(self, observations, independent, progress):
        """One pass over the frames in the given order (from a fresh stream state)."""
        self.reset()
        results = []
        for obs in observations:
            results.append(self._fit_or_skip(obs, None if independent else
                                             self.previous_state))
            if independent:
                self.reset()
            if progress is not None:
                progress()
        return results

    # --------------------------------------------------------------- internals
    def _family(self):
        return 'paper' if self.method.startswith('paper') else self.method

    def _data(self, obs):
        real = torch.as_tensor(obs.real, dtype=torch.float64)[None]
        mirror = None if obs.mirror is None else torch.as_tensor(obs.mirror,
                                                                 dtype=torch.float64)[None]
        sm = _person_scale(obs.mirror) if obs.mirror is not None else 1.0
        return _Data(real=real, mirror=mirror,
                     scale_real=torch.tensor([_person_scale(obs.real)], dtype=torch.float64),
                     scale_mirror=torch.tensor([sm], dtype=torch.float64))

    def _new_state(self, orient, transl):
        s = {
            'betas': torch.zeros(1, self.model.num_betas),
            'global_orient': torch.as_tensor(orient, dtype=torch.float32).reshape(1, 3),
            # The inverse-kinematics stage starts from SMPL's zero pose: its straight limbs
            # reach the triangulated joints without passing a bent-elbow local minimum.
            'body_pose': torch.zeros(1, 69),
            'transl': torch.as_tensor(transl, dtype=torch.float32).reshape(1, 3),
        }
        if self.seq_betas is not None:
            s['betas'] = self.seq_betas.clone()
        return s

    def _mirror_view_hint(self, obs):
        """Normal and plane to start from: the sequence's plane, the prior, or this frame."""
        if self.seq_plane is not None:
            n = self.seq_plane[:3].numpy().astype(np.float64)
            return n / np.linalg.norm(n)
        if self.normal_prior is not None:
            return self.normal_prior
        both = (obs.real[:, 2] > 0) & (obs.mirror[FLIP25, 2] > 0)
        if both.sum() < 2:
            raise ValueError('fewer than 2 keypoints visible in both views')
        # RANSAC, not least squares: one swapped or outlying pair tilted the least-squares
        # v0 by 10-45 deg (seeds 0-5, 10 frames each: max 45 deg -> 2.3 deg), and a cold
        # start from such a plane lands far off (seed 3: 377 mm MPJPE for 8 frames).
        try:
            v0 = estimate_vanishing_point(
                obs.real[both, :2], obs.mirror[FLIP25][both, :2],
                np.minimum(obs.real[both, 2], obs.mirror[FLIP25][both, 2])).v
        except ValueError:  # all segments too short or parallel: the least-squares point
            lines = correspondence_lines(obs.real[both, :2], obs.mirror[FLIP25][both, :2])
            v0 = vanishing_point(lines, np.minimum(obs.real[both, 2],
                                                   obs.mirror[FLIP25][both, 2]))
        return normal_from_vp(v0, self.camera.K)

    def _cold_start(self, obs, data):
        if self.method == 'reflect':
            return self._reflect_init(obs, data), 0
        if self.method.startswith('paper') and self.config.get('paper_init') == 'triangulation':
            # The same starting point as reflect (there is no CNN to start from), then the
            # published objective: the formulations differ in their objective only.
            saved = self.method
            self.method = 'reflect'
            try:
                state = self._reflect_init(obs, data)
            finally:
                self.method = saved
            n, d = self._plane(state)
            with torch.no_grad():
                root = self.model(betas=state['betas']).rest_root
                orient, _, transl = reflect_body_params(state['global_orient'],
                                                        state['body_pose'], state['transl'],
                                                        root, n[0], d[0])
            del state['plane']
            state['mirror_orient'], state['mirror_transl'] = orient.float(), transl.float()
            return state, 0
        state, iters = self._single_view_init(obs.real, data.real, data.scale_real)
        if self.method.startswith('paper'):
            mstate, miters = self._single_view_init(obs.mirror, data.mirror, data.scale_mirror)
            state['mirror_orient'] = mstate['global_orient']
            state['mirror_transl'] = mstate['transl']
            iters += miters
        return state, iters

    def _triangulate(self, obs, data, normal, ref):
        """Triangulate the keypoints seen in both views (epipolar-gated) into data.X3d.

        Scaled to the reference body ``ref`` (25, 3). Returns (points (25, 3), valid (25,)
        bool, plane offset d), in metres.
        """
        mirror_as_real = obs.mirror[FLIP25]
        both = (obs.real[:, 2] > 0) & (mirror_as_real[:, 2] > 0)
        # Epipolar gate: drop pairs off their line through v0 (swaps, outliers).
        v0 = self.camera.K @ normal
        dist = epipolar_distance(obs.real[:, :2], mirror_as_real[:, :2], v0)
        gate = self.w.get('epipolar_gate', 40.0) * float(data.scale_mirror[0])
        consistent = both & (dist < gate)
        for candidate in (consistent, both):  # the gated set, else all pairs
            if candidate.sum() < 4:
                continue
            conf = np.minimum(obs.real[candidate, 2], mirror_as_real[candidate, 2])
            X, d, _ = finit.triangulate_with_mirror(obs.real[candidate, :2],
                                                    mirror_as_real[candidate, :2],
                                                    self.camera.K, normal, conf)
            full = np.zeros((25, 3))
            full[candidate] = X
            try:
                scale = finit.body_scale(full, ref, candidate)
            except ValueError:
                continue
            break
        else:
            raise ValueError('too few keypoints visible in both views to triangulate a body')
        full *= scale
        w3d = np.zeros(25)
        w3d[candidate] = conf
        data.X3d = torch.as_tensor(full, dtype=torch.float64)[None]
        data.w3d = torch.as_tensor(w3d, dtype=torch.float64)[None]
        return full, candidate.copy(), d * scale

    def _refit_from_triangulation(self, obs, state, previous):
        """A cheaper re-initialization: inverse kinematics from the current fit towards this
        frame's triangulated keypoints, then the warm stage. Returns (state, evals, cost)."""
        data = self._data(obs)
        n = _unit(state['plane'][:, :3])[0].double().numpy()
        with torch.no_grad():
            ref = self.model(betas=state['betas'], body_pose=state['body_pose'],
                             global_orient=state['global_orient'],
                             transl=state['transl']).keypoints[0].numpy().astype(np.float64)
        self._triangulate(obs, data, n, ref)  # scaled like the current fit
        refit = {k: v.detach().clone() for k, v in state.items()}
        evals = 0
        for stage in self.config['stages']['reflect_init']:
            evals += self._run_stage(refit, data, stage, None)
        prev = {k: v.detach() for k, v in previous.items()}
        for stage in self.config['stages']['reflect_warm']:
            evals += self._run_stage(refit, data, stage, prev)
        with torch.no_grad():
            cost = float(self._objective(refit, data, {}, None)[0][0])
        return refit, evals, cost

    def _reflect_init(self, obs, data):
        normal = self._mirror_view_hint(obs)
        if self.seq_betas is not None:
            with torch.no_grad():
                ref = self.model(betas=self.seq_betas).keypoints[0].numpy().astype(np.float64)
        else:
            ref = self.rest_kp
        full, valid, d = self._triangulate(obs, data, normal, ref)
        # Root hypotheses: the rest body aligned on the torso, or on the pelvis and legs (a
        # bent-over body aligned on its torso has its legs in the air); an inverse-
        # kinematics stage on the triangulated keypoints from each, keep the best.
        hyps = []
        for mask in (TORSO_MASK, LEGS_MASK):
            part = valid & mask
            if part.sum() < 3:
                continue
            rot, t = finit.robust_kabsch(ref[part], full[part])
            orient = matrix_to_axis_angle(torch.as_tensor(rot[None]))[0].numpy()
            hyps.append(self._new_state(orient, t + rot @ self.rest_root - self.rest_root))
        if not hyps:
            raise ValueError('too few triangulated torso or leg keypoints')
        state = {k: torch.cat([h[k] for h in hyps]) for k in hyps[0]}  # (H, ...) rows
        plane = self.seq_plane.clone()[None] if self.seq_plane is not None else \
            torch.tensor([[*normal, d]], dtype=torch.float32)
        state['plane'] = plane.expand(len(hyps), -1).clone()
        for stage in self.config['stages']['reflect_init']:
            self._run_stage(state, data, stage, None, per_row=True)
        with torch.no_grad():
            cost = self._objective(state, data, {'data3d': True}, None)[0]
        best = int(torch.argmin(cost))  # the first of equal costs, as before
        return {k: v[best:best + 1].detach().clone() for k, v in state.items()}

    def _single_view_init(self, kp, kp_t, scale):
        """Root hypotheses (four facings) for one view; keep the best after a short fit."""
        hyps = finit.upright_root_hypotheses()
        depth = finit.depth_from_torso(kp, self.camera.K, torso_length_m=0.52)
        hip = kpfmt.BODY25.index('mid_hip')
        centre = kp[hip, :2] if kp[hip, 2] > 0 else kp[kp[:, 2] > 0, :2].mean(0)
        ray = np.linalg.solve(self.camera.K, np.array([centre[0], centre[1], 1.0]))
        root = ray * depth
        b = len(hyps)
        orient = matrix_to_axis_angle(torch.as_tensor(hyps))
        state = {
            'betas': torch.zeros(b, self.model.num_betas),
            'global_orient': orient.float(),
            'body_pose': self.neutral.expand(b, -1).clone(),
            'transl': torch.as_tensor(np.tile(root - self.rest_root, (b, 1)),
                                      dtype=torch.float32),
        }
        data = _Data(real=kp_t.expand(b, -1, -1), mirror=None, scale_real=scale.expand(b),
                     scale_mirror=scale.expand(b))
        iters = 0
        saved = self.method
        self.method = 'single'  # hypotheses are scored on this view alone
        try:
            for stage in self.config['stages']['hypotheses']:
                iters += self._run_stage(state, data, stage, None, per_row=True)
            with torch.no_grad():
                total, _ = self._objective(state, data, {'torso_only': True}, None)
        finally:
            self.method = saved
        best = int(torch.argmin(total))
        return {k: v[best:best + 1].detach().clone() for k, v in state.items()}, iters

    def _run_stage(self, state, data, stage, prev, per_row=False):
        """One stage: Levenberg-Marquardt over the stage's parameters (float64).

        With ``per_row`` the batch rows of ``state`` are independent problems (hypotheses),
        solved in lockstep (:func:`levenberg_marquardt_rows`: the same steps as one after
        the other, in far fewer model calls).
        """
        names = [p for p in stage['params'] if p in state and not (
            p == 'betas' and self.fixed_betas is not None)]
        if not names:
            return 0
        fixed = {k: v.detach().double() for k, v in state.items()}
        sizes = [fixed[k].shape[1] for k in names]
        x0 = torch.cat([fixed[k] for k in names], dim=1)  # (R, P)

        def residuals(x, rows=None):
            """(N, P) -> (N, M); ``rows``: the problem (batch row of state) of each."""
            st = {k: v.expand(x.shape[0], -1) if rows is None else v[rows]
                  for k, v in fixed.items()}
            for k, part in zip(names, torch.split(x, sizes, dim=1)):
                st[k] = part
            rows_data = data if rows is None else data.take(rows)
            return torch.cat(list(self._residuals(st, rows_data, stage, prev).values()), dim=1)
        if per_row:
            x, costs, n = levenberg_marquardt_rows(residuals, x0, int(stage['iters']),
                                                   rel_tol=float(stage.get('rel_tol', 1e-7)))
            keep = torch.isfinite(costs)
        else:
            x, cost, n = levenberg_marquardt(residuals, x0[0], int(stage['iters']),
                                             rel_tol=float(stage.get('rel_tol', 1e-7)),
                                             broyden=bool(stage.get('broyden', False)))
            x, keep = x[None], torch.tensor([math.isfinite(cost)])
        if not keep.all():
            LOG.warning('stage %s: non-finite cost, parameters kept', stage.get('name'))
        for k, part in zip(names, torch.split(x, sizes, dim=1)):
            state[k] = state[k].clone()
            state[k][keep] = part[keep].to(state[k].dtype)
        return n

    def _plane(self, state):
        p = state['plane']
        return _unit(p[:, :3]), p[:, 3]

    def _objective(self, state, data, stage, prev):
        """Total cost per batch row (B,) = sum of squared residuals, and the terms' costs."""
        terms = self._residuals({k: v.double() for k, v in state.items()}, data, stage, prev)
        costs = {k: (v ** 2).sum(-1) for k, v in terms.items()}
        return sum(costs.values()), costs

    def _residuals(self, state, data, stage, prev):
        """Weighted residuals whose squares sum to the objective; name -> (B, M).

        Objective: L_2d (+ L_2d') + priors (+ L_s, L_n for the paper formulations; the
        plane prior for reflect). Robust terms use r * sigma / sqrt(sigma^2 + r^2), whose
        square is exactly Geman-McClure; norm terms (L_s, L_n) use (|x|^2 + eps)^(1/4),
        whose square is |x|.
        """
        w = self.w
        model = self.model64
        method = self.method
        paper = method.startswith('paper')
        betas, pose = state['betas'], state['body_pose']
        b = betas.shape[0]
        K = self.K64
        if paper:
            # One forward for both bodies: shared beta, theta' = S(theta), free R', T'.
            out = model(betas=torch.cat([betas, betas]),
                        body_pose=torch.cat([pose, flip_pose(pose)]),
                        global_orient=torch.cat([state['global_orient'],
                                                 state['mirror_orient']]),
                        transl=torch.cat([state['transl'], state['mirror_transl']]))
            kp, kp_m = out.keypoints[:b], out.keypoints[b:]
            joints, joints_m = out.joints[:b], out.joints[b:]
        else:
            out = model(betas=betas, body_pose=pose, global_orient=state['global_orient'],
                        transl=state['transl'])
            kp, joints = out.keypoints, out.joints
        res = {}
        real = data.real
        if stage.get('torso_only'):
            mask = torch.as_tensor(TORSO_MASK, dtype=real.dtype)[None, :, None]
            real = torch.cat([real[..., :2], real[..., 2:] * mask], -1)
        if stage.get('data3d'):
            diff = (kp - data.X3d) * torch.sqrt(w['kp3d'] * data.w3d)[..., None]
            res['kp3d'] = _robust(diff, math.sqrt(w['kp3d']) * w['kp3d_sigma']).reshape(b, -1)
        else:
            res['data'] = _reprojection(project(kp, K), real, data.scale_real, w['data_sigma'])
        if method == 'reflect' and not stage.get('data3d'):
            plane = state['plane']
            n, d = _unit(plane[:, :3]), plane[:, 3]
            kp_m = reflect_points(kp, n, d)[:, FLIP25]
            res['data_m'] = _reprojection(project(kp_m, K), data.mirror, data.scale_mirror,
                                          w['data_sigma'])
            res['plane_norm'] = 100.0 * (plane[:, :3].norm(dim=-1, keepdim=True) - 1.0)
            if self.normal_prior is not None:
                np_t = torch.as_tensor(self.normal_prior).expand_as(n)
                res['normal'] = math.sqrt(w['normal_prior']) * torch.cross(n, np_t, dim=-1)
            if self.seq_plane is not None:
                res['plane_seq'] = math.sqrt(self._seq_weight()) * (
                    plane - self.seq_plane.double())
        if paper and not stage.get('torso_only'):
            res['data_m'] = _reprojection(project(kp_m, K), data.mirror, data.scale_mirror,
                                          w['data_sigma'])
            counterpart = joints_m[:, FLIP24]
            if method in ('paper-nonormal', 'paper'):
                res['L_s'] = _symmetry_residuals(joints, counterpart, w['mirror_symmetry'])
            if method == 'paper' and self.normal_prior is not None:
                res['L_n'] = _normal_residuals(torch.as_tensor(self.normal_prior), joints,
                                               counterpart, w['mirror_normal'])
        # Priors.
        res['limits'] = math.sqrt(w['joint_limits']) * (torch.relu(self.lo64 - pose) +
                                                        torch.relu(pose - self.hi64))
        if paper and self._init_pose is not None:
            res['L_p'] = math.sqrt(w['paper_pose_l2']) * (pose - self._init_pose.double())
        else:
            res['pose'] = math.sqrt(w['pose_l2']) * (pose - self.neutral.double())
        if self.seq_betas is not None:
            res['betas_seq'] = math.sqrt(self._seq_weight()) * (betas - self.seq_betas.double())
            res['betas'] = math.sqrt(w['betas'] / max(self.seq_count, 1)) * betas
        else:
            res['betas'] = math.sqrt(w['betas']) * betas
        if self.height is not None:
            res['height'] = math.sqrt(w['height']) * (self.stature(betas) - self.height)[:, None]
        if prev is not None:
            res['smooth_pose'] = math.sqrt(w['smooth_pose']) * (pose - prev['body_pose'].double())
            res['smooth_transl'] = math.sqrt(w['smooth_transl']) * (
                state['transl'] - prev['transl'].double())
        return res

    def _seq_weight(self):
        return self.w['sequence_shape'] * min(self.seq_count, 30) / 30.0

    def _update_sequence(self, state):
        self.seq_count += 1
        a = 1.0 / self.seq_count
        betas = state['betas'].detach()
        if self.seq_betas is None:
            self.seq_betas = betas.clone()
        elif not self._shape_windows and self.fixed_betas is None:
            # (once windows run, they alone set beta)
            self.seq_betas = (1 - a) * self.seq_betas + a * betas
        if 'plane' in state:
            plane = state['plane'].detach()[0].clone()
            plane[:3] = _unit(plane[:3])
            self.seq_plane = plane if self.seq_plane is None else \
                (1 - a) * self.seq_plane + a * plane

    def _result(self, state, obs, iterations, time_ms):
        with torch.no_grad():
            s = {k: v.detach() for k, v in state.items()}
            out = self.model(betas=s['betas'], body_pose=s['body_pose'],
                             global_orient=s['global_orient'], transl=s['transl'])
            kp = out.keypoints
            if self.method == 'reflect':
                n, d = self._plane(s)
                m_orient, m_pose, m_transl = reflect_body_params(
                    s['global_orient'], s['body_pose'], s['transl'], out.rest_root, n[0], d[0])
                normal, offset = n[0].numpy().astype(np.float64), float(d[0])
            elif self.method.startswith('paper'):
                m_orient, m_pose, m_transl = s['mirror_orient'], flip_pose(s['body_pose']), \
                    s['mirror_transl']
            if self.method != 'single':
                mout = self.model(betas=s['betas'], body_pose=m_pose, global_orient=m_orient,
                                  transl=m_transl)
                kp_m, joints_m = mout.keypoints, mout.joints
            if self.method.startswith('paper'):
                seg = joints_m[0, FLIP24] - out.joints[0]
                ni = _unit(seg)
                normal_t = _unit(ni.mean(0))
                if normal_t[2] > 0:
                    normal_t = -normal_t
                mid = 0.5 * (joints_m[0, FLIP24] + out.joints[0])
                normal = normal_t.numpy().astype(np.float64)
                offset = float((mid @ normal_t).mean())
        real_px = project(kp, self.K)[0].numpy()
        res_real = _median_px(real_px, obs.real)
        real = _params(s, 'global_orient', 'body_pose', 'transl')
        if self.method == 'single':
            return FitResult(real=real, mirror=None, plane_normal=None, plane_offset=None,
                             joints=out.joints[0].numpy().astype(np.float64),
                             keypoints=kp[0].numpy().astype(np.float64), mirror_joints=None,
                             mirror_keypoints=None, reproj_px_real=res_real,
                             reproj_px_mirror=None, iterations=iterations, time_ms=time_ms,
                             method=self.method)
        res_m = _median_px(project(kp_m, self.K)[0].numpy(), obs.mirror)
        mirror = BodyParams(s['betas'][0].numpy(), m_orient[0].numpy(), m_pose[0].numpy(),
                            m_transl[0].numpy())
        return FitResult(real=real, mirror=mirror, plane_normal=normal, plane_offset=offset,
                         joints=out.joints[0].numpy().astype(np.float64),
                         keypoints=kp[0].numpy().astype(np.float64),
                         mirror_joints=joints_m[0].numpy().astype(np.float64),
                         mirror_keypoints=kp_m[0].numpy().astype(np.float64),
                         reproj_px_real=res_real, reproj_px_mirror=res_m,
                         iterations=iterations, time_ms=time_ms, method=self.method)


def prefers_reverse(forward, reverse, t, half):
    """Whether frame t takes the reverse pass's fit: it has one, and the forward pass has
    none or a higher cost summed over the frames within ``half`` of t. forward, reverse:
    per-frame costs in frame order, None where a pass has no fit (counted as infinite)."""
    if reverse[t] is None:
        return False
    if forward[t] is None:
        return True
    lo, hi = max(t - half, 0), t + half + 1

    def total(costs):
        return sum(float('inf') if c is None else c for c in costs[lo:hi])
    return total(reverse) < total(forward)


def _robust(r, sigma):
    """Residual whose square is Geman-McClure: r * sigma / sqrt(sigma^2 + r^2)."""
    return r * sigma / torch.sqrt(sigma * sigma + r * r)


def _reprojection(pred, observed, scale, sigma):
    """sqrt(conf)-weighted robust reprojection residuals (B, 2K); their squares sum to
    losses.reprojection_loss."""
    res = (pred - observed[..., :2]) / scale[:, None, None]
    out = _robust(res, sigma) * torch.sqrt(observed[..., 2:3])
    return out.reshape(out.shape[0], -1)


def _sqrt_norm(v, eps=1e-10):
    """(|v|^2 + eps)^(1/4): its square is the norm |v| (smooth at 0)."""
    return ((v ** 2).sum(-1) + eps) ** 0.25


def _symmetry_residuals(joints, counterpart, weight):
    """L_s as residuals (B, 2 N^2); squares sum to weight * losses.mirror_symmetry_loss."""
    seg = counterpart - joints
    n = seg / seg.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    p = 0.5 * (counterpart + joints)
    nj = n.shape[1]
    cross = torch.cross(n[:, :, None].expand(-1, -1, nj, -1),
                        n[:, None, :].expand(-1, nj, -1, -1), dim=-1)
    coplanar = ((p[:, None, :] - p[:, :, None]) * n[:, :, None]).sum(-1, keepdim=True)
    scale = math.sqrt(weight / (nj * nj))
    b = joints.shape[0]
    return scale * torch.cat([_sqrt_norm(cross).reshape(b, -1),
                              _sqrt_norm(coplanar).reshape(b, -1)], dim=1)


def _normal_residuals(normal, joints, counterpart, weight):
    """L_n as residuals (B, N); squares sum to weight * losses.mirror_normal_loss."""
    seg = counterpart - joints
    ni = seg / seg.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    c = torch.cross(normal.to(ni.dtype).expand_as(ni), ni, dim=-1)
    return math.sqrt(weight / ni.shape[1]) * _sqrt_norm(c)


def _params(s, orient, pose, transl):
    return BodyParams(s['betas'][0].numpy(), s[orient][0].numpy(), s[pose][0].numpy(),
                      s[transl][0].numpy())


def _median_px(pred, obs):
    vis = obs[:, 2] > 0
    if not vis.any():
        return float('nan')
    return float(np.median(np.linalg.norm(pred[vis] - obs[vis, :2], axis=1)))


def observations_from_scene(scene):
    """Observations of a synthetic :class:`~mirror_pose_ros.synth.scene.Scene`."""
    return [Observation(real=scene.kp2d[t], mirror=scene.mirror_kp2d[t],
                        image_size=scene.image_size, stamp=t / 30.0, frame=f'{t:06d}')
            for t in range(scene.frames)]


def clone_config(config):
    return copy.deepcopy(config)
