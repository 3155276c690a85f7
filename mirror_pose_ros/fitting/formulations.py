"""The formulations: what is optimised, how both views' keypoints are predicted, which
data terms compare them with the observations, and what a fit reports.

* :class:`Single`: the real person alone (a single-view SMPLify-style baseline);
* :class:`Paper`: Fang et al. 2021, two bodies with a shared beta and theta' = S(theta),
  free R', T'; ``paper-nosym`` with neither mirror term, ``paper-nonormal`` + L_s,
  ``paper`` + L_s + L_n;
* :class:`Reflect` (ours): one body and an explicit mirror plane (n, d); the reflection
  is generated exactly, J' = (I - 2 n n^T) J + 2 d n.

A formulation is a stateless strategy over a :class:`~mirror_pose_ros.fitting.fitter.
MirrorFitter` (its model, camera, weights and stream state); the fitter holds one and never
branches on a method name.

State tensors (B rows: hypotheses or batched evaluations): ``betas`` (B, 10),
``global_orient`` (B, 3), ``body_pose`` (B, 69), ``transl`` (B, 3); Reflect adds ``plane``
(B, 4) = (n, d) with n.x = d; Paper adds ``mirror_orient`` (B, 3), ``mirror_transl`` (B, 3).
"""

import math

import numpy as np
import torch

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.body.model import flip_pose
from mirror_pose_ros.fitting import residuals as R
from mirror_pose_ros.fitting.init import TORSO
from mirror_pose_ros.geometry.camera import project
from mirror_pose_ros.geometry.mirror import reflect_body_params, reflect_points

FLIP25 = kpfmt.FLIP['body25']
FLIP24 = kpfmt.FLIP['smpl24']
TORSO_WEIGHT = torch.zeros(25, dtype=torch.float64)  # 1 on the torso keypoints
TORSO_WEIGHT[TORSO] = 1.0


def unit(v):
    """Unit vectors: v / |v| over the last dimension (|v| clamped at 1e-9)."""
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-9)


def _keypoint_data(f, kp, data, stage, res):
    """The real view's data term: reprojection, or (cold start, ``data3d`` stages) the
    triangulated 3D keypoints."""
    w = f.w
    real = data.real
    if stage.get('torso_only'):
        mask = TORSO_WEIGHT.to(real.dtype)[None, :, None]
        real = torch.cat([real[..., :2], real[..., 2:] * mask], -1)
    if stage.get('data3d'):
        diff = (kp - data.X3d) * torch.sqrt(w['kp3d'] * data.w3d)[..., None]
        res['kp3d'] = R.robust(diff, math.sqrt(w['kp3d']) * w['kp3d_sigma']).reshape(
            kp.shape[0], -1)
    else:
        res['data'] = R.reprojection(project(kp, f.K64), real, data.scale_real,
                                     w['data_sigma'])


class Single:
    """The real person alone."""

    name = 'single'
    family = 'single'      # the stage schedules of config/fitting.yaml it runs
    needs_mirror = False
    has_plane = False

    def data_terms(self, f, state, data, stage):
        """Data residuals {name: (B, M)} of a float64 state, and the bodies' joints."""
        out = f.model64(betas=state['betas'], body_pose=state['body_pose'],
                        global_orient=state['global_orient'], transl=state['transl'])
        res = {}
        _keypoint_data(f, out.keypoints, data, stage, res)
        return res

    def mirror_keypoints(self, f, state, kp):
        """Predicted keypoints (B, 25, 3) of the reflection in detector labels, or None."""
        return None

    def mirror_body(self, f, s, out):
        """The reflection's (orient, pose, transl), each (1, D), of a fitted state ``s``
        whose real body's model output is ``out``; None without a reflection."""
        return None

    def plane(self, f, s, out, joints_m):
        """The mirror plane (normal (3,), offset) of a fitted state; ``joints_m`` (1, 24, 3)
        the reflection's joints."""
        return None, None

    def cold_start(self, f, obs, data):
        """A start from this frame alone: (state, evaluations)."""
        return f._single_view_init(obs.real, data.real, data.scale_real)


