#!/usr/bin/env python3
"""Build the embedded SMPL-format body model from the Anny package.

The output (``mirror_pose_ros/body/data/anny_smpl.npz``) has SMPL's file layout
(``v_template``, ``shapedirs``, ``J_regressor``, ``weights``, ``kintree_table``,
``f``) plus keypoint regressors for BODY_25 and COCO-17. Pose correctives are
zero and are generated at load time, so they are not stored.

Recipe:
  1. sample adult Anny phenotypes (rejecting statures outside 1.45-2.00 m);
  2. pose each into SMPL's T-pose (arms straight and horizontal);
  3. group Anny's 104 bones into SMPL's 24 joints (joint = head of the group's
     first bone, skinning weights summed over the group);
  4. convert Anny's axes (Z up, -Y forward) to SMPL's (Y up, +Z forward),
     centre each sample on its pelvis joint and symmetrize left/right, so that
     the mirror operator S(theta) is exact;
  5. PCA over vertices + joints to 10 betas scaled to N(0, 1);
  6. a J_regressor per joint: minimum-norm affine weights over the vertices
     nearest to the joint that reproduce the joint exactly for the template and
     every shape direction;
  7. keypoints: Anny's COCO regressor carried over, plus toe and heel vertices.

Needs ``anny`` at build time only::

    pip install --no-deps anny==0.6.2 roma && pip install pillow safetensors trimesh
    python tools/build_embedded_model.py --out mirror_pose_ros/body/data/anny_smpl.npz

Deterministic: the same inputs give the same file (fixed seed, float64 maths,
no threading-dependent reductions in the parts that are compared).
"""

import argparse
import contextlib
import hashlib
import os
import sys

import numpy as np
import torch

from mirror_pose_ros.body.keypoints import COCO17, FLIP, SMPL24 as SMPL_JOINTS, \
    SMPL24_PARENTS as SMPL_PARENTS

SMPL_FLIP = FLIP['smpl24']
COCO17_FLIP = FLIP['coco17']

# Anny bones whose head defines each SMPL joint (mean of the heads when several).
JOINT_HEADS = {
    'pelvis': ['root'], 'spine1': ['spine04'], 'spine2': ['spine02'], 'spine3': ['spine01'],
    'neck': ['neck01'], 'head': ['head'],
}
for _s, _side in (('L', 'left'), ('R', 'right')):
    JOINT_HEADS.update({
        f'{_side}_hip': [f'upperleg01.{_s}'], f'{_side}_knee': [f'lowerleg01.{_s}'],
        f'{_side}_ankle': [f'foot.{_s}'],
        f'{_side}_foot': [f'toe{i}-1.{_s}' for i in range(1, 6)],
        f'{_side}_collar': [f'clavicle.{_s}'], f'{_side}_shoulder': [f'upperarm01.{_s}'],
        f'{_side}_elbow': [f'lowerarm01.{_s}'], f'{_side}_wrist': [f'wrist.{_s}'],
        f'{_side}_hand': [f'finger{i}-1.{_s}' for i in range(2, 6)],
    })

# Anny (Z up, -Y forward, +X left) -> SMPL (Y up, +Z forward, +X left); a rotation.
ANNY_TO_SMPL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def smpl_group(bone):
    """Return the SMPL joint whose skinning weight an Anny bone contributes to."""
    side = 'left' if bone.endswith('.L') else 'right' if bone.endswith('.R') else None
    base = bone.split('.')[0]
    if base in ('root', 'pelvis', 'spine05'):
        return 'pelvis'
    if base in ('spine04', 'spine03'):
        return 'spine1'
    if base == 'spine02':
        return 'spine2'
    if base == 'spine01':
        return 'spine3'
    if base.startswith('neck'):
        return 'neck'
    if base in ('head', 'eye'):
        return 'head'
    table = {'upperleg': 'hip', 'lowerleg': 'knee', 'foot': 'ankle', 'toe': 'foot',
             'clavicle': 'collar', 'shoulder': 'collar', 'upperarm': 'shoulder',
             'lowerarm': 'elbow', 'wrist': 'wrist', 'metacarpal': 'wrist', 'finger': 'hand'}
    for prefix, joint in table.items():
        if base.startswith(prefix):
            return f'{side}_{joint}'
    raise KeyError(f'Anny bone {bone!r} has no SMPL group')


