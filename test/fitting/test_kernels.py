"""The compiled loops (body/kinematics_kernel.py, fitting/views_kernel.py) against the numpy
path they replace: the same keypoints, Jacobians, reprojection rows, damped steps and
fits, to rounding."""

import copy
import types

import numpy as np
import pytest
import torch

from mirror_pose_ros.body import kinematics_kernel
from mirror_pose_ros.body.kinematics import KeypointKinematics
from mirror_pose_ros.fitting import fast, views_kernel
from mirror_pose_ros.fitting.fitter import MirrorFitter, observations_from_scene
from mirror_pose_ros.synth.scene import make_scene
from mirror_pose_ros.types import Camera

# (each test that runs the loops; the no-JIT test needs no numba and runs without it)
needs_numba = pytest.mark.skipif(not kinematics_kernel.AVAILABLE, reason='numba not installed')


def _numpy_twin(kin):
    twin = copy.copy(kin)
    twin.compiled = None
    return twin


def _rows(kin, seed=0, b=3):
    rng = np.random.default_rng(seed)
    pose = rng.normal(scale=0.6, size=(b, 72))
    pose[1, 9:12] = 1e-5                  # a joint at the series' end of rodrigues
    return rng.normal(size=(b, kin.num_betas)), pose, rng.normal(size=(b, 3))


def _assert_same(kin, rows, jacobian=True):
    a = kin.forward(*rows, jacobian, True)
    b = _numpy_twin(kin).forward(*rows, jacobian, True)
    for key in ('keypoints', 'joints', 'd_pose', 'd_betas'):
        scale = np.abs(b[key]).max()
        assert scale > 1e-3  # (a real array, not zeros on both sides)
        assert np.abs(a[key] - b[key]).max() < 1e-12 * max(scale, 1.0), key
    return a


@needs_numba
def test_keypoints_and_jacobians_equal_the_numpy_path(body_model):
    kin = KeypointKinematics(body_model)
    out = _assert_same(kin, _rows(kin))
    assert out['d_pose'].shape == (3, 25, 3, 72)
    root = _assert_same(kin, _rows(kin, 1), jacobian='root')
    assert root['d_pose'].shape == (3, 25, 3, 3)


@needs_numba
def test_pose_correctives_and_joint_terms_equal_the_numpy_path(body_model):
    """SMPL files have pose correctives (posedirs) and may regress keypoints from joints
    (jw): the embedded model has neither, so both are made up here."""
    rng = np.random.default_rng(2)
    attrs = {k: getattr(body_model, k) for k in dir(body_model)
             if k.startswith('kp_body25_') or k in ('_parents', 'J_template', 'J_dirs')}
    jw = np.zeros((25, 24))
    jw[[1, 4, 7], [12, 19, 21]] = 0.3      # neck, right wrist, left ankle: part joints
    attrs['kp_body25_jw'] = torch.as_tensor(jw)
    pairs = body_model.kp_body25_pair_q0.shape[0]
    attrs['kp_body25_pair_qp'] = torch.as_tensor(rng.normal(scale=0.01, size=(pairs * 3, 207)))
    attrs['posedirs'] = torch.zeros(1)
    kin = KeypointKinematics(types.SimpleNamespace(**attrs))
    assert kin.has_joint_terms and kin.qp is not None
    _assert_same(kin, _rows(kin, 3))


@pytest.fixture(scope='module')
def fitter_and_obs(body_model):
    scene = make_scene(body_model, np.random.default_rng(4), frames=6, motion='squat')
    fitter = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                          normal_prior=scene.plane_normal)
    return fitter, observations_from_scene(scene)


