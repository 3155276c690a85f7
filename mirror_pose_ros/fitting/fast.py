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
from mirror_pose_ros.body.kinematics import EYE3, KeypointKinematics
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
    """Robust, sqrt(confidence)-weighted reprojection residuals of points X (N, 3) against
    obs (N, 3) (residuals.reprojection), and their Jacobian from dX (N, 3, P) or None.
    Returns r (2N,), J (2N, P) or None."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    z = np.maximum(X[:, 2], EPS_Z)
    px = np.stack([X[:, 0] / z * fx + cx, X[:, 1] / z * fy + cy], 1)
    scale = np.reshape(scale, (-1, 1))  # a scalar, or one per point (N,)
    e = (px - obs[:, :2]) / scale
    s2 = sigma * sigma + e * e
    w = np.sqrt(obs[:, 2])[:, None]
    r = (e * sigma / np.sqrt(s2) * w).reshape(-1)
    if dX is None:
        return r, None
    g = (sigma ** 3 / (s2 * np.sqrt(s2))) * w / scale                     # (N, 2)
    zc = np.where(X[:, 2] > EPS_Z, 1.0, 0.0)
    # d px / d X, (N, 2, 3)
    dp = np.zeros((len(X), 2, 3))
    dp[:, 0, 0] = fx / z
    dp[:, 1, 1] = fy / z
    dp[:, 0, 2] = -fx * X[:, 0] / (z * z) * zc
    dp[:, 1, 2] = -fy * X[:, 1] / (z * z) * zc
    dp *= g[..., None]
    return r, np.matmul(dp, dX).reshape(2 * len(X), -1)


class Problem:
    """One stage of the reflect (or single) objective on one row of the state.

    Args:
        f: the fitter (weights, camera, stream means, limits).
        form: the formulation (reflect or single).
        stage: the stage dict; names: its parameters (betas left out when fixed).
        fixed: {name: (D,) float64} every state parameter of this row.
        data: the row's observations (:class:`~mirror_pose_ros.fitting.state.Data`);
        row: which row of data (0 when it has one).
        prev: {name: tensor} the previous frame's state (temporal terms) or None.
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
        self.fixed = fixed
        self.K = _np(f.K64)
        w = self.w = f.w
        self.data3d = bool(stage.get('data3d'))
        arrays = data.arrays  # (B = 1: the observation's own arrays, not converted back)
        real = (arrays[0] if arrays is not None else _row(data.real, row)).copy()
        if stage.get('torso_only'):
            real[:, 2] *= TORSO_WEIGHT
        self.real = real
        self.scale_real = float(arrays[2] if arrays is not None else
                                _row(data.scale_real, row))
        self.mirror_terms = form.has_plane and not self.data3d
        if self.mirror_terms:
            if arrays is not None:
                self.mirror, self.scale_mirror = arrays[1], float(arrays[3])
            else:
                self.mirror = _row(data.mirror, row)
                self.scale_mirror = float(_row(data.scale_mirror, row))
            self.both_obs = np.concatenate([self.real, self.mirror])
            self.both_scale = np.repeat([self.scale_real, self.scale_mirror], 25)
        if self.data3d:
            self.x3d = _row(data.X3d, row)
            self.w3d = np.sqrt(w['kp3d'] * _row(data.w3d, row))
            self.kp3d_sigma = math.sqrt(w['kp3d']) * w['kp3d_sigma']
        self.normal_prior = None if f.normal_prior is None else np.asarray(f.normal_prior)
        self.seq_plane = None if f.seq_plane is None else _np(f.seq_plane)
        self.seq_betas = None if f.seq_betas is None else _np(f.seq_betas)[0]
        self.seq_w = math.sqrt(f._seq_weight()) if (
            self.seq_plane is not None or self.seq_betas is not None) else 0.0
        self.beta_w = math.sqrt(w['betas'] / max(f.seq_count, 1)) if \
            self.seq_betas is not None else math.sqrt(w['betas'])
        self.lo, self.hi, self.neutral = f.limits_np
        self.height = f.height
        if f.height is not None:
            top, bottom = f._stature_ids
            m = f.model64
            self.stature0 = float(m.v_template[top, 1] - m.v_template[bottom, 1])
            self.stature_dir = _np(m.shapedirs[top, 1] - m.shapedirs[bottom, 1])
        self.prev = None if prev is None else {k: _row(v, 0) for k, v in prev.items()}
        # the temporal terms are the last rows (smooth_pose, smooth_transl)
        self.temporal_rows = 0 if prev is None else 69 + 3
        self.final_r = None
        self._forward_key = self._forward_out = None

    def forward_at(self, x):
        """The last forward's output if it was at ``x`` (P,), else None."""
        return self._forward_out if self._forward_key == x.tobytes() else None

    def x0(self):
        """The stage's start (P,) from the fixed state."""
        if not self.names:
            return np.zeros(0)
        return np.concatenate([self.fixed[n] for n in self.names])

    def state_of(self, x):
        """{name: (D,)} the row's parameters with x in place."""
        st = dict(self.fixed)
        for n, sl in self.slices.items():
            st[n] = x[sl]
        return st

    def evaluate(self, x, jacobian=False):
        """Residuals r (M,) (and J (M, P) with ``jacobian``) at x (P,)."""
        r, blocks = self._terms(x, jacobian)
        if not jacobian:
            return r
        dense = []
        for b in blocks:
            if isinstance(b, Diag):
                j = np.zeros((len(b.values), self.size))
                if b.cols is not None:
                    j[:, b.cols] = np.diag(b.values)
                b = j
            dense.append(b)
        return r, np.concatenate(dense, 0)

    def normal_equations(self, x):
        """R (M,), J^T J (P, P) and J^T r (P,) at x, without forming the prior rows of J
        (identities on a parameter: they add to the diagonal only)."""
        r, blocks = self._terms(x, True)
        g = np.zeros(self.size)
        diag = np.zeros(self.size)
        dense, dense_r = [], []
        at = 0
        for b in blocks:
            if isinstance(b, Diag):
                m = len(b.values)
                if b.cols is not None:
                    diag[b.cols] += b.values * b.values
                    g[b.cols] += b.values * r[at:at + m]
            else:
                m = b.shape[0]
                dense.append(b)
                dense_r.append(r[at:at + m])
            at += m
        jd = np.concatenate(dense, 0)
        a = jd.T @ jd
        g += jd.T @ np.concatenate(dense_r)
        a[np.diag_indices(self.size)] += diag
        return r, a, g

    def _terms(self, x, jacobian):
        """R (M,) and, with ``jacobian``, its row blocks: dense (m, P) arrays or
        :class:`Diag` identities."""
        st = self.state_of(x)
        sl = self.slices
        pose = np.concatenate([st['global_orient'], st['body_pose']])
        want_pose = jacobian and ('global_orient' in sl or 'body_pose' in sl)
        if want_pose and 'body_pose' not in sl:
            want_pose = 'root'  # the root's three columns only
        want_shape = jacobian and 'betas' in sl
        key = x.tobytes()
        if self._forward_key == key:  # the residuals' forward of this point, reused
            out = dict(self._forward_out)
        else:
            out = self.kin.forward(st['betas'][None], pose[None], st['transl'][None])
            self._forward_key, self._forward_out = key, out
        if want_pose or want_shape:
            out = dict(out)
            self.kin.add_jacobians(out, want_pose, want_shape)
        kp = out['keypoints'][0]
        p = self.size
        dkp = None
        if jacobian:
            dkp = np.zeros((25, 3, p))
            if 'global_orient' in sl:
                dkp[..., sl['global_orient']] = out['d_pose'][0, ..., :3]
            if 'body_pose' in sl:
                dkp[..., sl['body_pose']] = out['d_pose'][0, ..., 3:]
            if 'transl' in sl:
                dkp[..., sl['transl']] = self.kin.transl_weight[:, None, None] * EYE3
            if 'betas' in sl:
                dkp[..., sl['betas']] = out['d_betas'][0]
        rows, jrows = [], []

        def add(r, j):
            rows.append(r)
            if jacobian:
                jrows.append(j)

        w = self.w
        if self.data3d:
            diff = (kp - self.x3d) * self.w3d[:, None]
            s = self.kp3d_sigma
            s2 = s * s + diff * diff
            jd = None
            if dkp is not None:
                g = (s ** 3 / (s2 * np.sqrt(s2))) * self.w3d[:, None]        # (25, 3)
                jd = (g[..., None] * dkp).reshape(75, p)
            add((diff * s / np.sqrt(s2)).reshape(-1), jd)
        elif self.mirror_terms:  # both views' reprojections in one call: real, then mirror
            add(*self._both_views(st, kp, dkp))
            self._plane_terms(st, add, jacobian)
        else:
            add(*reprojection(kp, dkp, self.real, self.scale_real, w['data_sigma'], self.K))
        self._priors(st, add, jacobian)
        return np.concatenate(rows), jrows

    def _both_views(self, st, kp, dkp):
        """The real keypoints' and their reflections' reprojection rows (100,) and their
        Jacobian (100, P) or None, as one block (the real view's 50 rows first)."""
        sl = self.slices
        kpm, dkpm = reflected(kp, dkp, st['plane'][:3], st['plane'][3],
                              sl['plane'].start if 'plane' in sl else None)
        points = np.concatenate([kp, kpm[FLIP25]])
        d_points = None if dkp is None else np.concatenate([dkp, dkpm[FLIP25]])
        return reprojection(points, d_points, self.both_obs, self.both_scale,
                            self.w['data_sigma'], self.K)

    def _plane_terms(self, st, add, jacobian):
        w, sl, p = self.w, self.slices, self.size
        v = st['plane'][:3]
        vn = max(math.sqrt(float(v @ v)), 1e-9)
        n = v / vn
        jp = None
        if jacobian:
            jp = np.zeros((1, p))
            if 'plane' in sl:
                jp[0, sl['plane'].start:sl['plane'].start + 3] = 100.0 * n
        add(np.array([100.0 * (vn - 1.0)]), jp)
        if self.normal_prior is not None:
            sw = math.sqrt(w['normal_prior'])
            jn = None
            if jacobian:
                jn = np.zeros((3, p))
                if 'plane' in sl:
                    proj = (EYE3 - n[:, None] * n) / vn
                    c = sl['plane'].start
                    jn[:, c:c + 3] = -sw * _skew3(self.normal_prior) @ proj
            add(sw * cross3(n, self.normal_prior), jn)
        if self.seq_plane is not None:
            add(self.seq_w * (st['plane'] - self.seq_plane),
                self._identity('plane', self.seq_w) if jacobian else None)

    def _identity(self, name, scale, mask=None):
        """Scale * d(param)/dx as a :class:`Diag` block (``mask`` (D,) scales each row)."""
        dim = SIZES.get(name, self.kin.num_betas)
        values = np.full(dim, float(scale)) if mask is None else scale * mask
        return Diag(self.slices.get(name), values)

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
            add(self.seq_w * (betas - self.seq_betas),
                self._identity('betas', self.seq_w) if jacobian else None)
        add(self.beta_w * betas, self._identity('betas', self.beta_w) if jacobian else None)
        if self.height is not None:
            sh = math.sqrt(w['height'])
            jh = None
            if jacobian:
                jh = np.zeros((1, self.size))
                if 'betas' in self.slices:
                    jh[0, self.slices['betas']] = sh * self.stature_dir
            add(np.array([sh * (self.stature0 + self.stature_dir @ betas - self.height)]), jh)
        if self.prev is not None:
            s1, s2 = math.sqrt(w['smooth_pose']), math.sqrt(w['smooth_transl'])
            add(s1 * (pose - self.prev['body_pose']),
                self._identity('body_pose', s1) if jacobian else None)
            add(s2 * (st['transl'] - self.prev['transl']),
                self._identity('transl', s2) if jacobian else None)


