"""Compiled (numba) loops of the solver: the reflect objective's two-view reprojection rows
(:func:`both_views`: the same residuals and Jacobian as :meth:`.fast.Problem._both_views`'s
numpy path, :func:`.fast.reflected` then :func:`.fast.reprojection`, which spent ~150 us
in numpy calls on (50, 3, P) arrays; also the shape window's, a row per frame), and the
damped Levenberg-Marquardt step by Cholesky (:func:`damped_solve`). A test compares them
with numpy to 1e-12; without numba (or with ``MIRROR_POSE_NO_JIT=1``) the numpy path runs
(:data:`AVAILABLE`). :func:`precompile` compiles every loop once (the install step).

Shapes: B rows; P the stage's parameters.
"""

import numpy as np

from mirror_pose_ros.body import kinematics_kernel

AVAILABLE = kinematics_kernel.AVAILABLE
_jit = kinematics_kernel._jit


def _jit_fast(fn):
    """Compiled with reassociation allowed (fastmath: the Cholesky's dot products in SIMD
    lanes; a solve's rounding, not its arithmetic, changes)."""
    return _jit(fn, fastmath={'reassoc', 'contract'})


@_jit
def _point_rows(x, obs, scale, sigma, K, eps_z, r, dd):
    """One point x (3,)'s two robust reprojection residuals (into r (2,)) against obs
    (x, y, confidence), and their derivative d r / d x (into dd (2, 3))."""
    z = max(x[2], eps_z)
    inv = 1.0 / scale
    wt = np.sqrt(obs[2])
    zc = 1.0 if x[2] > eps_z else 0.0
    for c in range(2):
        f = K[c, c]
        e = (x[c] / z * f + K[c, 2] - obs[c]) * inv
        s2 = sigma * sigma + e * e
        r[c] = e * sigma / np.sqrt(s2) * wt
        g = (sigma ** 3 / (s2 * np.sqrt(s2))) * wt * inv
        dd[c, 0] = dd[c, 1] = 0.0
        dd[c, c] = f / z * g
        dd[c, 2] = -f * x[c] / (z * z) * zc * g


@_jit
def _plane_rows(kp, n, dist, proj, dd, jac, plane_col):
    """A reflected point's two rows' plane columns (into jac (2, P) at plane_col..+4):
    d/dn of kp - 2 (kp.n - d) n = -2 [(kp.n - d) I + n kp^T], dn/dv = proj; d/dd = 2 n."""
    dplane = np.empty((3, 4))
    for u in range(3):
        for w in range(3):
            acc = 0.0
            for t in range(3):
                acc += -2.0 * ((dist if u == t else 0.0) + n[u] * kp[t]) * proj[t, w]
            dplane[u, w] = acc
        dplane[u, 3] = 2.0 * n[u]
    for c in range(2):
        for w in range(4):
            jac[c, plane_col + w] += dd[c, 0] * dplane[0, w] + dd[c, 1] * dplane[1, w] + \
                dd[c, 2] * dplane[2, w]


