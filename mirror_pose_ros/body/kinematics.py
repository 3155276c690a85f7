"""Keypoint-only skinning and its analytic Jacobian, in numpy float64 (no autograd).

The hot path of the fitter: a warm frame is a few Gauss-Newton steps on ~80 unknowns, and
what used to cost was the overhead around the arithmetic (a batched torch forward of P + 1
points for each forward-difference Jacobian). Here one call gives the keypoints and their
derivatives with respect to the 72 pose components, the translation and the shape.

The derivation (same keypoints as :meth:`BodyModel._fast_keypoints`): keypoint k is
sum_p g_kp (G_j(p) q_p + c_p t_j(p)) + transl (+ joint terms), with G_j, t_j the world
rotation and translation of joint j. Rotating joint i by d(theta_i) moves every point of
its subtree about the joint's world position p_i with angular velocity
omega_ia = G_parent(i) J_l(theta_i) e_a (J_l the left Jacobian of SO(3)), so

    d kp_k / d theta_ia = omega_ia x (S_ki - C_ki p_i),

with S_ki = sum over the subtree's pairs of g_kp posed_p and C_ki their weights: two
constant matrices (K*24, P) and one cross product for all 72 columns. Shape enters
linearly through the rest joints and the pair points; its columns are propagated down the
tree with the same rotations. Pose correctives (SMPL's posedirs), when the model has them,
are in the keypoints but not in the Jacobian (a Gauss-Newton approximation: the steps stay
descent directions, the minimum is the same). The embedded model has none.

Shapes: B batch rows; K keypoints; S shape coefficients; pose (B, 72) = global orient and
the 23 body joints' axis-angle.
"""

import numpy as np

from mirror_pose_ros.body import kinematics_kernel as kernel
from mirror_pose_ros.body.lbs import kinematic_levels


# [r]x as a gather of r's components with signs: row-major (3, 3) entries
_SKEW_INDEX = np.array([0, 2, 1, 2, 0, 0, 1, 0, 0])
_SKEW_SIGN = np.array([0.0, -1.0, 1.0, 1.0, 0.0, -1.0, -1.0, 1.0, 0.0])
EYE3 = np.eye(3)  # (read-only; shared with fitting/fast.py)
EYE3.setflags(write=False)


def rodrigues(r, jacobian=False):
    """Rotation matrices (and left Jacobians of SO(3)) of axis-angle vectors.

    R = I + a [r]x + b [r]x^2 and J_l = I + b [r]x + c [r]x^2 with a = sin t / t,
    b = (1 - cos t) / t^2, c = (t - sin t) / t^3, t = |r| (Taylor series near 0, only
    where a joint is that near 0: the common case takes no np.where); [r]x built by one
    gather, [r]x^2 as r r^T - t^2 I (one broadcast product: a third of a batched 3 x 3
    matmul's time).

    Args:
        r: (..., 3) radians.
    Returns:
        R (..., 3, 3); with ``jacobian`` also J_l (..., 3, 3), dR/dr_a = [J_l e_a]x R.
    """
    sq = np.einsum('...i,...i->...', r, r)
    if sq.size and sq.min() >= 1e-6:
        t = np.sqrt(sq)
        sin = np.sin(t)
        a = (sin / t)[..., None, None]
        b = ((1.0 - np.cos(t)) / sq)[..., None, None]
        c = ((t - sin) / (sq * t))[..., None, None] if jacobian else None
    else:
        small = sq < 1e-6
        t = np.sqrt(np.where(small, 1.0, sq))
        sin, cos = np.sin(t), np.cos(t)
        a = np.where(small, 1.0 - sq / 6.0, sin / t)[..., None, None]
        b = np.where(small, 0.5 - sq / 24.0, (1.0 - cos) / (t * t))[..., None, None]
        c = np.where(small, 1.0 / 6.0 - sq / 120.0,
                     (t - sin) / (t * t * t))[..., None, None] if jacobian else None
    k = skew(r)
    k2 = r[..., :, None] * r[..., None, :] - sq[..., None, None] * EYE3
    rot = EYE3 + a * k + b * k2
    if not jacobian:
        return rot
    return rot, EYE3 + b * k + c * k2


