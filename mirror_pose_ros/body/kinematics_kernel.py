"""Compiled (numba) loops of :class:`~.kinematics.KeypointKinematics`: the same keypoints
and analytic Jacobians as its numpy path, in one call each instead of ~40 numpy calls on
arrays of a few hundred numbers (where the numpy path's time was its calls' overhead).

Each function is the numpy path's arithmetic written as loops (the derivation is in
:mod:`.kinematics`); a test compares them to 1e-12. Compiled once per install and cached
on disk (numba ``cache=True``, in ``__pycache__`` or the user's cache folder; where neither
is writable, once per process); ``MIRROR_POSE_NO_JIT=1``, or numba missing, leaves the
numpy path.

Shapes: B rows; J joints (24); K keypoints; P pairs; S shape coefficients.
"""

import os

import numpy as np

try:
    if os.environ.get('MIRROR_POSE_NO_JIT', '') not in ('', '0'):
        raise ImportError('MIRROR_POSE_NO_JIT')
    import numba
except ImportError:  # (the numpy path)
    numba = None

AVAILABLE = numba is not None


def _jit(fn, **options):
    """numba.njit with the disk cache, or without it where no cache folder is writable
    (numba refuses ``cache=True`` there: a read-only install with no writable home; the
    loops are then compiled once per process). Without numba: ``fn`` itself."""
    if numba is None:
        return fn
    try:
        return numba.njit(cache=True, nogil=True, **options)(fn)
    except RuntimeError:  # ("cannot cache function ...: no locator available")
        return numba.njit(nogil=True, **options)(fn)


@_jit
def _rodrigues(r0, r1, r2, rot, jl):
    """Rotation (3, 3) and left Jacobian (3, 3) of one axis-angle vector, into rot, jl
    (:func:`.kinematics.rodrigues`: the same series near 0)."""
    sq = r0 * r0 + r1 * r1 + r2 * r2
    if sq < 1e-6:
        a = 1.0 - sq / 6.0
        b = 0.5 - sq / 24.0
        c = 1.0 / 6.0 - sq / 120.0
    else:
        t = np.sqrt(sq)
        s = np.sin(t)
        a = s / t
        b = (1.0 - np.cos(t)) / sq
        c = (t - s) / (sq * t)
    r = (r0, r1, r2)
    # [r]x and [r]x^2 = r r^T - |r|^2 I
    k = ((0.0, -r2, r1), (r2, 0.0, -r0), (-r1, r0, 0.0))
    for i in range(3):
        for j in range(3):
            k2 = r[i] * r[j] - (sq if i == j else 0.0)
            eye = 1.0 if i == j else 0.0
            rot[i, j] = eye + a * k[i][j] + b * k2
            jl[i, j] = eye + b * k[i][j] + c * k2


@_jit
def _tree(pose, offsets, parents, rot, jl, world, pos):
    """One row's local rotations (into rot, jl (J, 3, 3)) composed down the tree (parents
    before children): world (J, 3, 3), pos (J, 3)."""
    for j in range(parents.shape[0]):
        _rodrigues(pose[3 * j], pose[3 * j + 1], pose[3 * j + 2], rot[j], jl[j])
        p = parents[j]
        if p < 0:
            for u in range(3):
                pos[j, u] = offsets[j, u]
                for v in range(3):
                    world[j, u, v] = rot[j, u, v]
            continue
        for u in range(3):
            acc = pos[p, u]
            for v in range(3):
                acc += world[p, u, v] * offsets[j, v]
                world[j, u, v] = world[p, u, 0] * rot[j, 0, v] + world[p, u, 1] * rot[j, 1, v] + \
                    world[p, u, 2] * rot[j, 2, v]
            pos[j, u] = acc


@_jit
def _posed(q_rest, world, pos, pair_joint, c, qp, feature, posed):
    """One row's posed pair points G_j (q_p + correctives) + c_p p_j (P, 3), into posed."""
    q = np.empty(3)
    for p in range(q_rest.shape[0]):
        j = pair_joint[p]
        for u in range(3):
            q[u] = q_rest[p, u]
            if qp.shape[0] > 0:
                row = 3 * p + u
                for f in range(feature.shape[0]):
                    q[u] += feature[f] * qp[row, f]
        for u in range(3):
            posed[p, u] = world[j, u, 0] * q[0] + world[j, u, 1] * q[1] + \
                world[j, u, 2] * q[2] + c[p] * pos[j, u]


@_jit
def forward(pose, transl, offsets, q_rest, parents, pair_joint, c, e_pair, e_k, e_w,
            vw_sum, jw, qp):
    """Keypoints and the tree's world transforms.

    Args:
        pose (B, 72); transl (B, 3); offsets (B, J, 3) rest joints less their parents';
        q_rest (B, P, 3) pair points less c_p J_j; parents (J,); pair_joint (P,); c (P,);
        e_pair, e_k, e_w (N,): the (K, P) gather's nonzeros (pair, keypoint, weight);
        vw_sum (K,); jw (K, J);
        qp (P * 3, 207) pose correctives, or (0, 0).
    Returns:
        keypoints (B, K, 3), joints (B, J, 3) (with transl), world (B, J, 3, 3),
        pos (B, J, 3), posed (B, P, 3), jl (B, J, 3, 3).
    """
    nb, nj = pose.shape[0], parents.shape[0]
    npair, nk = q_rest.shape[1], vw_sum.shape[0]
    kp = np.zeros((nb, nk, 3))
    joints = np.empty((nb, nj, 3))
    world = np.empty((nb, nj, 3, 3))
    pos = np.empty((nb, nj, 3))
    posed = np.empty((nb, npair, 3))
    jl = np.empty((nb, nj, 3, 3))
    rot = np.empty((nj, 3, 3))
    feature = np.empty((nj - 1) * 9 if qp.shape[0] > 0 else 0)
    for b in range(nb):
        _tree(pose[b], offsets[b], parents, rot, jl[b], world[b], pos[b])
        if qp.shape[0] > 0:
            for j in range(1, nj):
                for u in range(3):
                    for v in range(3):
                        feature[(j - 1) * 9 + 3 * u + v] = rot[j, u, v] - (
                            1.0 if u == v else 0.0)
        _posed(q_rest[b], world[b], pos[b], pair_joint, c, qp, feature, posed[b])
        for n in range(e_pair.shape[0]):
            k, w, p = e_k[n], e_w[n], e_pair[n]
            for u in range(3):
                kp[b, k, u] += w * posed[b, p, u]
        for k in range(nk):
            for u in range(3):
                kp[b, k, u] += vw_sum[k] * transl[b, u]
                for j in range(nj):
                    if jw[k, j] != 0.0:
                        kp[b, k, u] += jw[k, j] * (pos[b, j, u] + transl[b, u])
        for j in range(nj):
            for u in range(3):
                joints[b, j, u] = pos[b, j, u] + transl[b, u]
    return kp, joints, world, pos, posed, jl


