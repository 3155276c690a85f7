"""The analytic solver path (fitting/fast.py): the same objective as the torch terms, its
Jacobian, its normal equations, the shape window, and fits as accurate as the forward-
difference path."""

import numpy as np
import pytest
import torch

from mirror_pose_ros.body.kinematics import rodrigues
from mirror_pose_ros.eval import metrics
from mirror_pose_ros.fitting import fast
from mirror_pose_ros.fitting.fitter import MirrorFitter, load_config, observations_from_scene
from mirror_pose_ros.geometry.mirror import reflect_body_params
from mirror_pose_ros.synth.scene import make_scene


@pytest.fixture(scope='module')
def stream(body_model):
    """A fitter some frames into a stream (running beta and plane, a previous state)."""
    from mirror_pose_ros.types import Camera
    scene = make_scene(body_model, np.random.default_rng(1), frames=8, motion='squat')
    obs = observations_from_scene(scene)
    fitter = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                          normal_prior=scene.plane_normal, height=1.7)
    fitter.fit_sequence(obs[:6], backward=False, shape_first=0)
    return fitter, obs, scene


def _perturbed(state, seed=0, scale=0.05):
    rng = np.random.default_rng(seed)
    return {k: v + scale * torch.as_tensor(rng.normal(size=v.shape), dtype=v.dtype)
            for k, v in state.items()}


STAGES = [
    {'name': 'warm-shape', 'params': ['global_orient', 'transl', 'body_pose', 'plane',
                                      'betas'], 'iters': 3},
    {'name': 'root-plane', 'params': ['global_orient', 'transl', 'plane'], 'iters': 3},
    {'name': 'ik', 'params': ['global_orient', 'transl', 'body_pose'], 'iters': 3,
     'data3d': True},
]


@pytest.mark.parametrize('stage', STAGES, ids=[s['name'] for s in STAGES])
def test_residuals_equal_the_torch_terms_and_the_jacobian_their_derivative(stream, stage):
    fitter, obs, scene = stream
    state = _perturbed(fitter.previous_state)
    data = fitter._data(obs[6])
    if stage.get('data3d'):
        fitter._triangulate(obs[6], data, scene.plane_normal, fitter.rest_kp)
    prev = fitter.previous_state
    ref = torch.cat(list(fitter._residuals({k: v.double() for k, v in state.items()}, data,
                                           stage, prev).values()), 1)[0].numpy()
    problem = fast.Problem(fitter, fitter.form, stage, stage['params'],
                           fast.state_row(state), data, 0, prev)
    x = problem.x0()
    r, jac = problem.evaluate(x, True)
    assert r.shape == ref.shape and np.abs(r - ref).max() < 1e-9
    h = 1e-6
    fd = np.stack([(problem.evaluate(x + h * e) - problem.evaluate(x - h * e)) / (2 * h)
                   for e in np.eye(len(x))], 1)
    # row by row, relative to the row's scale (the joint-limit hinge has kinks)
    err = np.abs(fd - jac).max(1) / (np.abs(jac).max(1) + 1e-6)
    assert np.median(err) < 1e-7 and err.max() < 1e-3
    # normal equations without forming the prior rows
    r2, a, g = problem.normal_equations(x)
    assert np.allclose(r2, r) and np.allclose(a, jac.T @ jac, rtol=1e-10, atol=1e-6)
    assert np.allclose(g, jac.T @ r, rtol=1e-10, atol=1e-6)


def test_window_problem_equals_the_torch_window(stream):
    fitter, obs, scene = stream
    frames = list(fitter._shape_buf)[:4]
    x0, res_fast, jac_fast = fitter._window_problem(frames, fitter.previous_state)
    config = dict(fitter.config, solver='differences')
    fitter.config, saved = config, fitter.config
    try:
        _, res_torch, jac_torch = fitter._window_problem(frames, fitter.previous_state)
    finally:
        fitter.config = saved
    x = x0 + 0.01 * torch.as_tensor(np.random.default_rng(0).normal(size=x0.shape))
    r1, r2 = res_fast(x[None])[0], res_torch(x[None])[0]
    assert r1.shape == r2.shape and float((r1 - r2).abs().max()) < 1e-9
    j1, j2 = jac_fast(x, r1), jac_torch(x, r2)  # analytic vs forward differences
    assert float((j1 - j2).abs().max()) < 1e-4 * float(j2.abs().max())


def test_mirror_body_equals_reflect_body_params():
    rng = np.random.default_rng(4)
    for _ in range(5):
        o, p, t, root = rng.normal(size=3), rng.normal(size=69), rng.normal(size=3), \
            rng.normal(size=3)
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        mo, mp, mt = fast.mirror_body(o, p, t, root, n, 1.3)
        to, tp, tt = reflect_body_params(*(torch.as_tensor(v[None]) for v in (o, p, t, root)),
                                         torch.as_tensor(n), 1.3)
        assert np.allclose(rodrigues(mo), rodrigues(to[0].numpy()),
                           atol=1e-12)
        assert np.allclose(mp, tp[0].numpy()) and np.allclose(mt, tt[0].numpy())


def test_analytic_and_difference_solvers_fit_a_clip_alike(body_model):
    """Same objective, two solvers: the analytic path is as accurate on a noisy clip (and
    the config switch really selects the torch path: their solutions differ)."""
    from mirror_pose_ros.types import Camera
    scene = make_scene(body_model, np.random.default_rng(11), frames=12, motion='squat')
    obs = observations_from_scene(scene)
    errors, keypoints = {}, {}
    for solver in ('analytic', 'differences'):
        config = load_config()
        config['solver'] = solver
        fitter = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                              normal_prior=scene.plane_normal, config=config)
        results = fitter.fit_sequence(obs)
        kp = np.stack([r.keypoints for r in results])
        keypoints[solver] = kp
        errors[solver] = float(metrics.pa_mpjpe(kp, scene.kp3d).mean())
    assert errors['analytic'] < 1.15 * errors['differences'] + 1.0, errors
    assert np.abs(keypoints['analytic'] - keypoints['differences']).max() > 1e-6


def test_warm_up_fits_a_synthetic_frame_and_forgets_it(body_model):
    from mirror_pose_ros.geometry.intrinsics import intrinsics_from_focal
    from mirror_pose_ros.types import Camera
    for normal in (None, np.array([0.2, 0.0, -1.0])):
        fitter = MirrorFitter(body_model, Camera(intrinsics_from_focal(1400, (960, 540))),
                              'reflect', normal_prior=normal)
        fitter.warm_up()  # (its return value is the ms it took: not a check)
        assert fitter.warmed_up  # fitted: on its pixels
        assert fitter.previous_state is None and fitter.seq_count == 0
        assert fitter.seq_betas is None and fitter.seq_plane is None
