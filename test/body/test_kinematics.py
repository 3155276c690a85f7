"""The numpy keypoint kinematics and its analytic Jacobians against the torch model and
central differences."""

import numpy as np
import torch

from mirror_pose_ros.body.kinematics import KeypointKinematics, rodrigues
from mirror_pose_ros.body.lbs import batch_rodrigues


def _params(rng, b=3):
    return (rng.normal(scale=1.0, size=(b, 10)), rng.normal(scale=0.6, size=(b, 72)),
            rng.normal(size=(b, 3)) + np.array([0.0, 0.0, 4.0]))


def test_rodrigues_matches_torch_and_its_left_jacobian_is_the_derivative():
    rng = np.random.default_rng(0)
    r = rng.normal(size=(20, 3))
    r[0] = 0.0
    r[1] = 1e-5
    r[2] = [3.1, 0.0, 0.0]  # near pi
    rot, jl = rodrigues(r, True)
    assert np.abs(rot - batch_rodrigues(torch.as_tensor(r)).numpy()).max() < 1e-12
    h = 1e-6
    for a in range(3):
        e = np.zeros(3)
        e[a] = h
        d_rot = (rodrigues(r + e) - rodrigues(r - e)) / (2 * h)          # (N, 3, 3)
        w = jl[:, :, a]                                                  # (N, 3)
        skew = np.zeros((len(r), 3, 3))
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
        skew = skew - skew.transpose(0, 2, 1)
        assert np.abs(d_rot - skew @ rot).max() < 1e-7


def test_forward_matches_the_torch_model(body_model):
    kin = KeypointKinematics(body_model)
    betas, pose, transl = _params(np.random.default_rng(1))
    out = kin.forward(betas, pose, transl)
    ref = body_model.double_precision()(
        betas=torch.as_tensor(betas), body_pose=torch.as_tensor(pose[:, 3:]),
        global_orient=torch.as_tensor(pose[:, :3]), transl=torch.as_tensor(transl))
    assert np.abs(out['keypoints'] - ref.keypoints.numpy()).max() < 1e-12
    assert np.abs(out['joints'] - ref.joints.numpy()).max() < 1e-12


def test_pose_and_shape_jacobians_match_central_differences(body_model):
    kin = KeypointKinematics(body_model)
    betas, pose, transl = _params(np.random.default_rng(2), b=2)
    out = kin.forward(betas, pose, transl, jacobian=True, shape_jacobian=True)
    h = 1e-6
    for name, x, d in (('pose', pose, out['d_pose']), ('betas', betas, out['d_betas'])):
        fd = np.zeros_like(d)
        for a in range(x.shape[1]):
            xp, xm = x.copy(), x.copy()
            xp[:, a] += h
            xm[:, a] -= h
            args_p = (betas, xp, transl) if name == 'pose' else (xp, pose, transl)
            args_m = (betas, xm, transl) if name == 'pose' else (xm, pose, transl)
            fd[..., a] = (kin.forward(*args_p)['keypoints'] -
                          kin.forward(*args_m)['keypoints']) / (2 * h)
        assert np.abs(fd - d).max() < 1e-6 * max(1.0, np.abs(d).max()), name
    # the root-only Jacobian is the first three columns of the full one
    root = kin.forward(betas, pose, transl, jacobian='root')['d_pose']
    assert root.shape == (2, 25, 3, 3)
    assert np.abs(root - out['d_pose'][..., :3]).max() < 1e-12
    # translation moves every keypoint one for one
    assert np.allclose(kin.transl_weight, 1.0)