@needs_numba
@pytest.mark.parametrize('stage', ['root-plane', 'pose', 'shape'])
def test_two_view_rows_equal_the_numpy_path(fitter_and_obs, stage, monkeypatch):
    fitter, obs = fitter_and_obs
    fitter.reset()
    fitter.fit_frame(obs[0])
    state = fitter.previous_state
    st_dict = next(s for s in fitter.config['stages']['reflect'] if s['name'] == stage)
    names = fitter._stage_names(st_dict, state)
    problem = fast.Problem(fitter, fitter.form, st_dict, names, fast.state_row(state, 0),
                           fitter._data(obs[0]), 0, None)
    st = problem.state_of(problem.x0()[None])
    kp = problem.kin.forward(st['betas'], np.concatenate([st['global_orient'],
                                                           st['body_pose']], 1),
                             st['transl'])['keypoints']
    dkp = np.random.default_rng(5).normal(size=(1, 25, 3, problem.size))
    r1, j1 = problem._both_views(st, kp, dkp)
    r_only, none = problem._both_views(st, kp, None)
    monkeypatch.setattr(views_kernel, 'AVAILABLE', False)
    r0, j0 = problem._both_views(st, kp, dkp)
    assert none is None and j1.shape == j0.shape == (1, 100, problem.size)
    assert np.abs(r1 - r0).max() < 1e-10 and np.abs(r_only - r0).max() < 1e-10
    assert np.abs(r0).max() > 0.1
    assert np.abs(j1 - j0).max() < 1e-12 * np.abs(j0).max()
    plane = problem.slices.get('plane')
    assert plane is not None and np.abs(j0[0, 50:, plane]).max() > 1.0  # (the plane columns)


@needs_numba
def test_damped_step_is_the_linear_solve_and_refuses_an_indefinite_matrix():
    rng = np.random.default_rng(6)
    jac = rng.normal(size=(3, 120, 40))
    a = np.einsum('bmp,bmq->bpq', jac, jac)
    g = rng.normal(size=(3, 40))
    lam, diag = np.array([1e-3, 1.0, 10.0]), np.diagonal(a, axis1=1, axis2=2) + 1e-6
    h, ok = views_kernel.damped_solve(a, g, lam, diag)
    for b in range(3):
        want = np.linalg.solve(a[b] + np.diag(lam[b] * diag[b]), -g[b])
        assert ok[b] and np.abs(h[b] - want).max() < 1e-10 * np.abs(want).max()
    bad = -np.eye(4)[None]
    h, ok = views_kernel.damped_solve(bad, np.ones((1, 4)), np.array([1e-3]), np.ones((1, 4)))
    assert not ok[0] and not h.any()


@needs_numba
def test_a_fit_is_the_numpy_paths_fit(fitter_and_obs, monkeypatch):
    """A cold start and warm frames through the compiled loops and through numpy: the same
    bodies (the solver's decisions the same; rounding apart)."""
    fitter, obs = fitter_and_obs

    def run():
        fitter.reset()
        out, prev = [], None
        for o in obs:
            res = fitter.fit_frame(o, prev)
            prev = fitter.previous_state
            out.append(res.keypoints)
        return np.stack(out)
    compiled = run()
    kin = fast.kinematics_of(fitter.model64)
    monkeypatch.setattr(kin, 'compiled', None)
    monkeypatch.setattr(views_kernel, 'AVAILABLE', False)
    plain = run()
    assert compiled.shape == (6, 25, 3)
    assert np.abs(compiled - plain).max() < 1e-6


@pytest.fixture(scope='module')
def stream(body_model):
    """A fitter some frames into a stream with a stature: every prior and plane row (the
    stream's beta and plane, the stature, the temporal terms) is in its problems."""
    scene = make_scene(body_model, np.random.default_rng(1), frames=8, motion='squat')
    obs = observations_from_scene(scene)
    fitter = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                          normal_prior=scene.plane_normal, height=1.7)
    fitter.fit_sequence(obs[:6], backward=False, shape_first=0)
    return fitter, obs


@pytest.mark.parametrize('stage,warm', [('warm', True), ('warm-shape', True),
                                        ('warm', 'weighted'), ('root-plane', False),
                                        ('shape', False)])
