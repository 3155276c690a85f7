"""The reflect and single objectives as residuals with analytic Jacobians, in numpy float64,
and the Levenberg-Marquardt loop that solves them (the fitter's hot path).

Same objective, term for term, as :mod:`.formulations` + :func:`~.formulations.prior_terms`
(a test compares the residuals with the torch path's to 1e-9 and the Jacobian with forward
differences); solved without autograd, forward differences or small torch ops. The paper
formulations keep the torch path (their L_s / L_n terms are not derived here).

A :class:`Problem` is one stage on one row of the state: x (P,) the stage's parameters in
its order; :meth:`Problem.evaluate` gives r (M,) and, when asked, J (M, P).
"""

import math

import numpy as np

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.body.kinematics import EYE3, KeypointKinematics, skew
from mirror_pose_ros.fitting import priors_kernel, views_kernel
from mirror_pose_ros.fitting.init import TORSO
from mirror_pose_ros.geometry.mirror import reflect_points

FLIP25 = np.array(kpfmt.FLIP['body25'])
# a mirror image's body pose: left and right joints swapped, y and z of each axis negated
_POSE_FLIP = np.array([p - 1 for p in kpfmt.FLIP['smpl24'][1:]])
_PAIR_SIGNS = np.array([1.0, -1.0, -1.0])
_FLIP_X = np.array([-1.0, 1.0, 1.0])
TORSO_WEIGHT = np.zeros(25)
TORSO_WEIGHT[TORSO] = 1.0
SIZES = {'global_orient': 3, 'body_pose': 69, 'transl': 3, 'plane': 4}
SUPPORTED = ('reflect', 'single')
EPS_Z = 1e-6  # geometry.camera.project's depth clamp


_BLAS_LIMIT = []


def limit_blas_threads(threads=1):
    """Cap the process's BLAS threads (once; ``threads`` <= 0 leaves them). The fitter's
    systems are ~80 x 80: on two threads OpenBLAS spends more on waking the second than on
    the arithmetic (J^T J 250 -> 72 us, a solve 130 -> 49 us here)."""
    if threads <= 0 or _BLAS_LIMIT:
        return
    from threadpoolctl import threadpool_limits
    _BLAS_LIMIT.append(threadpool_limits(limits=int(threads), user_api='blas'))


def kinematics_of(model):
    """The model's :class:`KeypointKinematics` (built once per model and cached on it)."""
    kin = model.__dict__.get('_kinematics')
    if kin is None:
        kin = KeypointKinematics(model)
        model.__dict__['_kinematics'] = kin
    return kin


def supports(form):
    """Whether the fast path solves this formulation's stages."""
    return form.name in SUPPORTED


def _np(t):
    return t.detach().double().numpy()


def _row(t, i):
    """Row i of a (B, ...) tensor, or its only row."""
    a = _np(t)
    return a[i] if a.shape[0] > 1 else a[0]


def reprojection(X, dX, obs, scale, sigma, K):
    """Robust, sqrt(confidence)-weighted reprojection residuals of points X (..., N, 3)
    against obs (..., N, 3) (residuals.reprojection), and their Jacobian from dX
    (..., N, 3, P) or None. ``scale``: a scalar, (N,) or (..., N); K (3, 3), or (..., 3, 3)
    one per leading row. Returns r (..., 2N), J (..., 2N, P) or None."""
    K = np.asarray(K)
    fx, fy, cx, cy = K[..., 0, 0], K[..., 1, 1], K[..., 0, 2], K[..., 1, 2]
    if K.ndim > 2:  # one camera per row: (..., 1) against the points' (..., N)
        fx, fy, cx, cy = fx[..., None], fy[..., None], cx[..., None], cy[..., None]
    z = np.maximum(X[..., 2], EPS_Z)
    px = np.stack([X[..., 0] / z * fx + cx, X[..., 1] / z * fy + cy], -1)
    inv = 1.0 / (scale[..., None] if np.ndim(scale) else np.float64(scale))  # (..., N, 1)
    e = (px - obs[..., :2]) * inv
    s2 = sigma * sigma + e * e
    w = np.sqrt(obs[..., 2])[..., None]
    lead = X.shape[:-2]
    r = (e * sigma / np.sqrt(s2) * w).reshape(lead + (-1,))
    if dX is None:
        return r, None
    g = (sigma ** 3 / (s2 * np.sqrt(s2))) * w * inv                        # (..., N, 2)
    zc = np.where(X[..., 2] > EPS_Z, 1.0, 0.0)
    # d px / d X, (..., N, 2, 3)
    dp = np.zeros(X.shape[:-1] + (2, 3))
    dp[..., 0, 0] = fx / z
    dp[..., 1, 1] = fy / z
    dp[..., 0, 2] = -fx * X[..., 0] / (z * z) * zc
    dp[..., 1, 2] = -fy * X[..., 1] / (z * z) * zc
    dp *= g[..., None]
    return r, np.matmul(dp, dX).reshape(lead + (2 * X.shape[-2], -1))