def reflected(kp, dkp, v, d, plane_col=None):
    """Points kp (N, 3) reflected in the plane n . x = d, n = v / |v|, and their Jacobian
    from dkp (N, 3, P) or None: H dkp, plus the plane's columns (``plane_col``: where its
    four (v, d) start, None when not optimised). Returns (N, 3), (N, 3, P) or None, in the
    points' own labels (callers flip them)."""
    vn = max(math.sqrt(float(v @ v)), 1e-9)
    n = v / vn
    dist = kp @ n - d                                                       # (N,)
    out = kp - 2.0 * dist[:, None] * n
    if dkp is None:
        return out, None
    nn = n[:, None] * n
    jac = np.matmul(EYE3 - 2.0 * nn, dkp)
    if plane_col is not None:
        # d/dn of kp - 2 (kp.n - d) n = -2 [(kp.n - d) I + n kp^T]; dn/dv = (I - nn^T) / |v|
        dn = -2.0 * (dist[:, None, None] * EYE3 + n[None, :, None] * kp[:, None, :])
        jac[..., plane_col:plane_col + 3] += dn @ ((EYE3 - nn) / vn)
        jac[..., plane_col + 3] += 2.0 * n
    return out, jac


class Diag:
    """Rows of a Jacobian that are a diagonal on one parameter's columns: row i is
    values[i] at column cols.start + i (cols None: the parameter is not optimised, the rows
    are zero)."""

    __slots__ = ('cols', 'values')

    def __init__(self, cols, values):
        self.cols, self.values = cols, values