@needs_numba
def test_normal_equations_equal_the_numpy_path(stream, stage, warm, monkeypatch):
    fitter, obs = stream
    group = 'reflect_warm' if stage == 'warm' else 'reflect_warm_shape' if warm else 'reflect'
    st_dict = next(s for s in fitter.config['stages'][group] if s['name'] == stage)
    state = fitter.previous_state
    prev = {k: v.detach() for k, v in state.items()} if warm else None
    if warm == 'weighted':  # (a smoother's per-component temporal weights)
        prev['pose_weight'] = torch.as_tensor(
            np.random.default_rng(3).uniform(1.0, 4.0, size=(1, 69)))
    names = fitter._stage_names(st_dict, state)
    problems = [fast.Problem(fitter, fitter.form, st_dict, names, fast.state_row(state, 0),
                             fitter._data(o), 0, prev) for o in obs[6:8]]
    assert problems[0].seq_betas is not None and problems[0].height is not None
    assert (problems[0].prev is not None) == bool(warm)
    stacked = fast.Problem.stack(problems)
    x = stacked.x0_rows() + np.random.default_rng(7).normal(scale=0.02, size=(2, stacked.size))

    def both():
        stacked._forward_key = None
        out = stacked.normal_equations_rows(x)
        stacked._forward_key = None
        return out + (stacked.evaluate_rows(x),)
    compiled = both()
    monkeypatch.setattr(views_kernel, 'AVAILABLE', False)
    plain = both()
    for got, want in zip(compiled, plain):
        assert got.shape == want.shape
        assert np.abs(got - want).max() <= 1e-12 * max(np.abs(want).max(), 1.0)
    assert np.abs(plain[0]).max() > 1.0 and np.abs(plain[2]).max() > 1.0


def test_no_jit_runs_the_numpy_path():
    """MIRROR_POSE_NO_JIT=1: no compiled loop (numba not even imported), and a fit runs."""
    import os
    import subprocess
    import sys
    code = ('import sys\n'
            'from mirror_pose_ros.body import kinematics_kernel as k\n'
            'from mirror_pose_ros.fitting import views_kernel as v\n'
            'from mirror_pose_ros.fitting.fitter import MirrorFitter\n'
            'from mirror_pose_ros.body.io import load_body_model\n'
            'from mirror_pose_ros.types import Camera\n'
            'import numpy as np\n'
            'K = np.array([[1000.0, 0, 640], [0, 1000.0, 360], [0, 0, 1]])\n'
            'f = MirrorFitter(load_body_model(), Camera(K), "reflect",\n'
            '                 normal_prior=np.array([0.0, 0.0, 1.0]))\n'
            'print(k.AVAILABLE, v.AVAILABLE, "numba" in sys.modules, f.warm_up() > 0,\n'
            '      f.model64._kinematics.compiled is None)\n')
    env = dict(os.environ, MIRROR_POSE_NO_JIT='1')
    out = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ['False', 'False', 'False', 'True', 'True']


@needs_numba
def test_no_writable_cache_compiles_without_it(monkeypatch):
    """Numba refuses cache=True where no cache folder is writable (a read-only install, no
    writable home): the loops are compiled without the disk cache, not an import error."""
    numba = kinematics_kernel.numba
    real = numba.njit
    calls = []

    def njit(**options):
        calls.append(options)
        if options.get('cache'):
            raise RuntimeError('cannot cache function: no locator available for file')
        return real(**options)
    monkeypatch.setattr(numba, 'njit', njit)
    double = kinematics_kernel._jit(lambda v: 2.0 * v)
    assert double(1.5) == 3.0
    assert [c.get('cache', False) for c in calls] == [True, False]


@needs_numba
def test_a_tree_out_of_order_keeps_the_numpy_path(body_model):
    """The loops compose the tree in joint order: a model whose joints do not come after
    their parents is left to the numpy path (its own breadth-first plan)."""
    kin = KeypointKinematics(body_model)
    assert kin.compiled is not None
    kin.parents = [kin.parents[0], 2] + kin.parents[2:]   # (joint 1 under joint 2)
    assert kin._kernel_constants() is None


@needs_numba
def test_shape_window_rows_equal_the_numpy_path(stream, monkeypatch):
    """The shape window's least squares (W frames, one beta and plane) through the compiled
    two-view rows and through numpy: the same residuals and Jacobian."""
    fitter, _ = stream
    frames = list(fitter._shape_buf)[:4]
    x0, residuals, jacobian = fitter._window_problem(frames, fitter.previous_state)
    x = x0 + 0.01 * torch.as_tensor(np.random.default_rng(8).normal(size=x0.shape))
    r1 = residuals(x[None])[0]
    j1 = jacobian(x, r1)
    monkeypatch.setattr(views_kernel, 'AVAILABLE', False)
    r0 = residuals(x[None])[0]
    j0 = jacobian(x, r0)
    assert r1.shape == r0.shape and j1.shape == j0.shape and j0.shape[0] > 400
    assert float((r1 - r0).abs().max()) < 1e-10 and float(r0.abs().max()) > 0.1
    assert float((j1 - j0).abs().max()) < 1e-12 * float(j0.abs().max())