# what a Problem holds per row (stacked by Problem.stack; None where a term is absent)
_ROW_ARRAYS = ('K', 'real', 'scale_real', 'mirror', 'scale_mirror', 'both_obs',
               'both_scale', 'x3d', 'w3d', 'normal_prior', 'prior_skew', 'seq_plane',
               'seq_betas', 'seq_w', 'beta_w', 'lo', 'hi', 'neutral')
# the weights its terms read as scalars: rows solved together share them
_SHARED_WEIGHTS = ('data_sigma', 'kp3d', 'kp3d_sigma', 'joint_limits', 'pose_l2',
                   'normal_prior', 'smooth_pose', 'smooth_transl')


class Problem:
    """One stage of the reflect (or single) objective on B rows: one row of the state, or
    (:meth:`stack`) several bodies' problems of the same stage, solved in lockstep
    (:func:`~.lm.levenberg_marquardt_rows`: a frame's bodies in the numpy calls of about one).

    Args:
        f: the fitter (weights, camera, stream means, limits).
        form: the formulation (reflect or single).
        stage: the stage dict; names: its parameters (betas left out when fixed).
        fixed: {name: (D,) float64} every state parameter of this row.
        data: the row's observations (:class:`~mirror_pose_ros.fitting.state.Data`);
        row: which row of data (0 when it has one).
        prev: {name: tensor} the previous frame's state (temporal terms) or None.

    Shapes: every per-row array has a leading B (``rows``); the one-row methods
    (:meth:`x0`, :meth:`evaluate`, :meth:`normal_equations`) take and give a row's own
    (P,) and (M,), the ``_rows`` ones (B, P) and (B, M).
    """

    def __init__(self, f, form, stage, names, fixed, data, row, prev):
        self.kin = kinematics_of(f.model64)
        self.form, self.names = form, list(names)
        nb = self.kin.num_betas
        sizes = dict(SIZES, betas=nb)
        self.slices, start = {}, 0
        for name in self.names:
            self.slices[name] = slice(start, start + sizes[name])
            start += sizes[name]
        self.size = start
        self.rows = 1
        self.fixed = {k: np.asarray(v, dtype=np.float64)[None] for k, v in fixed.items()}
        self.K = _np(f.K64)[None]
        w = self.w = f.w
        self.data3d = bool(stage.get('data3d'))
        arrays = data.arrays  # (B = 1: the observation's own arrays, not converted back)
        real = (arrays[0] if arrays is not None else _row(data.real, row)).copy()
        if stage.get('torso_only'):
            real[:, 2] *= TORSO_WEIGHT
        self.real = real[None]
        self.scale_real = np.array([float(arrays[2] if arrays is not None else
                                          _row(data.scale_real, row))])
        self.mirror_terms = form.has_plane and not self.data3d
        self.mirror = self.scale_mirror = self.both_obs = self.both_scale = None
        if self.mirror_terms:
            if arrays is not None:
                mirror, scale_mirror = arrays[1], float(arrays[3])
            else:
                mirror = _row(data.mirror, row)
                scale_mirror = float(_row(data.scale_mirror, row))
            self.mirror, self.scale_mirror = mirror[None], np.array([scale_mirror])
            self.both_obs = np.concatenate([real, mirror])[None]
            self.both_scale = np.repeat([self.scale_real[0], scale_mirror], 25)[None]
        self.x3d = self.w3d = None
        if self.data3d:
            self.x3d = _row(data.X3d, row)[None]
            self.w3d = np.sqrt(w['kp3d'] * _row(data.w3d, row))[None]
        self.kp3d_sigma = math.sqrt(w['kp3d']) * w['kp3d_sigma']
        self.normal_prior = self.prior_skew = None
        if f.normal_prior is not None:
            self.normal_prior = np.asarray(f.normal_prior, dtype=np.float64)[None]
            self.prior_skew = skew(self.normal_prior)                        # (1, 3, 3)
        self.seq_plane = None if f.seq_plane is None else _np(f.seq_plane)[None]
        self.seq_betas = None if f.seq_betas is None else _np(f.seq_betas)[:1]
        self.seq_w = np.array([math.sqrt(f._seq_weight()) if (
            self.seq_plane is not None or self.seq_betas is not None) else 0.0])
        self.beta_w = np.array([math.sqrt(w['betas'] / max(f.seq_count, 1)) if
                                self.seq_betas is not None else math.sqrt(w['betas'])])
        self.lo, self.hi, self.neutral = (a[None] for a in f.limits_np)
        # the stature term: its target (B,) and sqrt weight (B,) (a known stature's or a
        # scene's, held to different tolerances); a row without one, stacked with rows
        # that have one, gets weight 0 (a zero row: its solve unchanged)
        self.height = self.height_w = None
        if f.height is not None:
            self.height = np.array([float(f.height)])
            self.height_w = np.array([math.sqrt(w['height'])])
        self.stature0, self.stature_dir = stature_of(f)
        self.prev = None if prev is None else {k: _row(v, 0)[None] for k, v in prev.items()}
        if self.prev is not None:  # the pose term's per-component sqrt multipliers (1, 69)
            self.prev['pose_sw'] = np.sqrt(self.prev.pop('pose_weight', np.ones((1, 69))))
        # the temporal terms are the last rows (smooth_pose, smooth_transl)
        self.temporal_rows = 0 if prev is None else 69 + 3
        self.final_r = None  # (M,) (one row) or (B, M): the residuals at the solution
        self._forward_key = self._forward_x = self._forward_out = None
        self._compiled = None  # (priors_kernel.problem_rows' fixed inputs, made on first use)
        # what rows solved together must share: the parameters, the terms and the
        # scalars they read (the rest is stacked row by row)
        self.signature = (
            id(self.kin), form.name, tuple(self.names), self.data3d, self.mirror_terms,
            self.normal_prior is None, self.seq_plane is None, self.seq_betas is None,
            self.prev is None,
            tuple(float(w[k]) for k in _SHARED_WEIGHTS if k in w))

    @classmethod
    def stack(cls, problems):
        """One Problem of B = len(problems) rows from one-row problems of one
        ``signature`` (ValueError otherwise); row i is problems[i]."""
        first = problems[0]
        if any(p.signature != first.signature for p in problems):
            raise ValueError('problems of different stages or terms cannot be stacked')
        out = cls.__new__(cls)
        out.__dict__.update(first.__dict__)
        out.rows = len(problems)
        for name in _ROW_ARRAYS:
            if getattr(first, name) is not None:
                setattr(out, name, np.concatenate([getattr(p, name) for p in problems]))
        out.fixed = {k: np.concatenate([p.fixed[k] for p in problems]) for k in first.fixed}
        if first.prev is not None:
            out.prev = {k: np.concatenate([p.prev[k] for p in problems]) for k in first.prev}
        if any(p.height is not None for p in problems):
            none = np.zeros(1)
            out.height = np.concatenate([none if p.height is None else p.height
                                         for p in problems])
            out.height_w = np.concatenate([none if p.height is None else p.height_w
                                           for p in problems])
        out.final_r = None
        out._forward_key = out._forward_x = out._forward_out = None
        out._compiled = None
        return out

    def forward_at(self, x):
        """The last forward's output (arrays of B rows) if it was at ``x`` ((P,) of one
        row, or (B, P)), else None."""
        return self._forward_out if self._forward_key == x.tobytes() else None

    def forward_row(self, i, x):
        """Row i's keypoints (25, 3) and joints (24, 3) of the last forward, if it
        evaluated that row at ``x`` (P,), else None."""
        if self._forward_x is None or not np.array_equal(self._forward_x[i], x):
            return None
        out = self._forward_out
        return out['keypoints'][i], out['joints'][i]

    def x0(self):
        """The stage's start (P,) from the fixed state (one row)."""
        return self.x0_rows()[0]

    def x0_rows(self):
        """The stage's start of every row (B, P)."""
        if not self.names:
            return np.zeros((self.rows, 0))
        return np.concatenate([self.fixed[n] for n in self.names], 1)

    def state_of(self, x):
        """{name: (B, D)} the rows' parameters with x (B, P) in place."""
        st = dict(self.fixed)
        for n, sl in self.slices.items():
            st[n] = x[:, sl]
        return st

    def evaluate(self, x, jacobian=False):
        """Residuals r (M,) (and J (M, P) with ``jacobian``) at x (P,) of a one-row
        problem."""
        out = self.evaluate_rows(x[None], jacobian)
        return (out[0][0], out[1][0]) if jacobian else out[0]

    def evaluate_rows(self, x, jacobian=False):
        """Residuals R (B, M) (and J (B, M, P)) at x (B, P)."""
        if not jacobian and views_kernel.AVAILABLE:
            st, kp, _ = self._forward_parts(x, False)
            r_data, _ = self._data_rows(st, kp, None)
            return np.concatenate([r_data, priors_kernel.problem_rows(self, st, False)[0]], 1)
        r, blocks = self._terms(x, jacobian)
        if not jacobian:
            return r
        dense = []
        for b in blocks:
            if isinstance(b, Diag):
                m = b.m
                j = np.zeros((self.rows, m, self.size))
                if b.cols is not None:
                    j[:, np.arange(m), np.arange(b.cols.start, b.cols.stop)] = b.values
                b = j
            dense.append(b)
        return r, np.concatenate(dense, 1)

    def normal_equations(self, x):
        """R (M,), J^T J (P, P) and J^T r (P,) at x (P,) of a one-row problem."""
        r, a, g = self.normal_equations_rows(x[None])
        return r[0], a[0], g[0]

    def normal_equations_rows(self, x):
        """R (B, M), J^T J (B, P, P) and J^T r (B, P) at x (B, P), without forming the
        prior rows of J (identities on a parameter: they add to the diagonal only)."""
        if views_kernel.AVAILABLE:
            return self._normal_equations_compiled(x)
        r, blocks = self._terms(x, True)
        b_rows, p = self.rows, self.size
        g = np.zeros((b_rows, p))
        diag = np.zeros((b_rows, p))
        dense, dense_r = [], []
        at = 0
        for b in blocks:
            if isinstance(b, Diag):
                m = b.m
                if b.cols is not None:
                    diag[:, b.cols] += b.values * b.values
                    g[:, b.cols] += b.values * r[:, at:at + m]
            else:
                m = b.shape[1]
                dense.append(b)
                dense_r.append(r[:, at:at + m])
            at += m
        jd = np.concatenate(dense, 1)
        rd = np.concatenate(dense_r, 1)
        if b_rows == 1:  # (2-D products: BLAS without the stacked loop's overhead)
            a = (jd[0].T @ jd[0])[None]
            g[0] += jd[0].T @ rd[0]
        else:
            a = np.matmul(jd.transpose(0, 2, 1), jd)
            g += np.matmul(rd[:, None, :], jd)[:, 0]
        a.reshape(b_rows, -1)[:, ::p + 1] += diag  # (the diagonals, as a strided view)
        return r, a, g

    def _normal_equations_compiled(self, x):
        """:meth:`normal_equations_rows` with the plane rows and priors compiled: one J^T J
        of the data rows and the dense extra rows, the diagonal rows added."""
        st, kp, dkp = self._forward_parts(x, True)
        r_data, j_data = self._data_rows(st, kp, dkp)
        r_x, rd, jd, dg, gg = priors_kernel.problem_rows(self, st, True)
        r = np.concatenate([r_data, r_x], 1)
        jac = np.concatenate([j_data, jd], 1)
        res = np.concatenate([r_data, rd], 1)
        p = self.size
        if self.rows == 1:  # (2-D products: BLAS without the stacked loop's overhead)
            a = (jac[0].T @ jac[0])[None]
            g = (jac[0].T @ res[0])[None] + gg
        else:
            a = np.matmul(jac.transpose(0, 2, 1), jac)
            g = np.matmul(res[:, None, :], jac)[:, 0] + gg
        a.reshape(self.rows, -1)[:, ::p + 1] += dg
        return r, a, g

    def _terms(self, x, jacobian):
        """R (B, M) and, with ``jacobian``, its row blocks: dense (B, m, P) arrays or
        :class:`Diag` identities."""
        st, kp, dkp = self._forward_parts(x, jacobian)
        rows, jrows = [], []

        def add(r, j):
            rows.append(r)
            if jacobian:
                jrows.append(j)
        add(*self._data_rows(st, kp, dkp))
        if self.mirror_terms:
            self._plane_terms(st, add, jacobian)
        self._priors(st, add, jacobian)
        return np.concatenate(rows, 1), jrows

    def _forward_parts(self, x, jacobian):
        """The rows' state {name: (B, D)}, keypoints (B, 25, 3) and, with ``jacobian``,
        their Jacobian in the stage's columns (B, 25, 3, P) (else None)."""
        st = self.state_of(x)
        sl = self.slices
        pose = np.concatenate([st['global_orient'], st['body_pose']], 1)
        want_pose = jacobian and ('global_orient' in sl or 'body_pose' in sl)
        if want_pose and 'body_pose' not in sl:
            want_pose = 'root'  # the root's three columns only
        want_shape = jacobian and 'betas' in sl
        key = x.tobytes()
        if self._forward_key == key:  # the residuals' forward of this point, reused
            out = dict(self._forward_out)
        else:
            out = self.kin.forward(st['betas'], pose, st['transl'])
            self._forward_key, self._forward_out = key, out
            self._forward_x = x.copy()
        if want_pose or want_shape:
            out = dict(out)
            self.kin.add_jacobians(out, want_pose, want_shape)
        kp = out['keypoints']                                                # (B, 25, 3)
        b, p = self.rows, self.size
        dkp = None
        if jacobian:
            dkp = np.zeros((b, 25, 3, p))
            if 'global_orient' in sl:
                dkp[..., sl['global_orient']] = out['d_pose'][..., :3]
            if 'body_pose' in sl:
                dkp[..., sl['body_pose']] = out['d_pose'][..., 3:]
            if 'transl' in sl:
                dkp[..., sl['transl']] = self.kin.transl_weight[:, None, None] * EYE3
            if 'betas' in sl:
                dkp[..., sl['betas']] = out['d_betas']
        return st, kp, dkp

    def _data_rows(self, st, kp, dkp):
        """The data term's rows (B, m) and their Jacobian (B, m, P) (None without dkp): the
        triangulated keypoints' (data3d), both views' or the real view's."""
        b, p = self.rows, self.size
        if self.data3d:
            diff = (kp - self.x3d) * self.w3d[..., None]
            s = self.kp3d_sigma
            s2 = s * s + diff * diff
            jd = None
            if dkp is not None:
                g = (s ** 3 / (s2 * np.sqrt(s2))) * self.w3d[..., None]      # (B, 25, 3)
                jd = (g[..., None] * dkp).reshape(b, 75, p)
            return (diff * s / np.sqrt(s2)).reshape(b, -1), jd
        if self.mirror_terms:  # both views' reprojections in one call: real, then mirror
            return self._both_views(st, kp, dkp)
        return reprojection(kp, dkp, self.real, self.scale_real[:, None],
                            self.w['data_sigma'], self.K)

    def _both_views(self, st, kp, dkp):
        """The real keypoints' and their reflections' reprojection rows (B, 100) and their
        Jacobian (B, 100, P) or None, as one block (the real view's 50 rows first)."""
        sl = self.slices
        plane = st['plane']
        if views_kernel.AVAILABLE:  # (compiled: the same rows in one call)
            jac = dkp is not None
            r, j = views_kernel.both_views(
                kp, dkp if jac else np.zeros(kp.shape + (0,)), np.ascontiguousarray(plane),
                sl['plane'].start if jac and 'plane' in sl else -1, FLIP25, self.both_obs,
                self.both_scale, float(self.w['data_sigma']), self.K, EPS_Z)
            return r, (j if jac else None)
        kpm, dkpm = reflected(kp, dkp, plane[:, :3], plane[:, 3],
                              sl['plane'].start if 'plane' in sl else None)
        points = np.concatenate([kp, kpm[:, FLIP25]], 1)
        d_points = None if dkp is None else np.concatenate([dkp, dkpm[:, FLIP25]], 1)
        return reprojection(points, d_points, self.both_obs, self.both_scale,
                            self.w['data_sigma'], self.K)

    def _plane_terms(self, st, add, jacobian):
        w, sl, p, b = self.w, self.slices, self.size, self.rows
        v = st['plane'][:, :3]
        vn = np.maximum(np.sqrt(np.sum(v * v, 1)), 1e-9)                   # (B,)
        n = v / vn[:, None]
        jp = None
        if jacobian:
            jp = np.zeros((b, 1, p))
            if 'plane' in sl:
                jp[:, 0, sl['plane'].start:sl['plane'].start + 3] = 100.0 * n
        add(100.0 * (vn - 1.0)[:, None], jp)
        if self.normal_prior is not None:
            sw = math.sqrt(w['normal_prior'])
            jn = None
            if jacobian:
                jn = np.zeros((b, 3, p))
                if 'plane' in sl:
                    proj = (EYE3 - n[:, :, None] * n[:, None, :]) / vn[:, None, None]
                    c = sl['plane'].start
                    jn[:, :, c:c + 3] = -sw * self.prior_skew @ proj
            # n x prior = -[prior]x n
            add(-sw * (self.prior_skew @ n[:, :, None])[..., 0], jn)
        if self.seq_plane is not None:
            add(self.seq_w[:, None] * (st['plane'] - self.seq_plane),
                self._identity('plane', self.seq_w[:, None]) if jacobian else None)

    def _identity(self, name, scale, mask=None):
        """Scale * d(param)/dx as a :class:`Diag` block: ``scale`` a number or (B, 1) one
        a row; ``mask`` (B, D) scales each row's entries."""
        dim = SIZES.get(name, self.kin.num_betas)
        return Diag(self.slices.get(name), scale if mask is None else scale * mask, dim)

    def _priors(self, st, add, jacobian):
        """formulations.prior_terms, in its order."""
        w = self.w
        pose, betas = st['body_pose'], st['betas']
        sw = math.sqrt(w['joint_limits'])
        below, above = self.lo - pose, pose - self.hi
        add(sw * (np.maximum(below, 0) + np.maximum(above, 0)),
            self._identity('body_pose', sw, (above > 0).astype(float) -
                           (below > 0).astype(float)) if jacobian else None)
        sp = math.sqrt(w['pose_l2'])
        add(sp * (pose - self.neutral),
            self._identity('body_pose', sp) if jacobian else None)
        if self.seq_betas is not None:
            add(self.seq_w[:, None] * (betas - self.seq_betas),
                self._identity('betas', self.seq_w[:, None]) if jacobian else None)
        add(self.beta_w[:, None] * betas,
            self._identity('betas', self.beta_w[:, None]) if jacobian else None)
        if self.height is not None:
            sh = self.height_w
            jh = None
            if jacobian:
                jh = np.zeros((self.rows, 1, self.size))
                if 'betas' in self.slices:
                    jh[:, 0, self.slices['betas']] = sh[:, None] * self.stature_dir
            add((sh * (self.stature0 + betas @ self.stature_dir - self.height))[:, None], jh)
        if self.prev is not None:
            s1, s2 = math.sqrt(w['smooth_pose']), math.sqrt(w['smooth_transl'])
            sp = s1 * self.prev['pose_sw']
            add(sp * (pose - self.prev['body_pose']),
                self._identity('body_pose', sp) if jacobian else None)
            add(s2 * (st['transl'] - self.prev['transl']),
                self._identity('transl', s2) if jacobian else None)