@_jit
def pose_jacobian(world, pos, posed, jl, parents, joints_used, nk, row_k, row_i,
                  row_w, pair_start, pair_idx, pair_val, joint_start, joint_idx, joint_val):
    """D kp / d pose (B, K, 3, 3 * joints_used): column 3 i + a of keypoint k is
    omega_ia x d_ki, omega_ia = G_parent(i) J_l(theta_i) e_a and
    d_ki = sum of k's pairs below i (posed) + its joint terms below i - w_ki p_i,
    over the R (k, i) rows where it is nonzero (row_k, row_i, row_w = w_ki; the entries
    of row r are pair_idx / pair_val [pair_start[r]:pair_start[r + 1]], and the joint
    terms' joint_idx / joint_val likewise)."""
    nb = world.shape[0]
    out = np.zeros((nb, nk, 3, 3 * joints_used))
    omega = np.empty((joints_used, 3, 3))
    d = np.empty(3)
    for b in range(nb):
        for i in range(joints_used):
            p = parents[i]
            for u in range(3):
                for a in range(3):
                    if p < 0:
                        omega[i, u, a] = jl[b, i, u, a]
                    else:
                        omega[i, u, a] = world[b, p, u, 0] * jl[b, i, 0, a] + \
                            world[b, p, u, 1] * jl[b, i, 1, a] + \
                            world[b, p, u, 2] * jl[b, i, 2, a]
        for r in range(row_k.shape[0]):
            i = row_i[r]
            if i >= joints_used:
                continue
            k = row_k[r]
            for u in range(3):
                d[u] = -row_w[r] * pos[b, i, u]
            for e in range(pair_start[r], pair_start[r + 1]):
                for u in range(3):
                    d[u] += pair_val[e] * posed[b, pair_idx[e], u]
            for e in range(joint_start[r], joint_start[r + 1]):
                for u in range(3):
                    d[u] += joint_val[e] * pos[b, joint_idx[e], u]
            for a in range(3):
                ox, oy, oz = omega[i, 0, a], omega[i, 1, a], omega[i, 2, a]
                col = 3 * i + a
                out[b, k, 0, col] = oy * d[2] - oz * d[1]
                out[b, k, 1, col] = oz * d[0] - ox * d[2]
                out[b, k, 2, col] = ox * d[1] - oy * d[0]
    return out


@_jit
def shape_jacobian(world, parents, bone_dirs, j_dirs, pair_joint, c, qs, e_pair, e_k, e_w,
                   jw):
    """D kp / d betas (B, K, 3, S) (:meth:`.kinematics.KeypointKinematics._shape_jacobian`):
    d p_j = d p_parent + G_parent (d bone_j); d t_j = d p_j - G_j dJ_j;
    d posed_p = G_j qs_p + c_p d t_j."""
    nb, nj = world.shape[0], parents.shape[0]
    ns, nk = j_dirs.shape[2], jw.shape[0]
    out = np.zeros((nb, nk, 3, ns))
    dpos = np.empty((nj, 3, ns))
    dtrans = np.empty((nj, 3, ns))
    for b in range(nb):
        for j in range(nj):
            p = parents[j]
            for u in range(3):
                for s in range(ns):
                    if p < 0:
                        v = bone_dirs[j, u, s]
                    else:
                        v = dpos[p, u, s] + world[b, p, u, 0] * bone_dirs[j, 0, s] + \
                            world[b, p, u, 1] * bone_dirs[j, 1, s] + \
                            world[b, p, u, 2] * bone_dirs[j, 2, s]
                    dpos[j, u, s] = v
                    dtrans[j, u, s] = v - (world[b, j, u, 0] * j_dirs[j, 0, s] +
                                           world[b, j, u, 1] * j_dirs[j, 1, s] +
                                           world[b, j, u, 2] * j_dirs[j, 2, s])
        for n in range(e_pair.shape[0]):
            k, w, p = e_k[n], e_w[n], e_pair[n]
            j = pair_joint[p]
            for u in range(3):
                for s in range(ns):
                    v = world[b, j, u, 0] * qs[p, 0, s] + world[b, j, u, 1] * qs[p, 1, s] + \
                        world[b, j, u, 2] * qs[p, 2, s] + c[p] * dtrans[j, u, s]
                    out[b, k, u, s] += w * v
        for k in range(nk):
            for j in range(nj):
                if jw[k, j] != 0.0:
                    for u in range(3):
                        for s in range(ns):
                            out[b, k, u, s] += jw[k, j] * dpos[j, u, s]
    return out
