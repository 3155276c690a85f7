"""The plane rows and priors of :class:`.fast.Problem` (its ``_plane_terms`` and ``_priors``)
as one compiled (numba) loop, and what they add to the normal equations, so that a
normal-equations call is the data term's rows, this call and one J^T J. (In numpy the eight
small terms and their diagonal blocks took ~70 of a warm evaluation's ~200 us.) A test
compares both paths to 1e-12; without numba (``views_kernel.AVAILABLE``) the numpy path
runs.

Rows, in the order of the numpy path: with the plane rows (``plane_rows``) the unit norm
(1), the normal prior (3, ``normal_prior``), the stream's plane (4, ``seq_plane``); then
the joint limits (69), the pose prior (69), the stream's beta (S, ``seq_betas``), the
betas' prior (S), the stature (1, ``height``) and the temporal terms (69 + 3, ``prev``;
the pose rows each with its own multiplier, 1 but in a smoother's refits).

Shapes: B rows; P the stage's parameters; S shape coefficients.
"""

import numpy as np

from mirror_pose_ros.fitting.views_kernel import _jit


@_jit
def _cross(a0, a1, a2, b0, b1, b2, out):
    out[0] = a1 * b2 - a2 * b1
    out[1] = a2 * b0 - a0 * b2
    out[2] = a0 * b1 - a1 * b0


@_jit
def _col(start, k):
    """Column k of a parameter that starts at ``start`` (-1: not optimised)."""
    return start + k if start >= 0 else -1


@_jit
def _diag_row(dg, gg, jacobian, value, res, col):
    """A row that is ``value`` on parameter ``col`` alone (-1: not optimised): its J^T J
    diagonal and J^T r entries."""
    if jacobian and col >= 0:
        dg[col] += value * value
        gg[col] += value * res


@_jit
def _diag_rows(x, target, w, col, jacobian, r, i, dg, gg):
    """Rows w (x - target) from r[i] on, each on one parameter (from ``col``, -1: not
    optimised). Returns the next row."""
    for k in range(x.shape[0]):
        r[i] = w * (x[k] - target[k])
        _diag_row(dg, gg, jacobian, w, r[i], _col(col, k))
        i += 1
    return i


@_jit
def _weighted_rows(x, target, w, ws, col, jacobian, r, i, dg, gg):
    """Rows w ws[k] (x[k] - target[k]) from r[i] on, as :func:`_diag_rows`. Returns the
    next row."""
    for k in range(x.shape[0]):
        wk = w * ws[k]
        r[i] = wk * (x[k] - target[k])
        _diag_row(dg, gg, jacobian, wk, r[i], _col(col, k))
        i += 1
    return i


@_jit
def _plane_block(plane, prior, seq_plane, seq_w, has_prior, has_seq_plane, c_plane,
                 sw_normal, jacobian, r, rd, jd, dg, gg):
    """The plane rows of one row, from r[0] and rd[0] on. Returns (next row, next dense
    row)."""
    cr = np.empty(3)
    col = np.empty(3)
    vn = max(np.sqrt(plane[0] ** 2 + plane[1] ** 2 + plane[2] ** 2), 1e-9)
    n = (plane[0] / vn, plane[1] / vn, plane[2] / vn)
    r[0] = rd[0] = 100.0 * (vn - 1.0)  # the unit norm
    if jacobian and c_plane >= 0:
        for u in range(3):
            jd[0, c_plane + u] = 100.0 * n[u]
    i = d = 1
    if has_prior:  # n x prior = -[prior]x n
        _cross(prior[0], prior[1], prior[2], n[0], n[1], n[2], cr)
        for u in range(3):
            r[i + u] = rd[d + u] = -sw_normal * cr[u]
        if jacobian and c_plane >= 0:
            for w in range(3):  # column w of -sw [prior]x (I - n n^T) / |v|
                for t in range(3):
                    col[t] = ((1.0 if t == w else 0.0) - n[t] * n[w]) / vn
                _cross(prior[0], prior[1], prior[2], col[0], col[1], col[2], cr)
                for u in range(3):
                    jd[d + u, c_plane + w] = -sw_normal * cr[u]
        i += 3
        d += 3
    if has_seq_plane:
        i = _diag_rows(plane, seq_plane, seq_w, c_plane, jacobian, r, i, dg, gg)
    return i, d