def rotation_between(a, b):
    """Smallest rotations taking unit vectors a to b. a, b: (B, 3) -> (B, 3, 3)."""
    a = a / a.norm(dim=-1, keepdim=True)
    b = b / b.norm(dim=-1, keepdim=True)
    v = torch.cross(a, b, dim=-1)
    c = (a * b).sum(-1)
    vx = torch.zeros(a.shape[0], 3, 3, dtype=a.dtype)
    vx[:, 0, 1], vx[:, 0, 2] = -v[:, 2], v[:, 1]
    vx[:, 1, 0], vx[:, 1, 2] = v[:, 2], -v[:, 0]
    vx[:, 2, 0], vx[:, 2, 1] = -v[:, 1], v[:, 0]
    eye = torch.eye(3, dtype=a.dtype).expand_as(vx)
    return eye + vx + vx @ vx / (1.0 + c)[:, None, None]


def homogeneous(rot):
    out = torch.eye(4, dtype=rot.dtype).repeat(rot.shape[0], 1, 1)
    out[:, :3, :3] = rot
    return out


@contextlib.contextmanager
def no_skinning(model):
    """Within: the model's forward skips linear blend skinning (its ``vertices`` are the
    rest vertices) -- for loops that only read rest vertices or bone poses, 80% of the
    forward's time otherwise."""
    model.get_skinned_vertices = lambda bone_transforms, rest_vertices: rest_vertices
    try:
        yield model
    finally:
        del model.get_skinned_vertices  # the class's method again


def sample_phenotypes(rng, count, model, batch):
    """Adult phenotypes with rest statures in [1.45, 2.00] m. -> (count, 6) in model order."""
    labels = list(model.phenotype_labels)
    accepted = []
    while sum(len(a) for a in accepted) < count:
        cand = {
            'gender': rng.uniform(0.0, 1.0, batch), 'age': rng.uniform(0.55, 0.95, batch),
            'muscle': rng.uniform(0.1, 0.9, batch), 'weight': rng.uniform(0.1, 0.9, batch),
            'height': rng.uniform(0.0, 0.75, batch),
            'proportions': rng.uniform(0.0, 0.6, batch),
        }
        arr = np.stack([cand[k] for k in labels], axis=1)
        with torch.no_grad(), no_skinning(model):
            out = model(phenotype_kwargs=torch.as_tensor(arr))
        z = out['rest_vertices'][..., 2]
        stature = (z.max(1).values - z.min(1).values).numpy()
        accepted.append(arr[(stature >= 1.45) & (stature <= 2.00)])
    return np.concatenate(accepted)[:count]


def t_pose_batch(model, phen, bone_index):
    """Pose a batch of phenotypes into SMPL's T-pose. -> vertices (B, V, 3), heads (B, 104, 3).

    Anny's local-ref rotations are world-aligned only up to its reference bone
    orientations, so the shoulder and elbow rotations are found by a few fixed-point
    corrections until the upper arm and forearm point along +-X to 1e-7.
    """
    phen_t = torch.as_tensor(phen)
    eye = torch.eye(3, dtype=torch.float64).repeat(len(phen), 1, 1)
    rots = {f'{b}.{s}': eye.clone() for b in ('upperarm01', 'lowerarm01') for s in 'LR'}
    with torch.no_grad():
        for _ in range(20):
            pose = {k: homogeneous(r) for k, r in rots.items()}
            with no_skinning(model):  # the bone poses alone decide convergence
                out = model(pose_parameters=pose, phenotype_kwargs=phen_t)
            heads = out['bone_poses'][:, :, :3, 3]
            worst = 0.0
            for s, sign in (('L', 1.0), ('R', -1.0)):
                target = torch.tensor([[sign, 0.0, 0.0]], dtype=heads.dtype).expand(len(phen), 3)
                for a, b in (('upperarm01', 'lowerarm01'), ('lowerarm01', 'wrist')):
                    d = heads[:, bone_index[f'{b}.{s}']] - heads[:, bone_index[f'{a}.{s}']]
                    d = d / d.norm(dim=-1, keepdim=True)
                    worst = max(worst, float((d - target).norm(dim=-1).max()))
                    # A world-frame correction C at bone a: local' = W_parent^T C W_parent local,
                    # approximated by C @ local (exact when the parent is unrotated); iterate.
                    rots[f'{a}.{s}'] = rotation_between(d, target) @ rots[f'{a}.{s}']
            if worst < 1e-7:  # skinned once, at the pose that converged
                return model(pose_parameters=pose, phenotype_kwargs=phen_t)['vertices'], heads
    raise RuntimeError(f'T-pose did not converge (direction error {worst:.2e})')


