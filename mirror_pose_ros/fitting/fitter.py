"""The fitter: one body (and its reflection) per frame, warm-started along a stream.

:class:`MirrorFitter` is a thin facade over rooms of one job each: the formulation
(:mod:`.formulations`: single, paper-*, reflect, and their data terms), the residual terms
(:mod:`.residuals`), the stage schedules and their runner (:mod:`.stages`), cold starts
(:mod:`.cold_start`), track keeping (:mod:`.tracking`), the stream's shape (:mod:`.shape`)
and whole sequences (:mod:`.sequence`). ``fit_frame`` fits one observation (warm-started
when ``previous`` is given); ``fit_sequence`` a clip, with one beta and one plane per
sequence. Stage schedules and weights come from ``config/fitting.yaml``.
"""

import collections
import copy
import time
from typing import Optional, TYPE_CHECKING

import numpy as np
import torch

from mirror_pose_ros.body.keypoints import FLIP
from mirror_pose_ros.body.limits import body_pose_limits, neutral_body_pose
from mirror_pose_ros.fitting import fast
from mirror_pose_ros.fitting.cold_start import ColdStart
from mirror_pose_ros.fitting.formulations import FORMULATIONS, METHODS, unit
from mirror_pose_ros.fitting.sequence import prefers_reverse, Sequence
from mirror_pose_ros.fitting.shape import ShapePolicy
from mirror_pose_ros.fitting.stages import load_config, StageRunner
from mirror_pose_ros.fitting.state import body_key, Data, Frame
from mirror_pose_ros.fitting.tracking import Tracking
from mirror_pose_ros.geometry.camera import project
from mirror_pose_ros.geometry.mirror import reflect_points
from mirror_pose_ros.types import BodyParams, Camera, FitResult, Observation

if TYPE_CHECKING:
    from mirror_pose_ros.body.model import BodyModel

__all__ = ['MirrorFitter', 'METHODS', 'load_config', 'observations_from_scene',
           'prefers_reverse']


FLIP24 = np.array(FLIP['smpl24'])


