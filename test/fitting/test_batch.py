"""Several bodies' warm solves as the rows of one stacked problem (fitting/batch.py,
fast.Problem.stack, lm.levenberg_marquardt_rows): each row ends where its own solve does."""

import numpy as np
import pytest
import torch

from mirror_pose_ros.fitting import fast, lm
from mirror_pose_ros.fitting.batch import fit_frames
from mirror_pose_ros.fitting.fitter import MirrorFitter, observations_from_scene
from mirror_pose_ros.synth.scene import make_scene
from mirror_pose_ros.types import Camera, Observation


def _stream(body_model, seed, motion, frames=8):
    scene = make_scene(body_model, np.random.default_rng(seed), frames=frames, motion=motion)
    return scene, observations_from_scene(scene)


@pytest.fixture(scope='module')
def bodies(body_model):
    """Three fitters some frames into three clips (one camera: the first clip's)."""
    out = []
    scene0 = None
    for seed, motion in ((1, 'squat'), (2, 'lunge'), (5, 'squat')):
        scene, obs = _stream(body_model, seed, motion)
        scene0 = scene0 or scene
        fitter = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                              normal_prior=scene.plane_normal)
        for o in obs[:5]:
            fitter.fit_frame(o, fitter.previous_state)
        out.append((fitter, obs))
    return out


def _warm_problems(bodies, frame=5):
    problems = []
    for fitter, obs in bodies:
        stage = fitter.config['stages']['reflect_warm'][0]
        prev = fitter.previous_state
        rng = np.random.default_rng(len(problems))  # a warm start off the solution
        start = {k: v + 0.02 * torch.as_tensor(rng.normal(size=v.shape), dtype=v.dtype)
                 for k, v in prev.items()}
        problems.append(fast.Problem(fitter, fitter.form, stage, stage['params'],
                                     fast.state_row(start), fitter._data(obs[frame]), 0,
                                     prev))
    return problems


def test_stacked_rows_are_each_problems_own(bodies):
    problems = _warm_problems(bodies)
    stacked = fast.Problem.stack(problems)
    assert stacked.rows == 3
    x = stacked.x0_rows()
    r, a, g = stacked.normal_equations_rows(x)
    for i, p in enumerate(problems):
        r1, a1, g1 = p.normal_equations(p.x0())
        assert np.abs(r[i] - r1).max() < 1e-12
        assert np.abs(a[i] - a1).max() < 1e-9 * np.abs(a1).max()
        assert np.abs(g[i] - g1).max() < 1e-9 * np.abs(g1).max()
    r2, jac = stacked.evaluate_rows(x, True)
    assert np.allclose(r2, r) and np.allclose(jac[1].T @ jac[1], a[1], rtol=1e-10, atol=1e-6)


def test_lockstep_solve_ends_where_each_row_alone_does(bodies):
    """Rows that stop at different steps (different starts and data) still end at their
    own solve's point, with its count of evaluations."""
    problems = _warm_problems(bodies)
    stacked = fast.Problem.stack(problems)
    x, costs, evaluations = lm.levenberg_marquardt_rows(stacked, stacked.x0_rows(), 6,
                                                        rel_tol=1e-4)
    alone = [lm.levenberg_marquardt(p, p.x0(), 6, rel_tol=1e-4) for p in problems]
    for i, (x1, c1, n1) in enumerate(alone):
        assert np.abs(x[i] - x1).max() < 1e-9
        assert abs(costs[i] - c1) < 1e-9 * c1 and evaluations[i] == n1
        assert np.allclose(stacked.final_r[i], problems[i].final_r)
    assert len(set(int(n) for n in evaluations)) > 1  # (they did stop apart)


def test_problems_of_different_terms_are_not_stacked(bodies):
    problems = _warm_problems(bodies)
    other = bodies[0][0]
    stage = other.config['stages']['reflect'][0]  # the root-plane stage: other params
    cold = fast.Problem(other, other.form, stage, stage['params'],
                        fast.state_row(other.previous_state), other._data(bodies[0][1][5]),
                        0, None)
    with pytest.raises(ValueError):
        fast.Problem.stack([problems[0], cold])