@_jit
def extra_rows(plane, normal_prior, seq_plane, seq_w, pose, lo, hi, neutral, betas, seq_betas,
               beta_w, height, height_w, stature0, stature_dir, prev_pose, prev_pose_sw,
               transl, prev_transl, weights, flags, cols, p, jacobian):
    """The plane rows and priors of B rows.

    Args:
        plane (B, 4); normal_prior (B, 3); seq_plane (B, 4); seq_w (B,) the stream terms'
        sqrt weight; pose (B, 69) body pose; lo, hi, neutral (B, 69); betas, seq_betas
        (B, S); beta_w (B,); height, height_w (B,); stature0 the rest stature,
        stature_dir (S,) its change per beta; prev_pose (B, 69) and its rows' sqrt
        multipliers prev_pose_sw (B, 69), transl, prev_transl (B, 3); weights (5,) sqrt
        of joint_limits, pose_l2, normal_prior, smooth_pose, smooth_transl; flags (6,)
        plane_rows, normal_prior, seq_plane, seq_betas, height, prev; cols (4,) where
        body_pose, transl, betas and plane start in the stage's parameters (-1: not
        optimised); p the stage's parameter count; jacobian.
    Returns:
        r (B, M) the rows' residuals; for the normal equations (zeros without
        ``jacobian``): the dense rows' residuals rd (B, D) and Jacobian jd (B, D, p) (the
        unit norm, the normal prior, the stature), and the diagonal rows' J^T J diagonal
        dg (B, p) and J^T r gg (B, p).
    """
    nb, ns = betas.shape
    plane_rows, has_prior, has_seq_plane = flags[0], flags[1], flags[2]
    has_seq_betas, has_height, has_prev = flags[3], flags[4], flags[5]
    c_pose, c_transl, c_betas, c_plane = cols[0], cols[1], cols[2], cols[3]
    m = (1 + 3 * has_prior + 4 * has_seq_plane) * plane_rows + 138 + ns * (1 + has_seq_betas) + \
        has_height + 72 * has_prev
    nd = (1 + 3 * has_prior) * plane_rows + has_height
    r = np.empty((nb, m))
    rd = np.zeros((nb, nd))
    jd = np.zeros((nb, nd, p))
    dg = np.zeros((nb, p))
    gg = np.zeros((nb, p))
    sw_lim, sw_pose, sw_normal, s_pose, s_transl = (weights[0], weights[1], weights[2],
                                                     weights[3], weights[4])
    for b in range(nb):
        dgb, ggb, rb, rdb, jdb = dg[b], gg[b], r[b], rd[b], jd[b]
        i = d = 0
        if plane_rows:
            i, d = _plane_block(plane[b], normal_prior[b], seq_plane[b], seq_w[b], has_prior,
                                has_seq_plane, c_plane, sw_normal, jacobian, rb, rdb, jdb,
                                dgb, ggb)
        for j in range(69):  # joint limits
            below, above = lo[b, j] - pose[b, j], pose[b, j] - hi[b, j]
            rb[i] = sw_lim * (max(below, 0.0) + max(above, 0.0))
            sign = (1.0 if above > 0 else 0.0) - (1.0 if below > 0 else 0.0)
            _diag_row(dgb, ggb, jacobian, sw_lim * sign, rb[i], _col(c_pose, j))
            i += 1
        i = _diag_rows(pose[b], neutral[b], sw_pose, c_pose, jacobian, rb, i, dgb, ggb)
        if has_seq_betas:
            i = _diag_rows(betas[b], seq_betas[b], seq_w[b], c_betas, jacobian, rb, i, dgb, ggb)
        i = _diag_rows(betas[b], np.zeros(ns), beta_w[b], c_betas, jacobian, rb, i, dgb, ggb)
        if has_height:
            acc = stature0 - height[b]
            for s in range(ns):
                acc += betas[b, s] * stature_dir[s]
            rb[i] = rdb[d] = height_w[b] * acc
            if jacobian and c_betas >= 0:
                for s in range(ns):
                    jdb[d, c_betas + s] = height_w[b] * stature_dir[s]
            i += 1
        if has_prev:
            i = _weighted_rows(pose[b], prev_pose[b], s_pose, prev_pose_sw[b], c_pose,
                               jacobian, rb, i, dgb, ggb)
            i = _diag_rows(transl[b], prev_transl[b], s_transl, c_transl, jacobian, rb, i, dgb,
                           ggb)
    return r, rd, jd, dg, gg