def stature_of(f):
    """The fitter's model's rest stature (m) and its change per beta (S,), float64 (cached
    on the fitter)."""
    cached = f.__dict__.get('_stature_np')
    if cached is None:
        top, bottom = f._stature_ids
        m = f.model64
        cached = f.__dict__['_stature_np'] = (
            float(m.v_template[top, 1] - m.v_template[bottom, 1]),
            _np(m.shapedirs[top, 1] - m.shapedirs[bottom, 1]))
    return cached


def reflected(kp, dkp, v, d, plane_col=None):
    """Points kp (..., N, 3) reflected in the plane n . x = d, n = v / |v| (v (..., 3),
    d a number or (...)), and their Jacobian from dkp (..., N, 3, P) or None: H dkp, plus
    the plane's columns (``plane_col``: where its four (v, d) start, None when not
    optimised). Returns (..., N, 3), (..., N, 3, P) or None, in the points' own labels
    (callers flip them)."""
    vn = np.maximum(np.sqrt(np.sum(v * v, -1)), 1e-9)
    n = v / vn[..., None]
    dist = (kp @ n[..., None])[..., 0] - np.asarray(d)[..., None]             # (..., N)
    out = kp - 2.0 * dist[..., None] * n[..., None, :]
    if dkp is None:
        return out, None
    nn = n[..., :, None] * n[..., None, :]                                   # (..., 3, 3)
    jac = np.matmul((EYE3 - 2.0 * nn)[..., None, :, :], dkp)
    if plane_col is not None:
        # d/dn of kp - 2 (kp.n - d) n = -2 [(kp.n - d) I + n kp^T]; dn/dv = (I - nn^T) / |v|
        dn = -2.0 * (dist[..., None, None] * EYE3 +
                     n[..., None, :, None] * kp[..., :, None, :])             # (..., N, 3, 3)
        proj = (EYE3 - nn) / vn[..., None, None]
        jac[..., plane_col:plane_col + 3] += dn @ proj[..., None, :, :]
        jac[..., plane_col + 3] += 2.0 * n[..., None, :]
    return out, jac


