import numpy as np
import pytest
import torch

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.body.model import flip_pose
from mirror_pose_ros.geometry.mirror import reflect_body_params, reflect_points


def random_params(batch, seed, pose_scale=0.5):
    g = torch.Generator().manual_seed(seed)
    return dict(betas=torch.randn(batch, 10, generator=g),
                body_pose=pose_scale * torch.randn(batch, 69, generator=g),
                global_orient=torch.randn(batch, 3, generator=g),
                transl=torch.randn(batch, 3, generator=g))


def test_embedded_model_counts(body_model):
    assert body_model.num_vertices == 13718
    assert body_model.faces.shape == (27420, 3)
    assert int(body_model.faces.max()) == body_model.num_vertices - 1
    assert body_model.keypoint_formats == {'body25': 25, 'coco17': 17}


def test_rest_body_is_a_plausible_adult(body_model):
    out = body_model(return_vertices=True)
    v = out.vertices[0]
    stature = float(v[:, 1].max() - v[:, 1].min())
    assert 1.6 < stature < 1.9
    kp = dict(zip(kpfmt.BODY25, out.keypoints[0].tolist()))
    # Head above neck above hips above knees above ankles (+Y up).
    ys = [kp[n][1] for n in ('nose', 'neck', 'mid_hip', 'left_knee', 'left_ankle')]
    assert ys == sorted(ys, reverse=True)
    # Left side is +X, face points +Z.
    assert kp['left_shoulder'][0] > 0.1 and kp['right_shoulder'][0] < -0.1
    assert kp['nose'][2] > kp['left_ear'][2] + 0.05
    # Shoulder width and leg length of an adult.
    assert 0.25 < kp['left_shoulder'][0] - kp['right_shoulder'][0] < 0.45
    assert 0.7 < kp['left_hip'][1] - kp['left_ankle'][1] < 0.95


def test_first_beta_controls_stature(body_model):
    betas = torch.zeros(3, 10)
    betas[:, 0] = torch.tensor([-2.0, 0.0, 2.0])
    v = body_model(betas=betas, return_vertices=True).vertices
    stature = (v[..., 1].max(1).values - v[..., 1].min(1).values).tolist()
    assert stature[0] < 1.55 < stature[1] < 1.9 < stature[2]


@pytest.mark.parametrize('batch', [1, 2, 7])
@pytest.mark.parametrize('fmt', ['body25', 'coco17', 'smpl24'])
def test_keypoint_path_equals_full_mesh(body_model, batch, fmt):
    p = random_params(batch, seed=batch)
    fast = body_model(**p, keypoint_format=fmt)
    full = body_model(**p, keypoint_format=fmt, return_vertices=True)
    assert fast.vertices is None and full.vertices.shape == (batch, 13718, 3)
    assert fast.keypoints.shape == (batch, len(kpfmt.FORMATS[fmt]), 3)
    assert (fast.keypoints - full.keypoints).abs().max() < 1e-5


def test_keypoints_from_mesh_by_regressor(body_model):
    # Independent check of the fast path: regress BODY_25 from the full mesh by hand.
    p = random_params(2, seed=3)
    out = body_model(**p, return_vertices=True)
    ids, w = body_model.kp_body25_ids, body_model.kp_body25_vw
    by_hand = torch.einsum('km,bmc->bkc', w, out.vertices[:, ids])
    assert (by_hand - body_model(**p).keypoints).abs().max() < 1e-5


def test_bad_parameter_shape_names_it(body_model):
    with pytest.raises(ValueError, match=r'body_pose must be \(B, 69\)'):
        body_model(body_pose=torch.zeros(1, 72))


def test_flip_pose_is_an_involution_and_negates_yz():
    pose = torch.randn(3, 72)
    assert torch.equal(flip_pose(flip_pose(pose)), pose)
    flipped = flip_pose(pose).view(3, 24, 3)
    # left hip (1) <-> right hip (2), x kept, y and z negated.
    assert torch.equal(flipped[:, 1], pose.view(3, 24, 3)[:, 2] * torch.tensor([1, -1, -1]))


def _random_plane(seed):
    g = np.random.default_rng(seed)
    n = g.normal(size=3)
    return n / np.linalg.norm(n), float(g.uniform(-3, 3))


@pytest.mark.parametrize('seed', [0, 1, 2, 3])
def test_mirror_exactness(body_model, seed):
    """Reflecting a posed body across a plane = posing S(theta) with the reflected root."""
    p = random_params(4, seed=10 + seed, pose_scale=0.6)
    normal, offset = _random_plane(seed)
    out = body_model(**p, return_vertices=True)
    orient, pose, transl = reflect_body_params(p['global_orient'], p['body_pose'], p['transl'],
                                               out.rest_root, torch.tensor(normal), offset)
    mirrored = body_model(betas=p['betas'], body_pose=pose, global_orient=orient,
                          transl=transl, return_vertices=True)
    n_t = torch.tensor(normal, dtype=torch.float32)
    reflected_v = reflect_points(out.vertices, n_t, offset)
    perm = torch.as_tensor(np.load(body_model.source)['mirror_vertex_perm'])
    # Vertex i of the reflected body is vertex perm[i] of the mirrored body.
    assert (reflected_v - mirrored.vertices[:, perm]).abs().max() < 1e-3
    reflected_kp = reflect_points(out.keypoints, n_t, offset)
    assert (reflected_kp[:, kpfmt.FLIP['body25']] - mirrored.keypoints).abs().max() < 1e-3
    reflected_j = reflect_points(out.joints, n_t, offset)
    assert (reflected_j[:, kpfmt.FLIP['smpl24']] - mirrored.joints).abs().max() < 1e-3


def test_flip_permutations_are_involutions():
    for fmt, perm in kpfmt.FLIP.items():
        assert [perm[i] for i in perm] == list(range(len(perm))), fmt
    assert kpfmt.FLIP['body25'] == [0, 1, 5, 6, 7, 2, 3, 4, 8, 12, 13, 14, 9, 10, 11, 16, 15,
                                    18, 17, 22, 23, 24, 19, 20, 21]


def test_coco17_to_body25():
    coco = np.zeros((17, 3))
    coco[kpfmt.COCO17.index('left_shoulder')] = [10, 20, 0.9]
    coco[kpfmt.COCO17.index('right_shoulder')] = [30, 40, 0.5]
    coco[kpfmt.COCO17.index('nose')] = [5, 6, 0.7]
    out = kpfmt.coco17_to_body25(coco)
    assert out.shape == (25, 3)
    assert out[kpfmt.BODY25.index('neck')].tolist() == [20, 30, 0.5]
    assert out[kpfmt.BODY25.index('nose')].tolist() == [5, 6, 0.7]
    assert out[kpfmt.BODY25.index('mid_hip')].tolist() == [0, 0, 0]  # hips missing
