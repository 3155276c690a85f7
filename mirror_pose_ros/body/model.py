"""SMPL-format body model as a torch module.

Model data live in buffers; ``forward()`` takes the SMPL parameters and returns
a :class:`BodyOutput`. Two paths give the same numbers:

* the keypoint path (default) skins only the few vertices the keypoint
  regressor reads (LBS is linear per vertex), for fitting;
* ``return_vertices=True`` skins the full mesh, for output and rendering.

Convention: metres, model frame +Y up, +Z forward, +X the subject's left;
axis-angle radians; ``transl`` is added after posing (as in SMPL).
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch
from torch import nn

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.body.lbs import (batch_rigid_transform, batch_rodrigues, blend_shapes,
                                      kinematic_levels, pose_feature, skin_points)

NUM_JOINTS = 24
NUM_BODY_POSE = 69


@dataclass
class BodyOutput:
    """Output of :meth:`BodyModel.forward`.

    joints: (B, 24, 3) posed SMPL joints; keypoints: (B, K, 3) in the requested
    format; vertices: (B, V, 3) or None; rest_root: (B, 3) pelvis joint of the
    shaped rest body (SMPL rotates the body about it).
    """

    joints: torch.Tensor
    keypoints: torch.Tensor
    vertices: Optional[torch.Tensor]
    rest_root: torch.Tensor


@dataclass
class KeypointRegressor:
    """Keypoints as joint and vertex combinations: kp = Wj @ joints + Wv @ vertices[ids].

    joint_weights: (K, 24); vertex_ids: (M,); vertex_weights: (K, M).
    """

    joint_weights: np.ndarray
    vertex_ids: np.ndarray
    vertex_weights: np.ndarray


def _check_param(name, value, batch, width, ref):
    if value is None:
        return ref.new_zeros(batch, width)
    if value.ndim != 2 or value.shape[1] != width:
        raise ValueError(f'{name} must be (B, {width}), got {tuple(value.shape)}')
    return value


class BodyModel(nn.Module):
    """SMPL-format body model (24 joints, axis-angle pose, linear shape space).

    Args:
        data: SMPL-layout arrays: v_template (V, 3), shapedirs (V, 3, S),
            posedirs (V, 3, 207) or None (zero pose correctives), J_regressor (24, V),
            weights (V, 24), kintree_table (2, 24), f (F, 3).
        regressors: keypoint format name -> :class:`KeypointRegressor`.
        name: model name; source: where it was loaded from.
        num_betas: shape coefficients used (the first ``num_betas`` directions).
    """

    def __init__(self, data, regressors, name='smpl', source='', num_betas=10,
                 dtype=torch.float32):
        super().__init__()
        self.name = name
        self.source = source
        v_template = torch.as_tensor(np.asarray(data['v_template']), dtype=dtype)
        shapedirs = np.asarray(data['shapedirs'])[:, :, :num_betas]
        self.num_betas = shapedirs.shape[2]
        parents = np.asarray(data['kintree_table'])[0].astype(np.int64).copy()
        parents[0] = -1
        if v_template.ndim != 2 or v_template.shape[1] != 3:
            raise ValueError(f'v_template must be (V, 3), got {tuple(v_template.shape)}')
        if parents.shape != (NUM_JOINTS,):
            raise ValueError(f'kintree_table must describe 24 joints, got {parents.shape}')
        self.register_buffer('v_template', v_template)
        self.register_buffer('shapedirs', torch.as_tensor(shapedirs, dtype=dtype))
        j_reg = torch.as_tensor(np.asarray(data['J_regressor']), dtype=dtype)
        self.register_buffer('J_regressor', j_reg)
        weights = torch.as_tensor(np.asarray(data['weights']), dtype=dtype)
        self.register_buffer('lbs_weights', weights)
        self.register_buffer('faces', torch.as_tensor(np.asarray(data['f']).astype(np.int64)))
        self.register_buffer('parents', torch.as_tensor(parents))
        self._parents = parents.tolist()
        self._levels = kinematic_levels(self._parents)
        posedirs = data.get('posedirs')
        if posedirs is not None and np.any(np.asarray(posedirs)):
            pd = np.asarray(posedirs).reshape(-1, np.asarray(posedirs).shape[-1])  # (V*3, 207)
            self.register_buffer('posedirs', torch.as_tensor(pd, dtype=dtype))
        else:
            self.posedirs = None  # zero pose correctives: skipped
        # Joints are linear in betas: J = J_template + J_dirs @ betas, no mesh needed.
        self.register_buffer('J_template', j_reg @ v_template)  # (24, 3)
        self.register_buffer('J_dirs', torch.einsum('jv,vcl->jcl', j_reg, self.shapedirs))
        self.keypoint_formats = {}
        for fmt, reg in regressors.items():
            self._add_regressor(fmt, reg, dtype)

    def _add_regressor(self, fmt, reg, dtype):
        ids = torch.as_tensor(np.asarray(reg.vertex_ids, dtype=np.int64))
        self.register_buffer(f'kp_{fmt}_ids', ids)
        self.register_buffer(f'kp_{fmt}_vw', torch.as_tensor(reg.vertex_weights, dtype=dtype))
        self.register_buffer(f'kp_{fmt}_jw', torch.as_tensor(reg.joint_weights, dtype=dtype))
        if self.posedirs is not None:
            rows = (ids[:, None] * 3 + torch.arange(3)).reshape(-1)
            self.register_buffer(f'kp_{fmt}_posedirs', self.posedirs[rows])
        self._add_keypoint_pairs(fmt, ids, dtype)
        self.keypoint_formats[fmt] = len(kpfmt.FORMATS[fmt])

    def _add_keypoint_pairs(self, fmt, ids, dtype):
        """Keypoints without skinning their vertices (:meth:`_fast_keypoints`).

        A keypoint is sum_m vw[k, m] sum_j W[m, j] (R_j v_m + t_j), and v_m is linear in
        betas (and the pose feature), so the sums over the M regressor vertices are taken
        once here: per (keypoint k, joint j) pair with any weight, a rest point
        q_kj = q0 + Qs betas (+ Qp feature) and a weight c_kj, and
        keypoint_k = sum_j R_j q_kj + c_kj t_j (+ the joint terms). The same numbers as
        skinning the M vertices, for a fraction of the work (25 x few pairs, not M x 24).
        """
        f64 = torch.float64
        vw = getattr(self, f'kp_{fmt}_vw').to(f64)                      # (K, M)
        w = self.lbs_weights[ids].to(f64)                               # (M, J)
        used = (vw.abs() @ w.abs()) > 0                                 # (K, J)
        k_idx, j_idx = used.nonzero(as_tuple=True)                      # (P,)
        a = vw[k_idx] * w[:, j_idx].T                                   # (P, M)
        q0 = a @ self.v_template[ids].to(f64)                           # (P, 3)
        qs = torch.einsum('pm,mcs->pcs', a, self.shapedirs[ids].to(f64))  # (P, 3, S)
        gather = torch.zeros(len(vw), len(k_idx), dtype=f64)
        gather[k_idx, torch.arange(len(k_idx))] = 1.0
        self.register_buffer(f'kp_{fmt}_pair_joint', j_idx.clone())
        self.register_buffer(f'kp_{fmt}_pair_q0', q0.to(dtype))
        self.register_buffer(f'kp_{fmt}_pair_qs', qs.to(dtype))
        self.register_buffer(f'kp_{fmt}_pair_c', a.sum(1).to(dtype))
        self.register_buffer(f'kp_{fmt}_pair_gather', gather.to(dtype))  # (K, P)
        self.register_buffer(f'kp_{fmt}_vw_sum', vw.sum(1).to(dtype))   # (K,)
        if self.posedirs is not None:
            pd = getattr(self, f'kp_{fmt}_posedirs').to(f64).reshape(len(ids), 3, -1)
            qp = torch.einsum('pm,mcf->pcf', a, pd)                     # (P, 3, 207)
            self.register_buffer(f'kp_{fmt}_pair_qp', qp.reshape(-1, qp.shape[-1]).to(dtype))

    def _fast_keypoints(self, fmt, betas, feature, transforms, joints, transl):
        """Keypoints (B, K, 3) from the precomputed pairs (:meth:`_add_keypoint_pairs`)."""
        g = lambda name: getattr(self, f'kp_{fmt}_{name}')  # noqa: E731
        b = betas.shape[0]
        q = g('pair_q0') + torch.einsum('pcs,bs->bpc', g('pair_qs'), betas)  # (B, P, 3)
        if feature is not None:
            q = q + (feature @ g('pair_qp').T).view(b, -1, 3)
        tr = transforms[:, g('pair_joint')]                               # (B, P, 3, 4)
        posed = (tr[..., :3] @ q[..., None])[..., 0] + g('pair_c')[:, None] * tr[..., 3]
        return (g('pair_gather') @ posed + g('vw_sum')[:, None] * transl[:, None]
                + torch.einsum('kj,bjc->bkc', g('jw'), joints))

    def double_precision(self):
        """A float64 copy of this model (cached), for fitting with finite differences."""
        cached = self.__dict__.get('_double')
        if cached is None:
            import copy
            cached = copy.deepcopy(self).double()
            cached.__dict__['_double'] = cached
            self.__dict__['_double'] = cached
        return cached

    @property
    def num_vertices(self):
        """Vertices of the mesh."""
        return self.v_template.shape[0]

    def shaped_joints(self, betas):
        """Rest joints of shaped bodies. betas: (B, S) -> (B, 24, 3)."""
        return self.J_template + torch.einsum('jcl,bl->bjc', self.J_dirs, betas)

    def forward(self, betas=None, body_pose=None, global_orient=None, transl=None,
                keypoint_format='body25', return_vertices=False):
        """Pose shaped bodies.

        Args:
            betas: (B, S) or None (zeros); body_pose: (B, 69) axis-angle of joints 1..23;
            global_orient: (B, 3); transl: (B, 3) metres.
            keypoint_format: 'body25', 'coco17' or 'smpl24'.
            return_vertices: also skin the full mesh.
        Returns:
            :class:`BodyOutput`.
        """
        given = [t for t in (betas, body_pose, global_orient, transl) if t is not None]
        batch = given[0].shape[0] if given else 1
        ref = self.v_template
        betas = _check_param('betas', betas, batch, self.num_betas, ref)
        body_pose = _check_param('body_pose', body_pose, batch, NUM_BODY_POSE, ref)
        global_orient = _check_param('global_orient', global_orient, batch, 3, ref)
        transl = _check_param('transl', transl, batch, 3, ref)
        if keypoint_format != 'smpl24' and keypoint_format not in self.keypoint_formats:
            raise ValueError(f'unknown keypoint format {keypoint_format!r}; this model has '
                             f'{sorted(self.keypoint_formats) + ["smpl24"]}')

        full_pose = torch.cat([global_orient, body_pose], dim=1)  # (B, 72)
        rot_mats = batch_rodrigues(full_pose.reshape(-1, 3)).view(batch, NUM_JOINTS, 3, 3)
        rest_joints = self.shaped_joints(betas)  # (B, 24, 3)
        posed_joints, transforms = batch_rigid_transform(
            rot_mats, rest_joints, self._parents, self._levels)
        feature = pose_feature(rot_mats) if self.posedirs is not None else None

        vertices = None
        if return_vertices:
            v = self.v_template + blend_shapes(betas, self.shapedirs)  # (B, V, 3)
            if feature is not None:
                v = v + (feature @ self.posedirs.T).view(batch, -1, 3)
            vertices = skin_points(v, self.lbs_weights, transforms) + transl[:, None]

        joints = posed_joints + transl[:, None]
        if keypoint_format == 'smpl24':
            keypoints = joints
        else:
            ids = getattr(self, f'kp_{keypoint_format}_ids')
            if vertices is not None:
                keypoints = (torch.einsum('km,bmc->bkc',
                                          getattr(self, f'kp_{keypoint_format}_vw'),
                                          vertices[:, ids])
                             + torch.einsum('kj,bjc->bkc',
                                            getattr(self, f'kp_{keypoint_format}_jw'), joints))
            else:
                keypoints = self._fast_keypoints(keypoint_format, betas, feature, transforms,
                                                 joints, transl)
        return BodyOutput(joints=joints, keypoints=keypoints, vertices=vertices,
                          rest_root=rest_joints[:, 0])


def flip_pose(full_pose):
    """The mirror operator S(theta) on SMPL poses (Fang et al. 2021, Sec. 3).

    Swaps left/right joints and negates the y and z axis-angle components, which
    is the pose of the body reflected across its own x = 0 plane.

    Args:
        full_pose: (B, 72) global orient + body pose, or (B, 69) body pose only.
    Returns:
        Same shape.
    """
    b, n = full_pose.shape
    if n not in (72, 69):
        raise ValueError(f'flip_pose expects (B, 72) or (B, 69), got {tuple(full_pose.shape)}')
    offset = 0 if n == 72 else 1
    perm = [p - offset for p in kpfmt.FLIP['smpl24'][offset:]]
    pose = full_pose.view(b, -1, 3)[:, perm]
    sign = pose.new_tensor([1.0, -1.0, -1.0])
    return (pose * sign).reshape(b, n)