def cross3(a, b):
    """The cross product of two 3-vectors (np.cross spends ~50 us on its axis handling)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def _skew3(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def levenberg_marquardt(problem, x0, iters, lam=1e-3, rel_tol=1e-7, max_lam=1e8):
    """Minimize ||r(x)||^2 of a :class:`Problem` (the steps and damping of
    :class:`~mirror_pose_ros.fitting.solver.LevenbergMarquardt`, with the analytic
    Jacobian: a trial point's Jacobian is taken with its residuals, so an accepted step
    costs one evaluation). Stops after ``iters`` accepted steps, when a step lowers the
    cost by less than ``rel_tol`` of it, when the linear model predicts less than that for
    the next step (without evaluating it), or when no damping lowers it.

    Returns:
        x (P,), cost, evaluations; the residuals at x are left in ``problem.final_r``.
    """
    x = np.array(x0, dtype=np.float64)
    last_accepted = True
    r, a, g = problem.normal_equations(x)
    cost = float(r @ r)
    evaluations = 1
    problem.final_r = r
    if not math.isfinite(cost):
        return x, cost, evaluations
    for it in range(iters):
        # The last step's Jacobian would never be used: its residuals alone (the same
        # result, ~half an evaluation less: a warm frame's 3 evaluations -> 2.5)
        last = it == iters - 1
        diag = np.diagonal(a) + 1e-6
        accepted = False
        while lam < max_lam:
            try:
                step = np.linalg.solve(a + np.diag(lam * diag), -g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            # The linear model's decrease -2 g.h - h^T A h: below rel_tol of the cost, the
            # step is not worth an evaluation (a converged warm frame stops here).
            predicted = -2.0 * float(g @ step) - float(step @ a @ step)
            if predicted < rel_tol * cost:
                return x, cost, evaluations
            # After an accepted step the next is likely accepted too: its residuals and
            # normal equations in one go; after a rejection, the residuals first (the
            # forward is kept for the normal equations if it is accepted).
            trial = x + step
            if last_accepted and not last:
                r_new, a_new, g_new = problem.normal_equations(trial)
            else:
                r_new = a_new = g_new = problem.evaluate(trial)
            evaluations += 1
            c_new = float(r_new @ r_new)
            if math.isfinite(c_new) and c_new < cost:
                if last:
                    problem.final_r = r_new
                    return trial, c_new, evaluations
                if a_new is r_new:
                    r_new, a_new, g_new = problem.normal_equations(trial)
                accepted = last_accepted = True
                break
            last_accepted = False
            lam *= 4.0
        if not accepted:
            break
        rel = (cost - c_new) / max(cost, 1e-12)
        lam = max(lam / 3.0, 1e-9)
        x, r, a, g, cost = x + step, r_new, a_new, g_new, c_new
        problem.final_r = r
        if rel < rel_tol:
            break
    return x, cost, evaluations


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


class WindowProblem:
    """The shape window's least squares (:meth:`~.shape.ShapePolicy._window_problem`)
    with its analytic Jacobian: x = beta (S), plane (4), then per frame root rotation (3)
    and translation (3); residuals frame-major (W x 100 reprojections), then the plane's
    norm, the shape prior, the normal prior and the stature, as the torch version.

    Args:
        kin: :class:`KeypointKinematics`; K (3, 3).
        real, mirror: (W, 25, 3); scale_real, scale_mirror: (W,); pose: (W, 69).
        w: the weights; normal_prior (3,) or None; height: metres or None;
        stature: (stature0, stature_dir (S,)) when height is given.
    """

    def __init__(self, kin, K, real, mirror, scale_real, scale_mirror, pose, w,
                 normal_prior=None, height=None, stature=None):
        self.kin, self.K = kin, K
        self.real, self.mirror = real, mirror
        self.sr, self.sm, self.pose = scale_real, scale_mirror, pose
        self.w, self.normal_prior, self.height, self.stature = w, normal_prior, height, stature
        self.frames = len(real)
        self.nb = kin.num_betas
        self.size = self.nb + 4 + 6 * self.frames

    def evaluate(self, x, jacobian=False):
        """R (M,) (and J (M, P)) at x (P,)."""
        nb, wn, w = self.nb, self.frames, self.w
        shared = nb + 4
        betas, plane = x[:nb], x[nb:shared]
        per = x[shared:].reshape(wn, 6)
        out = self.kin.forward(np.broadcast_to(betas, (wn, nb)),
                               np.concatenate([per[:, :3], self.pose], 1), per[:, 3:],
                               jacobian='root' if jacobian else False,
                               shape_jacobian=jacobian)
        v = plane[:3]
        vn = max(np.linalg.norm(v), 1e-9)
        n, d = v / vn, plane[3]
        eye = np.eye(3)
        rows, jac = [], None
        if jacobian:
            m_rows = 100 * wn + 1 + nb + (3 if self.normal_prior is not None else 0) + \
                (1 if self.height is not None else 0)
            jac = np.zeros((m_rows, self.size))
            proj = (eye - np.outer(n, n)) / vn
        kp = out['keypoints'].reshape(-1, 3)                                # (W*25, 3)
        sr, sm = np.repeat(self.sr, 25), np.repeat(self.sm, 25)
        dkp = None
        if jacobian:  # local columns: beta (S), plane (4), orient (3), transl (3)
            dkp = np.zeros((wn, 25, 3, shared + 6))
            dkp[..., :nb] = out['d_betas']
            dkp[..., shared:shared + 3] = out['d_pose'][..., :3]
            dkp[..., shared + 3:] = self.kin.transl_weight[:, None, None] * eye
            dkp = dkp.reshape(wn * 25, 3, shared + 6)
        kpm, dkpm = reflected(kp, dkp, v, d, nb)
        kpm = kpm.reshape(wn, 25, 3)[:, FLIP25].reshape(-1, 3)
        if dkpm is not None:
            dkpm = dkpm.reshape(wn, 25, 3, -1)[:, FLIP25].reshape(wn * 25, 3, -1)
        r1, j1 = reprojection(kp, dkp, self.real.reshape(-1, 3), sr, w['data_sigma'], self.K)
        r2, j2 = reprojection(kpm, dkpm, self.mirror.reshape(-1, 3), sm, w['data_sigma'],
                              self.K)
        rows.append(np.concatenate([r1.reshape(wn, 50), r2.reshape(wn, 50)], 1).reshape(-1))
        if jacobian:  # frame-major rows: frame i's 100, shared columns and its own six
            local = np.concatenate([j1.reshape(wn, 50, -1), j2.reshape(wn, 50, -1)], 1)
            jac[:100 * wn, :shared] = local[..., :shared].reshape(100 * wn, shared)
            rr = np.arange(100 * wn)[:, None]
            cc = shared + 6 * (rr // 100) + np.arange(6)[None]
            jac[rr, cc] = local[..., shared:].reshape(100 * wn, 6)
        at = 100 * wn
        rows.append(np.array([100.0 * (vn - 1.0)]))
        sb = math.sqrt(w['betas'])
        rows.append(sb * betas)
        if jacobian:
            jac[at, nb:nb + 3] = 100.0 * n
            jac[at + 1:at + 1 + nb, :nb] = sb * np.eye(nb)
        at += 1 + nb
        if self.normal_prior is not None:
            s = math.sqrt(w['normal_prior'] * wn)
            rows.append(s * cross3(n, self.normal_prior))
            if jacobian:
                jac[at:at + 3, nb:nb + 3] = -s * _skew3(self.normal_prior) @ proj
            at += 3
        if self.height is not None:
            s = math.sqrt(w['height'] * wn)
            s0, sd = self.stature
            rows.append(np.array([s * (s0 + sd @ betas - self.height)]))
            if jacobian:
                jac[at, :nb] = s * sd
        r = np.concatenate(rows)
        return (r, jac) if jacobian else r