def mirror_permutation(points, tol):
    """Index of each point's mirror image across x = 0. points: (N, 3) -> (N,)."""
    pts = torch.as_tensor(points)
    flipped = pts * torch.tensor([-1.0, 1.0, 1.0], dtype=pts.dtype)
    perm = torch.empty(len(pts), dtype=torch.long)
    dist = torch.empty(len(pts), dtype=pts.dtype)
    for start in range(0, len(pts), 2048):
        d = torch.cdist(flipped[start:start + 2048], pts)
        dist[start:start + 2048], perm[start:start + 2048] = d.min(dim=1)
    perm = perm.numpy()
    if dist.max() > tol or not np.array_equal(perm[perm], np.arange(len(pts))):
        raise RuntimeError(f'mesh is not left/right symmetric (max gap {float(dist.max()):.4f} m)')
    return perm


def minimum_norm_regressor(target, basis, support):
    """Affine weights over ``support`` reproducing ``target`` for every basis shape.

    target: (S, 3) joint per shape (template + directions), basis: (S, V, 3).
    Returns weights (V,) closest to uniform over the support, summing to one,
    with sum_v w_v basis[s, v] = target[s] for all s.
    """
    k = len(support)
    a = basis[:, support, :].transpose(0, 2, 1).reshape(-1, k)  # (S*3, k)
    a = np.concatenate([a, np.ones((1, k))], axis=0)
    b = np.concatenate([target.reshape(-1), [1.0]])
    uniform = np.full(k, 1.0 / k)
    delta, *_ = np.linalg.lstsq(a, b - a @ uniform, rcond=None)
    w = np.zeros(basis.shape[1])
    w[support] = uniform + delta
    return w


def foot_vertices(template, perm):
    """Vertex ids of the left/right big toe, small toe and heel on the template (V, 3)."""
    left = np.where((template[:, 0] > 0.03) & (template[:, 1] < template[:, 1].min() + 0.12))[0]
    floor = template[left, 1].min()
    low = left[template[left, 1] < floor + 0.04]
    big = low[np.argmax(template[low, 2])]
    lateral = low[template[low, 0] > template[big, 0] + 0.035]
    small = lateral[np.argmax(template[lateral, 2])]
    heel = low[np.argmin(template[low, 2])]
    ids = {'left_big_toe': big, 'left_small_toe': small, 'left_heel': heel}
    ids.update({k.replace('left', 'right'): perm[v] for k, v in list(ids.items())})
    return {k: int(v) for k, v in ids.items()}


def top_singular(x, k):
    """The k largest singular values (k,) and right singular vectors (k, D) of x (N, D),
    N << D, and the total ||x||_F^2: from the eigenvectors of the N x N Gram matrix x x^T
    (one matrix product, ~5 s for 2000 x 41226 here, instead of 34 s for the full SVD; the
    top singular triplets agree with it to round-off)."""
    w, u = np.linalg.eigh(x @ x.T)
    order = np.argsort(w)[::-1][:k]
    s = np.sqrt(np.maximum(w[order], 0.0))
    vt = (u[:, order].T @ x) / s[:, None]
    return s, vt, float(w.clip(min=0).sum())