def skew(v):
    """[v]x (..., 3, 3) of (..., 3): one gather."""
    return (v[..., _SKEW_INDEX] * _SKEW_SIGN).reshape(v.shape[:-1] + (3, 3))


class KeypointKinematics:
    """The keypoint path of a :class:`~mirror_pose_ros.body.model.BodyModel` as numpy
    arrays, with analytic Jacobians.

    Args:
        model: the body model (any dtype; copied to float64 once).
        fmt: keypoint format ('body25' or 'coco17').
    """

    def __init__(self, model, fmt='body25'):
        def g(name):
            return getattr(model, f'kp_{fmt}_{name}').detach().double().numpy()
        self.parents = [int(p) for p in model._parents]
        self.levels = kinematic_levels(self.parents)
        n_j = len(self.parents)
        self.j_template = model.J_template.detach().double().numpy()        # (24, 3)
        self.j_dirs = model.J_dirs.detach().double().numpy()                # (24, 3, S)
        self.pair_joint = g('pair_joint').astype(np.int64)                  # (P,)
        self.q0, self.qs, self.c = g('pair_q0'), g('pair_qs'), g('pair_c')  # (P,3) (P,3,S)
        self.gather, self.vw_sum, self.jw = g('pair_gather'), g('vw_sum'), g('jw')
        self.qp = g('pair_qp') if model.posedirs is not None else None     # (P*3, 207)
        self.has_joint_terms = bool(np.any(self.jw))
        # subtree[i, j]: joint j is joint i or below it.
        sub = np.eye(n_j, dtype=bool)
        for j in range(n_j):
            i = self.parents[j]
            while i >= 0:
                sub[i, j] = True
                i = self.parents[i]
        k = self.gather.shape[0]
        mp = self.gather[:, None, :] * sub[None, :, self.pair_joint]        # (K, 24, P)
        self.m_pairs = mp.reshape(k * n_j, -1)
        # its nonzeros (under 1% of it: a keypoint's few pairs, below few joints), summed
        # row by row (np.add.reduceat): the whole tree's S in ~60% of the dense matmul's time
        rows, cols = np.nonzero(self.m_pairs)
        self._nz_cols, self._nz_vals = cols, self.m_pairs[rows, cols][:, None]
        self._nz_rows, self._nz_starts = np.unique(rows, return_index=True)
        # ... which are the (keypoint, joint) rows with a nonzero Jacobian block
        # (weight_below is zero elsewhere too): (R,) keypoint and joint of each
        self._nz_k, self._nz_i = self._nz_rows // n_j, self._nz_rows % n_j
        self.root_rows = np.arange(k) * n_j                                 # (k, i = 0)
        mj = self.jw[:, None, :] * sub[None]                                # (K, 24, 24)
        self.m_joints = mj.reshape(k * n_j, n_j)
        self.weight_below = (mp @ self.c + mj.sum(-1))                      # (K, 24)
        self.transl_weight = self.vw_sum + self.jw.sum(1)                   # (K,)
        self.num_betas = self.j_dirs.shape[2]
        self.num_keypoints = k
        self.parent_index = np.array([max(p, 0) for p in self.parents])
        # d(bone j) / d beta (24, 3, S), the root's bone its rest position; ancestors[j, a]:
        # joint a is joint j or above it (the transpose of subtree)
        self.bone_dirs = self.j_dirs - self.j_dirs[self.parent_index]
        self.bone_dirs[0] = self.j_dirs[0]
        self.ancestors = sub.T.astype(np.float64)
        # level plan in breadth-first order (each depth a contiguous range, so a level
        # reads and writes slices; only its parents are gathered): (start, stop, the
        # parents' breadth-first indices) per depth below the root; ``bfs`` joint order,
        # ``bfs_inverse`` back
        self.bfs = np.concatenate([np.array(lvl, dtype=np.int64) for lvl in self.levels])
        self.bfs_inverse = np.argsort(self.bfs)
        bounds = np.cumsum([0] + [len(lvl) for lvl in self.levels])
        self.plan = [(int(bounds[d]), int(bounds[d + 1]),
                      self.bfs_inverse[[self.parents[j] for j in self.levels[d]]])
                     for d in range(1, len(self.levels))]
        # the compiled loops' constants (kinematics_kernel; None: the numpy path)
        self.compiled = self._kernel_constants() if kernel.AVAILABLE else None

    def _kernel_constants(self):
        """What :mod:`.kinematics_kernel` reads: the gather's nonzeros as (pair, keypoint,
        weight) entries, and the (k, i) rows of the pose Jacobian with their pair and
        joint entries (the rows where either is nonzero). None (the numpy path) for a tree
        whose joints do not come after their parents: the loops compose it in index
        order."""
        if any(p >= j for j, p in enumerate(self.parents)):
            return None
        k_idx, p_idx = np.nonzero(self.gather)
        order = np.argsort(p_idx, kind='stable')
        k_idx, p_idx = k_idx[order], p_idx[order]
        n_j = len(self.parents)
        pair_rows = np.abs(self.m_pairs).sum(1) > 0
        joint_rows = np.abs(self.m_joints).sum(1) > 0
        rows = np.flatnonzero(pair_rows | joint_rows)
        pair_start, pair_idx, pair_val = [0], [], []
        joint_start, joint_idx, joint_val = [0], [], []
        for r in rows:
            cols = np.flatnonzero(self.m_pairs[r])
            pair_idx += list(cols)
            pair_val += list(self.m_pairs[r, cols])
            pair_start.append(len(pair_idx))
            cols = np.flatnonzero(self.m_joints[r])
            joint_idx += list(cols)
            joint_val += list(self.m_joints[r, cols])
            joint_start.append(len(joint_idx))
        i64 = np.int64
        return {
            'parents': np.array(self.parents, dtype=i64),
            'e_pair': p_idx.astype(i64), 'e_k': k_idx.astype(i64),
            'e_w': self.gather[k_idx, p_idx].astype(np.float64),
            'row_k': (rows // n_j).astype(i64), 'row_i': (rows % n_j).astype(i64),
            'row_w': self.weight_below.reshape(-1)[rows].astype(np.float64),
            'pair_start': np.array(pair_start, dtype=i64),
            'pair_idx': np.array(pair_idx, dtype=i64),
            'pair_val': np.array(pair_val, dtype=np.float64),
            'joint_start': np.array(joint_start, dtype=i64),
            'joint_idx': np.array(joint_idx, dtype=i64),
            'joint_val': np.array(joint_val, dtype=np.float64),
            'qp': np.ascontiguousarray(self.qp) if self.qp is not None else np.zeros((0, 0)),
        }

    def forward(self, betas, pose, transl, jacobian=False, shape_jacobian=False):
        """Keypoints (and their Jacobians) of shaped, posed bodies.

        Args:
            betas: (B, S); pose: (B, 72); transl: (B, 3).
            jacobian: also d kp / d pose (B, K, 3, 72); ``'root'``: of the root rotation
                only (B, K, 3, 3).
            shape_jacobian: also d kp / d betas (B, K, 3, S).
        Returns:
            dict: keypoints (B, K, 3), joints (B, 24, 3), and with the flags d_pose,
            d_betas. d kp / d transl is ``transl_weight`` (K,) times the identity.
        """
        b = pose.shape[0]
        n_j = len(self.parents)
        rest, offsets, q_rest = self._shaped(betas)
        if self.compiled is not None:
            kc = self.compiled
            kp, joints, world, pos, posed, jl = kernel.forward(
                np.ascontiguousarray(pose, dtype=np.float64),
                np.ascontiguousarray(transl, dtype=np.float64), offsets, q_rest,
                kc['parents'], self.pair_joint, self.c, kc['e_pair'], kc['e_k'], kc['e_w'],
                self.vw_sum, self.jw, kc['qp'])
            out = {'keypoints': kp, 'joints': joints,
                   'cache': (world, pos, posed, jl, rest, betas)}
            self.add_jacobians(out, jacobian, shape_jacobian)
            return out
        r = pose.reshape(b, n_j, 3)
        rot, jl = rodrigues(r, True)
        # local transforms [R_j | J_j - J_parent] as 4 x 4, composed one tree level at a
        # time: one gather and one matmul per level (breadth-first order)
        local = np.zeros((b, n_j, 4, 4))
        local[..., :3, :3] = rot
        local[..., :3, 3] = offsets
        local[..., 3, 3] = 1.0
        local = local[:, self.bfs]
        tf = local.copy()
        for start, stop, par in self.plan:
            tf[:, start:stop] = tf[:, par] @ local[:, start:stop]
        tf = tf[:, self.bfs_inverse]
        world, pos = tf[..., :3, :3], tf[..., :3, 3]
        if self.qp is not None:
            feature = (rot[:, 1:] - EYE3).reshape(b, -1)
            q_rest = q_rest + (feature @ self.qp.T).reshape(b, -1, 3)
        # G_j q_p + c_p t_j with t_j = p_j - G_j J_j: G_j (q_p - c_p J_j) + c_p p_j
        posed = (world[:, self.pair_joint] @ q_rest[..., None])[..., 0] + \
            self.c[:, None] * pos[:, self.pair_joint]
        kp = self.gather @ posed + self.vw_sum[:, None] * transl[:, None]
        if self.has_joint_terms:
            kp = kp + self.jw @ (pos + transl[:, None])
        out = {'keypoints': kp, 'joints': pos + transl[:, None],
               'cache': (world, pos, posed, jl, rest, betas)}
        self.add_jacobians(out, jacobian, shape_jacobian)
        return out

    def add_jacobians(self, out, jacobian=True, shape_jacobian=False):
        """Add d_pose (``jacobian``: True or 'root') and d_betas to a :meth:`forward`
        output, from its cached intermediates (no second forward)."""
        world, pos, posed, jl, rest, betas = out['cache']
        b, n_j = pos.shape[:2]
        if self.compiled is not None:
            kc = self.compiled
            if jacobian:
                out['d_pose'] = kernel.pose_jacobian(
                    world, pos, posed, jl, kc['parents'], 1 if jacobian == 'root' else n_j,
                    self.num_keypoints, kc['row_k'], kc['row_i'], kc['row_w'],
                    kc['pair_start'], kc['pair_idx'], kc['pair_val'], kc['joint_start'],
                    kc['joint_idx'], kc['joint_val'])
            if shape_jacobian:
                out['d_betas'] = kernel.shape_jacobian(
                    world, kc['parents'], self.bone_dirs, self.j_dirs, self.pair_joint,
                    self.c, self.qs, kc['e_pair'], kc['e_k'], kc['e_w'], self.jw)
            return
        if jacobian:
            joints_used = 1 if jacobian == 'root' else n_j
            parent_rot = world[:, self.parent_index[:joints_used]]             # G_parent(i)
            parent_rot[:, 0] = EYE3
            omega = parent_rot @ jl[:, :joints_used]  # (B, J, 3, a): G_parent J_l e_a
            k = self.num_keypoints
            if joints_used == 1:
                s = self.m_pairs[self.root_rows] @ posed
                if self.has_joint_terms:
                    s = s + self.m_joints[self.root_rows] @ pos
                d = s.reshape(b, k, 1, 3) - \
                    self.weight_below[None, :, :1, None] * pos[:, None, :1]
                # omega_ia x d_ki for every (k, i, a), component by component
                ox, oy, oz = (omega[:, None, :, c, :] for c in range(3))      # (B,1,1,a)
                dx, dy, dz = (d[..., c, None] for c in range(3))              # (B,K,1,1)
                cr = np.stack([oy * dz - oz * dy, oz * dx - ox * dz, ox * dy - oy * dx], 2)
            elif self.has_joint_terms:
                s = self.m_pairs @ posed + self.m_joints @ pos
                d = s.reshape(b, k, n_j, 3) - self.weight_below[None, :, :, None] * pos[:, None]
                # -[d_ki]x omega_i: every (k, i) block in one batched matmul
                cr = np.matmul((d[..., _SKEW_INDEX] * -_SKEW_SIGN).reshape(b, k, n_j, 3, 3),
                               omega[:, None]).transpose(0, 1, 3, 2, 4)
            else:
                # only the R (k, i) rows whose subtree holds some of k's pairs are nonzero
                # (~140 of 600): d there from the nonzeros of m_pairs, and each block
                # omega_ia x d_ki = -[d_ki]x omega_i in one batched matmul, put in place
                ki, kk = self._nz_i, self._nz_k
                d = np.add.reduceat(self._nz_vals * posed[:, self._nz_cols], self._nz_starts,
                                    axis=1) - \
                    self.weight_below[kk, ki][:, None] * pos[:, ki]               # (B, R, 3)
                blocks = np.matmul((d[..., _SKEW_INDEX] * -_SKEW_SIGN).reshape(
                    b, len(ki), 3, 3), omega[:, ki])                              # (B,R,3,a)
                cr = np.zeros((b, k, 3, n_j, 3))
                cr[:, kk, :, ki] = blocks.transpose(1, 0, 2, 3)
            out['d_pose'] = cr.reshape(b, k, 3, joints_used * 3)              # (B,K,3,72)
        if shape_jacobian:
            out['d_betas'] = self._shape_jacobian(world, rest, betas)

    def _shaped(self, betas):
        """Rest joints (B, 24, 3), their offsets from their parents (B, 24, 3) and the
        pair points relative to their joints q_p - c_p J_j (B, P, 3) of ``betas`` (B, S):
        the shape-only part of :meth:`forward`, kept for the last 8 betas seen (a warm
        frame changes the pose, not the shape; a scene's bodies share one model and take
        turns, each with its own beta)."""
        key = (betas.shape, betas.tobytes())
        cache = self.__dict__.setdefault('_shape_cache', {})
        value = cache.get(key)
        if value is not None:
            return value
        rest = self.j_template + np.einsum('jcs,bs->bjc', self.j_dirs, betas)
        offsets = rest - rest[:, self.parent_index]
        offsets[:, 0] = rest[:, 0]
        q = self.q0 + np.einsum('pcs,bs->bpc', self.qs, betas)
        value = (rest, offsets, q - self.c[:, None] * rest[:, self.pair_joint])
        if len(cache) >= 8:
            del cache[next(iter(cache))]  # (the oldest)
        cache[key] = value
        return value

    def _shape_jacobian(self, world, rest, betas):
        """D kp / d betas (B, K, 3, S): the rest joints and pair points are linear in beta;
        their derivatives are carried through the posed tree (pose correctives left out)."""
        b, n_j = world.shape[:2]
        jd = self.j_dirs                                                      # (24, 3, S)
        s = self.num_betas
        # joint j's position moves with sum over its ancestors a (and itself) of
        # G_parent(a) (J_a - J_parent(a))': every term in one matmul, summed by the
        # ancestor matrix in another (not one tree level at a time)
        parent_rot = world[:, self.parent_index].copy()
        parent_rot[:, 0] = EYE3
        terms = parent_rot @ self.bone_dirs                                   # (B, 24, 3, S)
        dpos = (self.ancestors @ terms.reshape(b, n_j, 3 * s)).reshape(b, n_j, 3, s)
        dtrans = dpos - world @ jd                                            # (B, 24, 3, S)
        wj = world[:, self.pair_joint]                                        # (B, P, 3, 3)
        dposed = wj @ self.qs + self.c[:, None, None] * dtrans[:, self.pair_joint]
        # (K, P) @ (B, P, 3 S): one matmul, not an einsum (36 -> 6 us here)
        k, s = self.gather.shape[0], self.num_betas
        out = (self.gather @ dposed.reshape(b, -1, 3 * s)).reshape(b, k, 3, s)
        if self.has_joint_terms:
            out = out + (self.jw @ dpos.reshape(b, -1, 3 * s)).reshape(b, k, 3, s)
        return out
