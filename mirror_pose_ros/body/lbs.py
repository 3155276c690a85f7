"""Pure tensor functions of SMPL-style linear blend skinning.

Convention: metres, right-handed model frame (SMPL: +Y up, +Z forward, +X the
subject's left), axis-angle in radians. Every function is batched over a
leading dimension B and differentiable.
"""

import torch


def batch_rodrigues(rot_vecs):
    """Rotation matrices from axis-angle vectors.

    R = I + a(t) [r]x + b(t) [r]x^2 with a = sin t / t, b = (1 - cos t) / t^2 and
    t = |r|; Taylor series near t = 0 keep values and gradients exact there.

    Args:
        rot_vecs: (N, 3) axis-angle, radians.
    Returns:
        (N, 3, 3) rotation matrices.
    """
    if rot_vecs.ndim != 2 or rot_vecs.shape[-1] != 3:
        raise ValueError(f'batch_rodrigues expects (N, 3), got {tuple(rot_vecs.shape)}')
    sq = (rot_vecs * rot_vecs).sum(-1)  # (N,)
    small = sq < 1e-6
    angle = torch.sqrt(torch.where(small, torch.ones_like(sq), sq))
    a = torch.where(small, 1.0 - sq / 6.0, torch.sin(angle) / angle)
    b = torch.where(small, 0.5 - sq / 24.0, (1.0 - torch.cos(angle)) / (angle * angle))
    rx, ry, rz = rot_vecs[:, 0], rot_vecs[:, 1], rot_vecs[:, 2]
    zeros = torch.zeros_like(rx)
    k = torch.stack([zeros, -rz, ry, rz, zeros, -rx, -ry, rx, zeros], dim=1).view(-1, 3, 3)
    eye = torch.eye(3, dtype=rot_vecs.dtype, device=rot_vecs.device)[None]
    return eye + a[:, None, None] * k + b[:, None, None] * torch.bmm(k, k)


def blend_shapes(betas, shapedirs):
    """Per-vertex displacement of the shape blend shapes.

    Args:
        betas: (B, S) shape coefficients.
        shapedirs: (V, 3, S) shape directions.
    Returns:
        (B, V, 3) displacements.
    """
    return torch.einsum('bl,mkl->bmk', betas, shapedirs)


def vertices2joints(regressor, vertices):
    """Joints as linear combinations of vertices.

    Args:
        regressor: (J, V) weights.
        vertices: (B, V, 3).
    Returns:
        (B, J, 3).
    """
    return torch.einsum('bik,ji->bjk', vertices, regressor)


def kinematic_levels(parents):
    """Joints grouped by depth in the tree: [[0], [children of 0], ...] (lists of ints)."""
    depth = [0] * len(parents)
    for i in range(1, len(parents)):
        depth[i] = depth[int(parents[i])] + 1
    return [[i for i in range(len(parents)) if depth[i] == k] for k in range(max(depth) + 1)]


_PLANS = {}


def _level_plan(parents, levels):
    """Per level, (joint indices, their parents' indices) as index tensors (cached)."""
    plan = _PLANS.get((parents, levels))
    if plan is None:
        plan = [(torch.tensor(lvl, dtype=torch.long),
                 torch.tensor([max(parents[i], 0) for i in lvl], dtype=torch.long))
                for lvl in levels]
        _PLANS[(parents, levels)] = plan
    return plan


def batch_rigid_transform(rot_mats, joints, parents, levels=None):
    """Forward kinematics of a kinematic tree.

    Args:
        rot_mats: (B, J, 3, 3) local rotations, each about its joint in the parent frame.
        joints: (B, J, 3) rest joint locations.
        parents: (J,) parent index of each joint, parents[0] = -1; parents[i] < i.
        levels: joints grouped by depth (:func:`kinematic_levels`); computed if None.
            The chain is composed one level at a time (one batched matmul per level).
    Returns:
        posed_joints: (B, J, 3) joint locations after posing.
        rel_transforms: (B, J, 3, 4) transforms taking rest points to posed points
            (rotation about the rest joint, as LBS needs them).
    """
    b, j = joints.shape[:2]
    levels = levels or kinematic_levels(parents)
    parents = list(parents)
    rel_joints = joints.clone()
    rel_joints[:, 1:] = joints[:, 1:] - joints[:, parents[1:]]
    # World rotation and translation of each joint, one tree level at a time:
    # [R_j | t_j] = R_parent [R_local | J_j - J_parent] + [0 | t_parent].
    local = torch.cat([rot_mats, rel_joints[..., None]], dim=-1)  # (B, J, 3, 4)
    world = local.new_empty(b, j, 3, 4)
    plan = _level_plan(tuple(parents), tuple(tuple(lvl) for lvl in levels))
    world.index_copy_(1, plan[0][0], local.index_select(1, plan[0][0]))
    for lvl, par in plan[1:]:
        parent = world.index_select(1, par)                         # (B, n, 3, 4)
        child = parent[..., :3] @ local.index_select(1, lvl)
        child[..., 3] += parent[..., 3]
        world.index_copy_(1, lvl, child)
    rot, pos = world[..., :3], world[..., 3]
    # Remove the rest joint location so the transform applies to rest-frame points.
    offset = (rot @ joints[..., None])[..., 0]
    rel = torch.cat([rot, (pos - offset)[..., None]], dim=-1)
    return pos, rel


def skin_points(points, weights, transforms):
    """Linear blend skinning of rest points.

    Args:
        points: (B, P, 3) rest points (shaped, pose-corrected).
        weights: (P, J) skinning weights.
        transforms: (B, J, 3, 4) or (B, J, 4, 4) from batch_rigid_transform.
    Returns:
        (B, P, 3) posed points.
    """
    t = torch.einsum('pj,bjrc->bprc', weights, transforms[:, :, :3, :])  # (B, P, 3, 4)
    return torch.einsum('bprc,bpc->bpr', t[..., :3], points) + t[..., 3]


def pose_feature(rot_mats):
    """SMPL pose-corrective feature: flattened (R - I) of the non-root joints.

    Args:
        rot_mats: (B, J, 3, 3).
    Returns:
        (B, (J - 1) * 9).
    """
    eye = torch.eye(3, dtype=rot_mats.dtype, device=rot_mats.device)
    return (rot_mats[:, 1:] - eye).reshape(rot_mats.shape[0], -1)
