"""The stream's body shape (one beta per stream), mixed into
:class:`~mirror_pose_ros.fitting.fitter.MirrorFitter`.

The body's proportions are seen in every frame, its scale in none. One policy for offline
and live: *shape windows* (one beta and plane fitted jointly over several frames, their
poses fixed; config ``shape_window``) estimate beta while a stream starts; then beta is
fixed for the stream, either from the windows (:meth:`ShapePolicy.lock_windows_shape`,
config ``lock_after``), from a shape pass over the stream's first frames run elsewhere
(:meth:`ShapePolicy.adopt_shape`: the live node's worker, :mod:`.shape_worker`), or given
(:meth:`ShapePolicy.set_shape`: an offline sequence's first pass, a known stature). Each
change of beta rescales the scene about the camera centre, so every image point stays.
"""

import logging
import math

import numpy as np
import torch

from mirror_pose_ros.fitting import fast, window_problem
from mirror_pose_ros.fitting.formulations import FLIP25, unit
from mirror_pose_ros.fitting.residuals import reprojection
from mirror_pose_ros.fitting.solver import LevenbergMarquardt
from mirror_pose_ros.geometry.camera import project
from mirror_pose_ros.geometry.mirror import reflect_points

LOG = logging.getLogger('mirror_pose_ros.fitting.fitter')