def problem_rows(problem, st, jacobian):
    """:func:`extra_rows` of a :class:`~.fast.Problem` at its rows' state ``st`` {name:
    (B, D)}: (r, rd, jd, dg, gg) as there. The inputs that do not change with the state
    (the stream's terms, the limits, the weights, the flags and columns) are gathered once
    per problem (``problem._compiled``)."""
    fixed = problem._compiled
    if fixed is None:
        fixed = problem._compiled = _fixed_inputs(problem)
    plane = st['plane'] if problem.mirror_terms else fixed[1]
    (prior, seq_plane, seq_w, lo, hi, neutral, seq_betas, beta_w, height, height_w,
     stature0, stature_dir, prev_pose, prev_pose_sw, prev_transl, weights, flags,
     cols) = fixed[0]
    return extra_rows(np.ascontiguousarray(plane), prior, seq_plane, seq_w,
                      np.ascontiguousarray(st['body_pose']), lo, hi, neutral,
                      np.ascontiguousarray(st['betas']), seq_betas, beta_w, height, height_w,
                      stature0, stature_dir, prev_pose, prev_pose_sw,
                      np.ascontiguousarray(st['transl']),
                      prev_transl, weights, flags, cols, problem.size, jacobian)


def _fixed_inputs(pb):
    """(the state-independent arguments of :func:`extra_rows` in order, zeros (B, 4) for
    an absent plane)."""
    w, b, sl = pb.w, pb.rows, pb.slices

    def zeros(n):
        return np.zeros((b, n))
    prev = pb.prev
    args = (
        pb.normal_prior if pb.normal_prior is not None else zeros(3),
        pb.seq_plane if pb.seq_plane is not None else zeros(4), pb.seq_w,
        pb.lo, pb.hi, pb.neutral,
        pb.seq_betas if pb.seq_betas is not None else zeros(pb.kin.num_betas), pb.beta_w,
        pb.height if pb.height is not None else np.zeros(b),
        pb.height_w if pb.height is not None else np.zeros(b),
        float(pb.stature0), np.asarray(pb.stature_dir, dtype=np.float64),
        prev['body_pose'] if prev is not None else zeros(69),
        prev['pose_sw'] if prev is not None else np.ones((b, 69)),
        prev['transl'] if prev is not None else zeros(3),
        np.sqrt([w['joint_limits'], w['pose_l2'], w.get('normal_prior', 0.0),
                 w.get('smooth_pose', 0.0), w.get('smooth_transl', 0.0)]),
        np.array([pb.mirror_terms, pb.normal_prior is not None, pb.seq_plane is not None,
                  pb.seq_betas is not None, pb.height is not None, prev is not None],
                 dtype=np.int64),
        np.array([sl[n].start if n in sl else -1
                  for n in ('body_pose', 'transl', 'betas', 'plane')], dtype=np.int64))
    return args, zeros(4)