def build(samples, seed, batch):
    import anny

    torch.set_num_threads(1)  # deterministic reductions
    model = anny.Anny(skinning_method='lbs', pose_parameterization='local-ref')
    model = model.to(torch.float64)
    bones = list(model.bone_labels)
    bone_index = {b: i for i, b in enumerate(bones)}
    rng = np.random.default_rng(seed)
    phen = sample_phenotypes(rng, samples, model, batch)

    verts, joints = [], []
    for start in range(0, samples, batch):
        v, heads = t_pose_batch(model, phen[start:start + batch], bone_index)
        j = torch.stack([heads[:, [bone_index[b] for b in JOINT_HEADS[name]]].mean(1)
                         for name in SMPL_JOINTS], dim=1)
        verts.append(v.numpy() @ ANNY_TO_SMPL.T)
        joints.append(j.numpy() @ ANNY_TO_SMPL.T)
    verts = np.concatenate(verts)   # (N, V, 3)
    joints = np.concatenate(joints)  # (N, 24, 3)
    root = joints[:, :1, :].copy()
    verts -= root
    joints -= root

    # Symmetrize every sample with its mirror image (x -> -x, left <-> right).
    flip = np.array([-1.0, 1.0, 1.0])
    perm = mirror_permutation(verts.mean(0), tol=0.01)
    verts = 0.5 * (verts + verts[:, perm] * flip)
    joints = 0.5 * (joints + joints[:, SMPL_FLIP] * flip)

    # PCA over vertices and joints together, 10 betas ~ N(0, 1).
    n, nv = verts.shape[:2]
    data = np.concatenate([verts.reshape(n, -1), joints.reshape(n, -1)], axis=1)
    mean = data.mean(0)
    s, vt, total = top_singular(data - mean, 10)
    comps = vt * (s[:, None] / np.sqrt(n - 1))
    # Fix the sign of each direction: positive beta makes the body taller (or, where
    # stature does not change, moves the largest entry positive).
    head_y = nv * 3 + SMPL_JOINTS.index('head') * 3 + 1
    for i in range(10):
        key = comps[i, head_y] if abs(comps[i, head_y]) > 1e-4 else comps[i, np.argmax(
            np.abs(comps[i]))]
        if key < 0:
            comps[i] = -comps[i]
    explained = float((s ** 2).sum() / total)
    v_template = mean[:nv * 3].reshape(nv, 3)
    j_template = mean[nv * 3:].reshape(24, 3)
    shapedirs = comps[:, :nv * 3].reshape(10, nv, 3).transpose(1, 2, 0)  # (V, 3, 10)
    jdirs = comps[:, nv * 3:].reshape(10, 24, 3)

    # Skinning weights: Anny's per-vertex bone weights summed per SMPL joint.
    dense = model.dense_vertex_bone_weights.numpy()  # (V, 104)
    weights = np.zeros((nv, 24))
    for b, name in enumerate(bones):
        weights[:, SMPL_JOINTS.index(smpl_group(name))] += dense[:, b]
    weights = 0.5 * (weights + weights[perm][:, SMPL_FLIP])
    weights /= weights.sum(1, keepdims=True)

    # J_regressor: exact on the template and on every shape direction.
    basis = np.concatenate([v_template[None], shapedirs.transpose(2, 0, 1)])  # (11, V, 3)
    j_basis = np.concatenate([j_template[None], jdirs])                      # (11, 24, 3)
    j_regressor = np.zeros((24, nv))
    for j in range(24):
        d = np.linalg.norm(v_template - j_template[j], axis=1)
        support = np.sort(np.argsort(d, kind='stable')[:400])
        j_regressor[j] = minimum_norm_regressor(j_basis[:, j], basis, support)
    j_regressor = 0.5 * (j_regressor + j_regressor[SMPL_FLIP][:, perm])

    # Keypoints: Anny's COCO regressor (sparsified), toes and heels from vertices.
    coco = anny.KeypointsRegressor.coco(model, labels=None)
    labels = list(coco.labels)
    coco_w = coco.regression_weights.numpy()
    kp_coco = np.stack([coco_w[labels.index(name)] for name in COCO17])
    kp_coco = 0.5 * (kp_coco + kp_coco[COCO17_FLIP][:, perm])
    kp_coco[np.abs(kp_coco) < 1e-4] = 0.0
    kp_coco /= kp_coco.sum(1, keepdims=True)
    feet = foot_vertices(v_template, perm)

    faces = model.get_triangular_faces().numpy().astype(np.int32)
    stature = float(v_template[:, 1].max() - v_template[:, 1].min())
    return {
        'v_template': v_template.astype(np.float32),
        'shapedirs': shapedirs.astype(np.float32),
        'J_regressor': j_regressor.astype(np.float32),
        'weights': weights.astype(np.float32),
        'kintree_table': np.stack([np.array(SMPL_PARENTS, dtype=np.int64) % (2 ** 32),
                                   np.arange(24)]).astype(np.int64),
        'f': faces,
        'coco17_regressor': kp_coco.astype(np.float32),
        'foot_vertex_names': np.array(list(feet.keys())),
        'foot_vertex_ids': np.array(list(feet.values()), dtype=np.int64),
        'mirror_vertex_perm': perm.astype(np.int64),
        'meta_name': np.array('anny-smpl'),
        'meta_source': np.array(f'anny {anny.__version__}, {samples} phenotypes, seed {seed}'),
        'meta_explained_variance': np.array(explained),
        'meta_mean_stature_m': np.array(stature),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--out', default='mirror_pose_ros/body/data/anny_smpl.npz')
    parser.add_argument('--samples', type=int, default=2000)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--batch', type=int, default=100)
    args = parser.parse_args(argv)
    data = build(args.samples, args.seed, args.batch)
    tmp = args.out + '.tmp.npz'
    np.savez_compressed(tmp, **data)
    os.replace(tmp, args.out)
    digest = hashlib.sha256(open(args.out, 'rb').read()).hexdigest()[:16]
    print(f'wrote {args.out}: {len(data["v_template"])} vertices, {len(data["f"])} faces, '
          f'explained variance {float(data["meta_explained_variance"]):.5f}, '
          f'mean stature {float(data["meta_mean_stature_m"]):.3f} m, sha256 {digest}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
