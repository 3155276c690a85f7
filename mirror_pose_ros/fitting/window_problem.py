"""The shape window's least squares with its analytic Jacobian (:class:`WindowProblem`,
solved by :meth:`~.shape.ShapePolicy._window_problem`'s caller): the terms of
:mod:`.fast` over W frames that share one beta and plane.
"""

import math

import numpy as np

from mirror_pose_ros.fitting import views_kernel
from mirror_pose_ros.fitting.fast import EPS_Z, FLIP25, _skew3, cross3, reflected, reprojection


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
        # both views' detections and scales a frame, and the camera a frame: the compiled
        # rows' inputs (views_kernel.both_views, one row per frame)
        self.both_obs = np.ascontiguousarray(np.concatenate([real, mirror], 1), np.float64)
        self.both_scale = np.repeat(np.stack([scale_real, scale_mirror], 1), 25, axis=1)
        self.K_rows = np.ascontiguousarray(np.broadcast_to(K, (self.frames, 3, 3)), np.float64)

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
        if views_kernel.AVAILABLE:  # (compiled: each frame's 100 rows in one call)
            both, local = views_kernel.both_views(
                kp.reshape(wn, 25, 3),
                dkp.reshape(wn, 25, 3, -1) if jacobian else np.zeros((wn, 25, 3, 0)),
                np.ascontiguousarray(np.broadcast_to(plane, (wn, 4))), nb if jacobian else -1,
                FLIP25, self.both_obs, self.both_scale, float(w['data_sigma']), self.K_rows,
                EPS_Z)
            rows.append(both.reshape(-1))
        else:
            kpm, dkpm = reflected(kp, dkp, v, d, nb)
            kpm = kpm.reshape(wn, 25, 3)[:, FLIP25].reshape(-1, 3)
            if dkpm is not None:
                dkpm = dkpm.reshape(wn, 25, 3, -1)[:, FLIP25].reshape(wn * 25, 3, -1)
            r1, j1 = reprojection(kp, dkp, self.real.reshape(-1, 3), sr, w['data_sigma'],
                                  self.K)
            r2, j2 = reprojection(kpm, dkpm, self.mirror.reshape(-1, 3), sm, w['data_sigma'],
                                  self.K)
            rows.append(np.concatenate([r1.reshape(wn, 50), r2.reshape(wn, 50)], 1)
                        .reshape(-1))
            if jacobian:
                local = np.concatenate([j1.reshape(wn, 50, -1), j2.reshape(wn, 50, -1)], 1)
        if jacobian:  # frame-major rows: frame i's 100, shared columns and its own six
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