class ShapePolicy:
    """Shape windows, the lock, and the shape pass (state: ``fixed_betas``,
    ``seq_betas``, ``_shape_*``, ``_window_job``; see :meth:`MirrorFitter.reset`)."""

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

    def match_scale(self, ratio):
        """Scale this stream's scene by ``ratio`` about the camera centre: the body (the
        beta whose rest joints and keypoints are nearest the old ones scaled by ``ratio``
        about the root, :meth:`_scaled_betas`), its root and the mirror's offset, so every
        image point stays (within what beta can scale: 1.2 px at 5%, 2.3 px at 10%). Then the
        stature is held there (``height``, at a known stature's weight: the windows and the
        frames keep it; a beta fixed for the stream is replaced by the rescaled one). (The
        softer ``scene_height`` weight let the tracks drift and be rescaled again: crowd
        bench, 4 people held out, PA-MPJPE 33.5 -> 36.1 mm.)

        What one camera cannot see for one person (their scale), a shared mirror fixes
        between people: :meth:`~.scene.SceneFitter` calls this so that every track's mirror
        lies where the others' does. Returns whether the stream was rescaled (False: no
        frame fitted yet)."""
        if self.seq_betas is None or self.seq_plane is None or not ratio > 0:
            return False
        old = self.seq_betas.double()
        new = self._scaled_betas(old, ratio)
        if self.previous_state is not None:
            self.previous_state = self._rescaled(self.previous_state, old, new)
        if self._before_previous is not None:
            self._before_previous = self._rescaled(self._before_previous, old, new)
        self._window_job = None  # (solved at the old scale and without the stature)
        self.seq_plane = self.seq_plane.clone()
        self.seq_plane[3] = self.seq_plane[3] * ratio
        self.seq_betas = new.float().clone()
        if self.fixed_betas is not None:
            self.fixed_betas = new.float().clone()
        self._last_window_betas = None  # (a lock waits for a window at the new stature)
        self.height = float(self.stature(new)[0])
        return True

    def _scaled_betas(self, betas, ratio):
        """The beta (1, S) whose rest body (joints and BODY_25 keypoints about the root,
        linear in beta) is nearest, in least squares, ``betas``' (1, S) scaled by
        ``ratio``: the body's shape kept, its size changed."""
        zero, dirs = self._rest_basis()
        current = zero + betas.double()[0] @ dirs        # (the rest body is linear in beta)
        target = ratio * current - zero
        new = torch.linalg.lstsq(dirs.T, target[:, None]).solution       # (S, 1)
        return new.T.to(betas.dtype)

    def _rest_basis(self):
        """The rest body's points about the root (joints, then BODY_25 keypoints) at beta 0
        (P,) and their change per shape coefficient (S, P), float64: one forward of S + 1
        bodies, once per model (cached on it; a rescale ran that forward every time: 4.0 ->
        1.7 ms a rescale)."""
        m = self.model64
        basis = m.__dict__.get('_rest_basis')
        if basis is None:
            nb = m.shapedirs.shape[-1]
            with torch.no_grad():
                out = m(betas=torch.cat([torch.zeros(1, nb, dtype=torch.float64),
                                         torch.eye(nb, dtype=torch.float64)]))
                points = torch.cat([out.joints, out.keypoints], 1)
                points = (points - out.joints[:, :1]).reshape(nb + 1, -1)
            basis = m.__dict__['_rest_basis'] = (points[0], points[1:] - points[0])
        return basis

    def lock_windows_shape(self):
        """Lock the running stream's beta to its last finished shape window's (the
        fallback when a live stream's shape pass fails; :meth:`_lock_shape`), the previous
        frame rescaled to match. Returns whether beta is locked (False: no window yet)."""
        self.previous_state, _ = self._lock_shape(self.previous_state)
        return self._shape_locked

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

    def learns_shape(self):
        """Whether this stream estimates beta with shape windows (reflect, with windows
        configured, beta not given): what a shape-first pass needs."""
        return self._window_config() is not None

    def _window_config(self):
        """The sequence shape-window settings (reflect, shape not fixed), or None."""
        return None if self.fixed_betas is not None else self._window_cfg

    @staticmethod
    def _parse_window_config(config, form):
        cfg = config.get('shape_window')
        if not form.has_plane or not cfg or not cfg.get('frames'):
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

    def shape_pass_scale(self):
        """(stature m, |mirror offset| m) of a shape pass at one scale (one camera sees
        their ratio, not their size): its last window's beta and offset, fitted together;
        without a window, the running ones; None before any frame."""
        betas, offset = self._last_window_betas, self._last_window_offset
        if betas is None or offset is None:
            if self.seq_plane is None or self.seq_betas is None:
                return None
            betas, offset = self.seq_betas, float(self.seq_plane[3])
        return float(self.stature(betas.to(torch.float64))[0]), abs(offset)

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
        self._last_window_offset = float(lm.x[nb + 3])  # (the same window's: one scale)
        new = lm.x[:nb][None] if self._shape_windows == 1 else (1 - a) * old + a * lm.x[:nb]
        self.seq_betas = new.float()
        plane = lm.x[nb:nb + 4].clone()
        plane[:3] = unit(plane[:3])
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
        if self._analytic(self.form):
            stature = None if height is None else fast.stature_of(self)
            problem = window_problem.WindowProblem(
                fast.kinematics_of(self.model64), K.numpy(), real.numpy(), mirror.numpy(),
                sc_r.numpy(), sc_m.numpy(), pose.double().numpy(), w,
                None if normal_prior is None else normal_prior.numpy(), height, stature)

            def residual_np(x):
                return torch.from_numpy(np.stack([problem.evaluate(row) for row in
                                                  x.numpy()]))

            def jacobian_np(x, r0):
                return torch.from_numpy(problem.evaluate(x.numpy(), True)[1])
            return x0, residual_np, jacobian_np

        def residual_fn(x):
            r = x.shape[0]
            betas, plane = x[:, :nb], x[:, nb:shared]
            per = x[:, shared:].reshape(r * w_n, 6)
            kp = self.model64(betas=betas.repeat_interleave(w_n, 0),
                              body_pose=pose.repeat(r, 1), global_orient=per[:, :3],
                              transl=per[:, 3:]).keypoints                # (R*W, 25, 3)
            n = unit(plane[:, :3]).repeat_interleave(w_n, 0)
            d = plane[:, 3].repeat_interleave(w_n, 0)
            kp_m = reflect_points(kp, n, d)[:, FLIP25]
            res = [reprojection(project(kp, K), real.repeat(r, 1, 1), sc_r.repeat(r),
                                w['data_sigma']).reshape(r, w_n, -1),
                   reprojection(project(kp_m, K), mirror.repeat(r, 1, 1), sc_m.repeat(r),
                                w['data_sigma']).reshape(r, w_n, -1)]
            res = [torch.cat(res, dim=2).reshape(r, -1),  # frame-major: (R, W * 100)
                   100.0 * (plane[:, :3].norm(dim=-1, keepdim=True) - 1.0),
                   math.sqrt(w['betas']) * betas]
            if normal_prior is not None:
                np_t = normal_prior.expand(r, 3)
                res.append(math.sqrt(w['normal_prior'] * w_n) *
                           torch.cross(unit(plane[:, :3]), np_t, dim=-1))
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