class Paper(Single):
    """Two bodies, shared beta, theta' = S(theta), free R', T' (+ L_s, + L_n)."""

    family = 'paper'
    needs_mirror = True

    def __init__(self, name, symmetry, normal):
        self.name, self.symmetry, self.normal = name, symmetry, normal

    def _bodies(self, f, state):
        betas, pose = state['betas'], state['body_pose']
        b = betas.shape[0]
        out = f.model64(betas=torch.cat([betas, betas]),
                        body_pose=torch.cat([pose, flip_pose(pose)]),
                        global_orient=torch.cat([state['global_orient'],
                                                 state['mirror_orient']]),
                        transl=torch.cat([state['transl'], state['mirror_transl']]))
        return out, b

    def data_terms(self, f, state, data, stage):
        """Data residuals {name: (B, M)} of a float64 state."""
        out, b = self._bodies(f, state)  # one forward for both bodies
        kp, kp_m = out.keypoints[:b], out.keypoints[b:]
        joints, joints_m = out.joints[:b], out.joints[b:]
        res = {}
        _keypoint_data(f, kp, data, stage, res)
        if not stage.get('torso_only'):
            w = f.w
            res['data_m'] = R.reprojection(project(kp_m, f.K64), data.mirror,
                                           data.scale_mirror, w['data_sigma'])
            counterpart = joints_m[:, FLIP24]
            if self.symmetry:
                res['L_s'] = R.mirror_symmetry(joints, counterpart, w['mirror_symmetry'])
            if self.normal and f.normal_prior is not None:
                res['L_n'] = R.mirror_normal(torch.as_tensor(f.normal_prior), joints,
                                             counterpart, w['mirror_normal'])
        return res

    def mirror_keypoints(self, f, state, kp):
        """The reflection's keypoints (B, 25, 3), as a detector labels a reflection."""
        return f.model(betas=state['betas'], body_pose=flip_pose(state['body_pose']),
                       global_orient=state['mirror_orient'],
                       transl=state['mirror_transl']).keypoints

    def mirror_body(self, f, s, out):
        """The reflection's (orient, pose, transl): its own root, the mirrored pose."""
        return s['mirror_orient'], flip_pose(s['body_pose']), s['mirror_transl']

    def plane(self, f, s, out, joints_m):
        # The plane the two bodies imply: the mean joint-to-counterpart direction, through
        # the mean midpoint.
        """The plane the two fitted bodies imply (normal (3,), offset)."""
        seg = joints_m[0, FLIP24] - out.joints[0]
        normal_t = unit(unit(seg).mean(0))
        if normal_t[2] > 0:
            normal_t = -normal_t
        mid = 0.5 * (joints_m[0, FLIP24] + out.joints[0])
        return normal_t.numpy().astype(np.float64), float((mid @ normal_t).mean())

    def cold_start(self, f, obs, data):
        """The mirror triangulation of reflect (default), or each body from its own view."""
        if f.config.get('paper_init') == 'triangulation':
            # The same starting point as reflect (there is no CNN to start from), then the
            # published objective: the formulations differ in their objective only.
            state = f._reflect_init(obs, data, REFLECT)
            n, d = unit(state['plane'][:, :3]), state['plane'][:, 3]
            with torch.no_grad():
                root = f.model(betas=state['betas']).rest_root
                orient, _, transl = reflect_body_params(state['global_orient'],
                                                        state['body_pose'], state['transl'],
                                                        root, n[0], d[0])
            del state['plane']
            state['mirror_orient'], state['mirror_transl'] = orient.float(), transl.float()
            return state, 0
        state, iters = f._single_view_init(obs.real, data.real, data.scale_real)
        mstate, miters = f._single_view_init(obs.mirror, data.mirror, data.scale_mirror)
        state['mirror_orient'] = mstate['global_orient']
        state['mirror_transl'] = mstate['transl']
        return state, iters + miters