class Diag:
    """M rows of a Jacobian that are a diagonal on one parameter's columns: row i of
    batch row b is values[b, i] at column cols.start + i (cols None: the parameter is not
    optimised, the rows are zero); ``values`` broadcasts to (B, M) (a number, (M,),
    (B, 1) or (B, M))."""

    __slots__ = ('cols', 'values', 'm')

    def __init__(self, cols, values, m):
        self.cols, self.values, self.m = cols, values, m


def cross3(a, b):
    """The cross product of two 3-vectors (np.cross spends ~50 us on its axis handling)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def _skew3(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def median(values, axis=-1):
    """np.median of a small array along ``axis`` by one sort: the same values, in ~5 us
    instead of np.median's ~45 (a frame's fit takes 8 of them)."""
    v = np.sort(np.asarray(values, dtype=np.float64), axis=axis)
    n = v.shape[axis]
    if n == 0:
        return np.float64('nan') if v.ndim == 1 else np.full(np.delete(v.shape, axis), np.nan)
    lo, hi = np.take(v, (n - 1) // 2, axis=axis), np.take(v, n // 2, axis=axis)
    return 0.5 * (lo + hi)


def project(points, K):
    """Pixels (N, 2) of camera-frame points (N, 3) (geometry.camera.project in numpy)."""
    z = np.maximum(points[:, 2], EPS_Z)
    return np.stack([points[:, 0] / z * K[0, 0] + K[0, 2],
                     points[:, 1] / z * K[1, 1] + K[1, 2]], 1)


def state_row(state, i=0):
    """{name: (D,) float64} of batch row i of a state of tensors."""
    return {k: _np(v)[i] for k, v in state.items()}


def body(kin, betas, orient, pose, transl):
    """Keypoints (25, 3), joints (24, 3) and the rest pelvis (3,) of one body."""
    out = kin.forward(betas[None], np.concatenate([orient, pose])[None], transl[None])
    return out['keypoints'][0], out['joints'][0], rest_root(kin, betas)


def rest_root(kin, betas):
    """The rest pelvis (3,) of betas (S,)."""
    return kin.j_template[0] + kin.j_dirs[0] @ betas


def mirror_body(orient, pose, transl, rest_root, n, d):
    """geometry.mirror.reflect_body_params for one body in numpy (OpenCV's Rodrigues both
    ways): (orient (3,), pose (69,), transl (3,)) of the mirror image."""
    import cv2
    h = EYE3 - 2.0 * (n[:, None] * n)
    r0 = cv2.Rodrigues(np.asarray(orient, dtype=np.float64).reshape(3, 1))[0]
    m_orient = cv2.Rodrigues(h @ (r0 * _FLIP_X))[0].reshape(3)  # (r0 diag(-1, 1, 1))
    m_pose = (pose.reshape(23, 3)[_POSE_FLIP] * _PAIR_SIGNS).reshape(69)
    root = rest_root + transl
    return m_orient, m_pose, reflect_points(root[None], n, d)[0] - rest_root