@_jit
def both_views(kp, dkp, plane, plane_col, flip, obs, scale, sigma, K, eps_z):
    """Reprojection rows of the real keypoints and of their reflections.

    Args:
        kp (B, 25, 3) keypoints; dkp (B, 25, 3, P) their Jacobian; plane (B, 4) (v, d),
        the mirror n . x = d with n = v / |v|; plane_col where the plane's four columns
        start (-1: not optimised); flip (25,) the mirror image's keypoint order
        (FLIP25); obs (B, 50, 3) the real then the mirror detections (x, y, confidence);
        scale (B, 50) each point's person scale; sigma the robust scale; K (B, 3, 3);
        eps_z the projection's depth clamp.
    Returns:
        r (B, 100), J (B, 100, P): the real view's 50 rows, then the mirror's, (x, y) a
        point.
    """
    nb, nk, np_ = kp.shape[0], kp.shape[1], dkp.shape[3]
    r = np.empty((nb, 4 * nk))
    jac = np.zeros((nb, 4 * nk, np_))
    h = np.empty((3, 3))
    proj = np.empty((3, 3))
    x = np.empty(3)
    dd = np.empty((2, 3))
    dh = np.empty((2, 3))
    for b in range(nb):
        vn = max(np.sqrt(plane[b, 0] ** 2 + plane[b, 1] ** 2 + plane[b, 2] ** 2), 1e-9)
        n = np.array([plane[b, 0] / vn, plane[b, 1] / vn, plane[b, 2] / vn])
        for u in range(3):
            for w in range(3):
                nn = n[u] * n[w]
                h[u, w] = (1.0 if u == w else 0.0) - 2.0 * nn
                proj[u, w] = ((1.0 if u == w else 0.0) - nn) / vn
        for m in range(2 * nk):
            mirror = m >= nk
            k = flip[m - nk] if mirror else m
            dist = 0.0
            if mirror:
                dist = kp[b, k, 0] * n[0] + kp[b, k, 1] * n[1] + kp[b, k, 2] * n[2] - \
                    plane[b, 3]
            for u in range(3):
                x[u] = kp[b, k, u] - 2.0 * dist * n[u] if mirror else kp[b, k, u]
            _point_rows(x, obs[b, m], scale[b, m], sigma, K[b], eps_z, r[b, 2 * m:2 * m + 2],
                        dd)
            for c in range(2):  # (d r / d kp: through the reflection H for the mirror)
                for u in range(3):
                    dh[c, u] = dd[c, 0] * h[0, u] + dd[c, 1] * h[1, u] + \
                        dd[c, 2] * h[2, u] if mirror else dd[c, u]
                row = 2 * m + c
                for q in range(np_):
                    jac[b, row, q] = dh[c, 0] * dkp[b, k, 0, q] + dh[c, 1] * dkp[b, k, 1, q] + \
                        dh[c, 2] * dkp[b, k, 2, q]
            if mirror and plane_col >= 0:
                _plane_rows(kp[b, k], n, dist, proj, dd, jac[b, 2 * m:2 * m + 2], plane_col)
    return r, jac


@_jit_fast
def damped_solve(a, g, lam, diag):
    """The Levenberg-Marquardt step h of (a + diag(lam * diag)) h = -g by Cholesky, for
    each row: a (B, P, P) symmetric positive semi-definite, g (B, P), lam (B,), diag
    (B, P). Returns h (B, P) and ok (B,) (False where the damped matrix is not positive
    definite: no step). ~25 us for P = 79, against np.linalg.solve's ~60 (its LU and call
    overhead)."""
    nb, p = g.shape
    h = np.zeros((nb, p))
    ok = np.ones(nb, dtype=np.bool_)
    low = np.empty((p, p))
    inv = np.empty(p)  # 1 / the factor's diagonal (a multiply, not a divide, per entry)
    y = np.empty(p)
    for b in range(nb):
        for i in range(p):  # row by row: L_ij = (a_ij - L_i. L_j.) / L_jj, then L_ii
            for j in range(i):
                s = a[b, i, j]
                for t in range(j):
                    s -= low[i, t] * low[j, t]
                low[i, j] = s * inv[j]
            s = a[b, i, i] + lam[b] * diag[b, i]
            for t in range(i):
                s -= low[i, t] * low[i, t]
            if not s > 0.0:
                ok[b] = False
                break
            low[i, i] = np.sqrt(s)
            inv[i] = 1.0 / low[i, i]
        if not ok[b]:
            continue
        for i in range(p):
            s = -g[b, i]
            for t in range(i):
                s -= low[i, t] * y[t]
            y[i] = s * inv[i]
        for i in range(p - 1, -1, -1):
            s = y[i]
            for t in range(i + 1, p):
                s -= low[t, i] * h[b, t]
            h[b, i] = s * inv[i]
    return h, ok


def precompile():
    """Compile (or load from the disk cache) every compiled loop by one fitter warm-up on
    the embedded model: the install step runs it (``python -m
    mirror_pose_ros.fitting.views_kernel``), so that no test or node pays the ~10 s of a
    first compilation. Returns the seconds it took."""
    import time

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.fitting.fitter import MirrorFitter
    from mirror_pose_ros.types import Camera
    t0 = time.perf_counter()
    if AVAILABLE:
        k = np.array([[1000.0, 0.0, 640.0], [0.0, 1000.0, 360.0], [0.0, 0.0, 1.0]])
        MirrorFitter(load_body_model(), Camera(k), 'reflect',
                     normal_prior=np.array([0.0, 0.0, 1.0])).warm_up()
    return time.perf_counter() - t0


if __name__ == '__main__':
    print(f'compiled loops ready ({"numba" if AVAILABLE else "numba missing: numpy path"}, '
          f'{precompile():.1f} s)')