class Reflect(Single):
    """One body and an explicit mirror plane; the reflection generated exactly."""

    name = family = 'reflect'
    needs_mirror = True
    has_plane = True

    def data_terms(self, f, state, data, stage):
        """Data residuals {name: (B, M)}: both views, the plane's norm, the normal prior
        and the stream's plane."""
        out = f.model64(betas=state['betas'], body_pose=state['body_pose'],
                        global_orient=state['global_orient'], transl=state['transl'])
        kp = out.keypoints
        res = {}
        _keypoint_data(f, kp, data, stage, res)
        if stage.get('data3d'):
            return res
        w = f.w
        plane = state['plane']
        n, d = unit(plane[:, :3]), plane[:, 3]
        kp_m = reflect_points(kp, n, d)[:, FLIP25]
        res['data_m'] = R.reprojection(project(kp_m, f.K64), data.mirror, data.scale_mirror,
                                       w['data_sigma'])
        res['plane_norm'] = 100.0 * (plane[:, :3].norm(dim=-1, keepdim=True) - 1.0)
        if f.normal_prior is not None:
            res['normal'] = R.normal_prior(n, torch.as_tensor(f.normal_prior),
                                           w['normal_prior'])
        if f.seq_plane is not None:
            res['plane_seq'] = math.sqrt(f._seq_weight()) * (plane - f.seq_plane.double())
        return res

    def mirror_keypoints(self, f, state, kp):
        """The real keypoints kp (B, 25, 3) reflected through the state's plane, in
        detector labels."""
        n, d = unit(state['plane'][:, :3]), state['plane'][:, 3]
        return reflect_points(kp, n, d)[:, FLIP25]

    def mirror_body(self, f, s, out):
        """The body reflected through the plane (exactly)."""
        n, d = unit(s['plane'][:, :3]), s['plane'][:, 3]
        return reflect_body_params(s['global_orient'], s['body_pose'], s['transl'],
                                   out.rest_root, n[0], d[0])

    def plane(self, f, s, out, joints_m):
        """The state's plane (normal (3,), offset)."""
        n, d = unit(s['plane'][:, :3]), s['plane'][:, 3]
        return n[0].numpy().astype(np.float64), float(d[0])

    def cold_start(self, f, obs, data):
        """Triangulation through the mirror, root hypotheses, inverse kinematics."""
        return f._reflect_init(obs, data, self), 0


def prior_terms(f, state, prev, init_pose=None):
    """The priors every formulation shares {name: (B, M)}: joint limits, the pose prior
    (towards the neutral pose, or the paper's L_p towards ``init_pose``), beta (towards
    the stream's running mean once there is one), a known stature, and temporal
    smoothness against ``prev`` (the previous frame's state) when given."""
    w = f.w
    betas, pose = state['betas'], state['body_pose']
    res = {'limits': R.joint_limits(pose, f.lo64, f.hi64, w['joint_limits'])}
    if init_pose is not None:
        res['L_p'] = R.l2(pose, init_pose.double(), w['paper_pose_l2'])
    else:
        res['pose'] = R.l2(pose, f.neutral.double(), w['pose_l2'])
    if f.seq_betas is not None:
        res['betas_seq'] = math.sqrt(f._seq_weight()) * (betas - f.seq_betas.double())
        res['betas'] = math.sqrt(w['betas'] / max(f.seq_count, 1)) * betas
    else:
        res['betas'] = math.sqrt(w['betas']) * betas
    if f.height is not None:
        res['height'] = math.sqrt(w['height']) * (f.stature(betas) - f.height)[:, None]
    if prev is not None:
        res['smooth_pose'] = R.l2(pose, prev['body_pose'].double(), w['smooth_pose'])
        if 'pose_weight' in prev:  # (a smoother's per-component multipliers, smoother.py)
            res['smooth_pose'] = res['smooth_pose'] * prev['pose_weight'].double().sqrt()
        res['smooth_transl'] = R.l2(state['transl'], prev['transl'].double(),
                                    w['smooth_transl'])
    return res


SINGLE, REFLECT = Single(), Reflect()
FORMULATIONS = {f.name: f for f in (
    SINGLE, Paper('paper-nosym', False, False), Paper('paper-nonormal', True, False),
    Paper('paper', True, True), REFLECT)}
METHODS = tuple(FORMULATIONS)