class MirrorFitter(ShapePolicy, Tracking, ColdStart, StageRunner, Sequence):
    """Fit SMPL bodies to a person and their reflection.

    Args:
        model: :class:`~mirror_pose_ros.body.model.BodyModel`.
        camera: :class:`~mirror_pose_ros.types.Camera`.
        method: one of METHODS.
        normal_prior: (3,) mirror normal from vanishing points (camera frame), or None.
        height: the subject's known stature in metres (fixes beta's scale), or None.
        scene_height: ``height`` is the scene's (another pair's mirror offset, not a
            measurement): held by the softer weight ``scene_height`` (config weights).
        config: dict from :func:`load_config` (default: config/fitting.yaml).
    """

    def __init__(self, model: 'BodyModel', camera: Camera, method: str = 'reflect',
                 normal_prior: Optional[np.ndarray] = None, height: Optional[float] = None,
                 config: Optional[dict] = None, scene_height: bool = False):
        if method not in FORMULATIONS:
            raise ValueError(f'unknown method {method!r}; choose from {METHODS}')
        if not isinstance(camera, Camera):
            raise ValueError('camera must be a mirror_pose_ros.types.Camera')
        self.model = model
        self.camera = camera
        self.method = method
        self.form = FORMULATIONS[method]  # what is optimised (formulations.py)
        self.config = config or load_config()
        # after how many frames of a stream the early-track check runs (_maybe_restart);
        # off while a sequence with a reverse pass is fitted (SequenceRun.run)
        self.restart_checks = tuple(int(n) for n in self.config.get('restart_checks', ()))
        # (fitter) -> bool, or None: whether a due check may run on this frame (a live
        # stream defers it while frames are late, and skips it where a cold start does not
        # fit its frame budget); a deferred check runs on the next frame allowed
        self.restart_gate = None
        self.cold_ms = 50.0  # how long its cold starts and checks take (_note_cold_ms)
        self.w = self.config['weights']
        fast.limit_blas_threads(int(self.config.get('blas_threads', 1)))
        self.K = torch.as_tensor(camera.K, dtype=torch.float32)
        self.K64 = torch.as_tensor(camera.K, dtype=torch.float64)
        self.model64 = model.double_precision()
        self.normal_prior = None if normal_prior is None else \
            np.asarray(normal_prior, dtype=np.float64) / np.linalg.norm(normal_prior)
        # (match_scale sets a scene's stature and its weight; reset restores these)
        self.given = (height, self._height_weights(scene_height))
        self.height = height
        lo, hi = body_pose_limits()
        self.lo = torch.as_tensor(lo, dtype=torch.float32)
        self.hi = torch.as_tensor(hi, dtype=torch.float32)
        self.lo64, self.hi64 = torch.as_tensor(lo), torch.as_tensor(hi)
        self.neutral = torch.as_tensor(neutral_body_pose(), dtype=torch.float32)[None]
        # the same in float64 numpy, once (fast.Problem reads them every stage)
        self.limits_np = (self.lo64.numpy(), self.hi64.numpy(),
                          self.neutral.double().numpy()[0])
        with torch.no_grad():
            rest = model()  # betas = 0, zero pose: the start of the reflect initialization
        self.rest_kp = rest.keypoints[0].numpy().astype(np.float64)
        self.rest_root = rest.rest_root[0].numpy().astype(np.float64)
        self._stature_ids = self._stature_vertices()
        self.fixed_betas = None
        self._shape_locked = False  # fixed_betas came from _lock_shape (reset clears it)
        self._window_cfg = self._parse_window_config(self.config, self.form)  # parsed once
        self.reset()

    def _height_weights(self, scene):
        """The weights with the stature's: a known one's (``height``) or, for ``scene``,
        the scene's (``scene_height``: a stature from another pair's mirror offset, good
        to ~1 cm, not to the ~0.5 mm a measured one is held to)."""
        w = self.config['weights']
        return {**w, 'height': w.get('scene_height', w['height'])} if scene else w

    def set_camera(self, camera: Camera) -> None:
        """New intrinsics for the same stream (a refined calibration); the warm start stays."""
        self.camera = camera
        self.K = torch.as_tensor(camera.K, dtype=torch.float32)
        self.K64 = torch.as_tensor(camera.K, dtype=torch.float64)
        self._predicted = None

    # ----------------------------------------------------------------- stream state

    def reset(self) -> None:
        """Forget the stream: running beta / plane means and the previous frame (and a
        beta the stream locked, :meth:`_lock_shape`; one given by :meth:`set_shape`
        stays)."""
        if self._shape_locked:
            self.fixed_betas = None
        self._shape_locked = False
        self.height, self.w = self.given
        self._predicted = None  # (state, real (25, 2), mirror (25, 2) or None) of a result
        self.seq_betas = None if self.fixed_betas is None else self.fixed_betas.clone()
        self.seq_plane = None
        self.seq_count = 0
        self.previous_state = None
        self._before_previous = None
        self._recent_costs = collections.deque(maxlen=30)
        self._last_reinit_check = -10 ** 9
        self._reinit_interval = int(self.config.get('reinit_every', 1))
        self._cold_pending = False  # a check found no cold start: try one next frame
        self._spike_deferrals = 0  # spike refits the live frame budget put off in a row
        self._checks_done = 0  # of restart_checks, this stream
        window = self._window_config()
        self._shape_buf = collections.deque(maxlen=window['span'] if window else 1)
        self._shape_windows = 0
        self._last_window = 0
        self._window_job = None
        self._last_window_betas = None
        self._last_window_offset = None

    def stream_state(self) -> dict:
        """Everything a warm-started stream carries from frame to frame (for --resume)."""
        def copy_(v):
            return None if v is None else {k: t.clone() for k, t in v.items()} \
                if isinstance(v, dict) else v.clone()
        return {'previous_state': copy_(self.previous_state),
                'before_previous': copy_(self._before_previous),
                'seq_betas': copy_(self.seq_betas),
                'seq_plane': copy_(self.seq_plane), 'seq_count': self.seq_count,
                'recent_costs': list(self._recent_costs),
                'last_reinit_check': self._last_reinit_check,
                'reinit_interval': self._reinit_interval,
                'cold_pending': self._cold_pending,
                'checks_done': self._checks_done,
                'shape_buf': [(copy.copy(d), copy_(st)) for d, st in self._shape_buf],
                'shape_windows': self._shape_windows, 'last_window': self._last_window,
                'window_job': None if self._window_job is None else {
                    'inputs': self._window_job.inputs, **{
                        k: getattr(self._window_job, k)
                        for k in ('x', 'r', 'cost', 'lam', 'evaluations', 'steps', 'done')}}}

    def restore_stream_state(self, saved: dict) -> None:
        """Continue a stream from :meth:`stream_state`."""
        self.previous_state = saved['previous_state']
        self._before_previous = saved.get('before_previous')
        self.seq_betas, self.seq_plane = saved['seq_betas'], saved['seq_plane']
        self.seq_count = int(saved['seq_count'])
        self._recent_costs = collections.deque(saved['recent_costs'], maxlen=30)
        self._last_reinit_check = saved['last_reinit_check']
        self._reinit_interval = int(saved.get('reinit_interval',
                                              self.config.get('reinit_every', 1)))
        self._checks_done = int(saved.get('checks_done', len(self.restart_checks)))
        self._cold_pending = bool(saved.get('cold_pending', False))
        self._shape_buf.extend(saved.get('shape_buf', []))
        self._shape_windows = int(saved.get('shape_windows', 0))
        self._last_window = int(saved.get('last_window', 0))
        job = saved.get('window_job')
        self._window_job = None
        if job is not None:
            self._window_job = self._new_window_job(*job['inputs'], saved=job)

    # ------------------------------------------------------------------ public API

    def fit_frame(self, obs: Observation, previous: Optional[dict] = None) -> FitResult:
        """Fit one observation.

        Args:
            obs: :class:`~mirror_pose_ros.types.Observation`.
            previous: the state of the previous frame (``self.previous_state`` after a fit)
                to warm-start from, or None for a cold start.
        Returns:
            :class:`~mirror_pose_ros.types.FitResult`.
        """
        frame = self.begin_frame(obs, previous)
        self.solve_frame(frame)
        return self.end_frame(frame)

    def begin_frame(self, obs: Observation, previous: Optional[dict] = None) -> Frame:
        """The first part of :meth:`fit_frame`: checks, the shape window's news, the track
        checks before the solve (a jump, left/right swaps) and the frame's data. Then
        :meth:`solve_frame` (or a solve of several bodies' frames together,
        :func:`~.batch.fit_frames`) and :meth:`end_frame`. ValueError on too few
        keypoints."""
        t0 = time.perf_counter()
        if self.form.needs_mirror and (obs.mirror is None or (obs.mirror[:, 2] > 0).sum() < 4):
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
        pred = None if previous is None else self._predict_2d(previous)  # (real, mirror)
        jumped = pred is not None and self._jumped(obs, pred)
        if jumped:  # another person or reflection than the warm start's: a cold start
            previous, pred, self.seq_plane = None, None, None
        fixed, swaps = self._correct_swaps(obs, previous, pred)
        return Frame(raw=obs, obs=fixed, data=self._data(fixed), previous=previous,
                     jumped=jumped, swaps=swaps, applied=applied,
                     spent=time.perf_counter() - t0)

    def solve_frame(self, frame: Frame) -> None:
        """The frame's stages, from its warm start or cold (``frame.solved``)."""
        t0 = time.perf_counter()
        frame.solved = self._solve(frame.obs, frame.data, frame.previous)
        frame.spent += time.perf_counter() - t0

    def end_frame(self, frame: Frame) -> FitResult:
        """The rest of :meth:`fit_frame` on a solved frame: the track checks after the
        solve (a cost spike, the early-track restarts), the stream's running beta and
        plane, the shape window, and the result."""
        t0 = time.perf_counter()

        def elapsed_ms():  # (the frame's own time: its parts, not others' between them)
            return 1000.0 * (frame.spent + time.perf_counter() - t0)
        raw, obs, data, previous = frame.raw, frame.obs, frame.data, frame.previous
        state, iterations, cost = frame.solved
        reinit = False
        if previous is not None:
            state, cost, reinit, extra = self._maybe_reinitialize(obs, data, previous, state,
                                                                  cost)
            iterations += extra
            if not reinit and self.form.has_plane and self._check_due() and \
                    (self.restart_gate is None or self.restart_gate(self)):
                self._checks_done += 1
                t_check = time.perf_counter()
                state, cost, reinit, extra, obs, data = self._maybe_restart(raw, obs, data,
                                                                            state, cost)
                iterations += extra
                # (a check is a cold start and its comparison: it takes longer; one that
                # could not triangulate ran none, and says nothing of their time)
                if extra:
                    self._note_cold_ms(1000.0 * (time.perf_counter() - t_check))
        if previous is None:
            self._cold_pending = False  # (this frame started cold)
            if not frame.shared:  # (a stacked cold start's time is its share of a solve)
                self._note_cold_ms(elapsed_ms())
        self._recent_costs.append(cost)
        self._update_sequence(state)
        window = False
        if self._window_config() is not None:
            window = self._shape_window(state, data)
        # the state before: the warm start's velocity (stages._warm_start), unless refitted
        self._before_previous = None if reinit else previous
        self.previous_state = {k: v.detach().clone() for k, v in state.items()}
        result = self._result(state, obs, iterations, elapsed_ms())
        # (the next frame's _predict_2d of this state: the result's own projections)
        self._predicted = (self.previous_state, *self._result_px) if fast.supports(
            self.form) else None
        result.extras['reinitialized'] = reinit
        result.extras['jumped'] = frame.jumped
        result.extras['swaps_corrected'] = frame.swaps
        result.extras['cost'] = cost
        result.extras['shape_window'] = window      # a window started on this frame
        result.extras['shape_applied'] = frame.applied  # this frame started from a new beta
        if self.seq_plane is not None:  # the stream's one plane: running mean of the fits
            n = self.seq_plane[:3].double()
            result.extras['stream_plane'] = ((n / n.norm()).numpy(), float(self.seq_plane[3]))
        return result

    def _note_cold_ms(self, ms):
        """Fold a cold start's (or check's) duration into ``cold_ms``: up to a longer one at
        once, halfway down to a shorter one. A live stream's gate budgets a check by it,
        and a mean underestimated the long ones: a crowd's checks took 45-120 ms (those
        with alternative facings the longest), and one of 90 ms let through on a 45 ms mean
        made the next two frames stale."""
        self.cold_ms = max(float(ms), 0.5 * (self.cold_ms + float(ms)))

    def warm_up(self, warm_frames: int = 3) -> float:
        """Fit a synthetic observation (the rest body 3 m away before a mirror 1.5 m
        behind it, through this camera) cold and then warm, and forget it (:meth:`reset`):
        first calls (imports, caches, BLAS buffers) are paid here, not by a stream's first
        frames. Returns the milliseconds it took."""
        t0 = time.perf_counter()
        kp = self.rest_kp + np.array([0.0, 0.0, 3.0]) - self.rest_kp.mean(0) * [1, 1, 0]
        n = np.array([0.0, 0.0, 1.0]) if self.normal_prior is None else self.normal_prior
        d = float(n @ kp.mean(0)) + 1.5 * (1.0 if n[2] > 0 else -1.0)
        mirror = reflect_points(kp, n, d)
        k = self.camera.K

        def pixels(points):
            uv = points @ k.T
            return np.c_[uv[:, :2] / uv[:, 2:3], np.ones(len(points))]
        w, h = int(round(2 * k[0, 2])), int(round(2 * k[1, 2]))
        obs = Observation(real=pixels(kp), mirror=pixels(mirror)[fast.FLIP25],
                          image_size=(w, h), stamp=0.0, frame='warm-up')
        self.warmed_up = False
        try:
            self.fit_frame(obs)
            for _ in range(warm_frames):
                res = self.fit_frame(obs, self.previous_state)
            self.warmed_up = res.reproj_px_real < 5.0
        except ValueError:
            pass  # an odd camera: nothing to warm, nothing lost
        self.reset()
        return 1000.0 * (time.perf_counter() - t0)

    def _data(self, obs):
        return Data.of(obs)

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
            plane[:3] = unit(plane[:3])
            self.seq_plane = plane if self.seq_plane is None else \
                (1 - a) * self.seq_plane + a * plane

    def _keypoints_np(self, state, i=0):
        """BODY_25 keypoints (25, 3) float64 of batch row i of a state."""
        if fast.supports(self.form):
            return self._body_np(state, i)[0]
        with torch.no_grad():
            return self.model(betas=state['betas'][i:i + 1],
                              body_pose=state['body_pose'][i:i + 1],
                              global_orient=state['global_orient'][i:i + 1],
                              transl=state['transl'][i:i + 1]).keypoints[0].numpy().astype(
                                  np.float64)

    def _result(self, state, obs, iterations, time_ms):
        if fast.supports(self.form):
            return self._result_np(state, obs, iterations, time_ms)
        with torch.no_grad():
            s = {k: v.detach() for k, v in state.items()}
            out = self.model(betas=s['betas'], body_pose=s['body_pose'],
                             global_orient=s['global_orient'], transl=s['transl'])
            kp = out.keypoints
            body = self.form.mirror_body(self, s, out)
            if body is not None:
                m_orient, m_pose, m_transl = body
                mout = self.model(betas=s['betas'], body_pose=m_pose, global_orient=m_orient,
                                  transl=m_transl)
                kp_m, joints_m = mout.keypoints, mout.joints
                normal, offset = self.form.plane(self, s, out, joints_m)
        real_px = project(kp, self.K)[0].numpy()
        res_real = _median_px(real_px, obs.real)
        real = _params(s, 'global_orient', 'body_pose', 'transl')
        if body is None:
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

    def _body_np(self, state, i=0):
        """Keypoints (25, 3), joints (24, 3) and the rest pelvis (3,) of batch row i of a
        state, float64: the solver's last forward where it is this body (the solution of
        the last stage run, ``_solved_body``; its float64 point, which the state holds
        rounded to float32: 1e-7 m apart), else a forward."""
        kin = fast.kinematics_of(self.model64)
        solved = getattr(self, '_solved_body', None)
        if i == 0 and solved is not None and solved[0] == body_key(state):
            betas = state['betas'].detach()[0].double().numpy()
            return solved[1].copy(), solved[2].copy(), fast.rest_root(kin, betas)
        s = fast.state_row(state, i)
        return fast.body(kin, s['betas'], s['global_orient'], s['body_pose'], s['transl'])

    def _result_np(self, state, obs, iterations, time_ms):
        """:meth:`_result` of the reflect and single formulations, in numpy."""
        s = fast.state_row(state)
        kp, joints, rest_root = self._body_np(state)
        f32 = np.float32
        real = BodyParams(s['betas'].astype(f32), s['global_orient'].astype(f32),
                          s['body_pose'].astype(f32), s['transl'].astype(f32))
        k = self.camera.K
        real_px = fast.project(kp, k)
        self._result_px = (real_px, None)  # (25, 2) pixels of the views, kept: _predicted
        res_real = _median_px(real_px, obs.real)
        if not self.form.has_plane:
            return FitResult(real=real, mirror=None, plane_normal=None, plane_offset=None,
                             joints=joints, keypoints=kp, mirror_joints=None,
                             mirror_keypoints=None, reproj_px_real=res_real,
                             reproj_px_mirror=None, iterations=iterations, time_ms=time_ms,
                             method=self.method)
        v = s['plane'][:3]
        n, d = v / max(np.linalg.norm(v), 1e-9), float(s['plane'][3])
        m_orient, m_pose, m_transl = fast.mirror_body(s['global_orient'], s['body_pose'],
                                                      s['transl'], rest_root, n, d)
        # The mirror body's keypoints and joints are the real ones' reflection (its own
        # forward gave the same to 4e-7 m on the embedded model, for 0.1 ms a frame)
        kp_m = reflect_points(kp, n, d)[fast.FLIP25]
        joints_m = reflect_points(joints, n, d)[FLIP24]
        mirror = BodyParams(s['betas'].astype(f32), m_orient.astype(f32), m_pose.astype(f32),
                            m_transl.astype(f32))
        self._result_px = (real_px, fast.project(kp_m, k))
        return FitResult(real=real, mirror=mirror, plane_normal=n, plane_offset=d,
                         joints=joints, keypoints=kp, mirror_joints=joints_m,
                         mirror_keypoints=kp_m, reproj_px_real=res_real,
                         reproj_px_mirror=_median_px(self._result_px[1], obs.mirror),
                         iterations=iterations, time_ms=time_ms, method=self.method)


def _params(s, orient, pose, transl):
    return BodyParams(s['betas'][0].numpy(), s[orient][0].numpy(), s[pose][0].numpy(),
                      s[transl][0].numpy())


def _median_px(pred, obs):
    vis = obs[:, 2] > 0
    if not vis.any():
        return float('nan')
    return float(fast.median(np.linalg.norm(pred[vis] - obs[vis, :2], axis=1)))


def observations_from_scene(scene):
    """Observations of a synthetic :class:`~mirror_pose_ros.synth.scene.Scene`."""
    return [Observation(real=scene.kp2d[t], mirror=scene.mirror_kp2d[t],
                        image_size=scene.image_size, stamp=t / 30.0, frame=f'{t:06d}')
            for t in range(scene.frames)]