def test_fit_frames_equals_fitting_each_alone(body_model, monkeypatch):
    """Three streams fitted frame by frame alone and together: the same bodies; a body
    with too few keypoints gets its ValueError and the others are fitted."""
    stacked_rows = []
    solve = lm.levenberg_marquardt_rows

    def counted(problem, *args, **kwargs):
        stacked_rows.append(problem.rows)
        return solve(problem, *args, **kwargs)
    monkeypatch.setattr(lm, 'levenberg_marquardt_rows', counted)
    streams = [_stream(body_model, seed, motion, frames=6)
               for seed, motion in ((3, 'squat'), (4, 'lunge'), (6, 'squat'))]
    cam = Camera(streams[0][0].K)
    alone = [MirrorFitter(body_model, cam, 'reflect') for _ in streams]
    together = [MirrorFitter(body_model, cam, 'reflect') for _ in streams]
    worst = 0.0
    for t in range(6):
        frame = [obs[t] for _, obs in streams]
        expected = [f.fit_frame(o, f.previous_state) for f, o in zip(alone, frame)]
        got = fit_frames([(f, o, f.previous_state) for f, o in zip(together, frame)])
        for e, g in zip(expected, got):
            worst = max(worst, float(np.abs(e.keypoints - g.keypoints).max()))
            assert e.iterations == g.iterations
        if t == 0:
            # a cold start alone sets how long the stream's cold starts take (the live
            # gate's budget); a stacked one's time is its share of the solves: it does not
            assert all(f.cold_ms != 50.0 for f in alone)
            assert all(f.cold_ms == 50.0 for f in together)
    assert worst < 1e-9
    # frame 0: the three cold starts' three stages (root-plane, pose, shape), each as one
    # solve of three rows; frames 1-5: the three warm solves as one
    assert stacked_rows == [3] * (3 + 5)
    blank = Observation(real=np.zeros((25, 3)), mirror=np.zeros((25, 3)),
                        image_size=frame[0].image_size)
    got = fit_frames([(together[0], blank, together[0].previous_state),
                      (together[1], frame[1], together[1].previous_state)])
    again = alone[1].fit_frame(frame[1], alone[1].previous_state)
    assert isinstance(got[0], ValueError) and 'at least 4' in str(got[0])
    assert np.abs(got[1].keypoints - again.keypoints).max() < 1e-9


def test_a_stage_of_several_hypotheses_is_each_row_alone(bodies):
    """A cold start's hypotheses (rows of one state) solved in lockstep: each row as when
    solved as a state of its own."""
    fitter, obs = bodies[1]
    stage = fitter.config['stages']['reflect'][1]  # the pose stage: 10 steps
    rng = np.random.default_rng(3)
    rows = [{k: v + 0.05 * torch.as_tensor(rng.normal(size=v.shape), dtype=v.dtype)
             for k, v in fitter.previous_state.items()} for _ in range(3)]
    data = fitter._data(obs[6])
    state = {k: torch.cat([r[k] for r in rows]) for k in rows[0]}
    together = fitter._run_stage(state, data, stage, None, per_row=True)
    alone = 0
    for i, r in enumerate(rows):
        alone += fitter._run_stage(r, data, stage, None)
        for k in r:
            assert torch.allclose(state[k][i].double(), r[k][0].double(), atol=1e-6), k
    assert together == alone


def test_a_row_with_a_stature_stacks_with_rows_without(bodies):
    """A track held to a stature (a scene's, or a known one) and tracks without one in one
    solve: the stature's row is zero for the others, and each row ends as alone."""
    fitter = bodies[0][0]
    saved = fitter.height
    fitter.height = 1.62
    try:
        problems = _warm_problems(bodies)
    finally:
        fitter.height = saved
    assert problems[0].height is not None and problems[1].height is None
    stacked = fast.Problem.stack(problems)
    assert list(stacked.height_w[1:]) == [0.0, 0.0]
    x, costs, evaluations = lm.levenberg_marquardt_rows(stacked, stacked.x0_rows(), 6,
                                                        rel_tol=1e-4)
    for i, p in enumerate(problems):
        x1, c1, n1 = lm.levenberg_marquardt(p, p.x0(), 6, rel_tol=1e-4)
        assert np.abs(x[i] - x1).max() < 1e-9 and evaluations[i] == n1
        assert abs(costs[i] - c1) < 1e-9 * c1
