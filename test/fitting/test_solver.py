"""Levenberg-Marquardt (fitting.solver) on problems with known minima."""

import torch

from mirror_pose_ros.fitting.solver import LevenbergMarquardt, levenberg_marquardt


def _rosenbrock(x):
    """Residuals (B, 2) of Rosenbrock's function: minimum 0 at (1, 1)."""
    return torch.stack([10.0 * (x[:, 1] - x[:, 0] ** 2), 1.0 - x[:, 0]], dim=1)


def _curve(x):
    """Fit y = a exp(b t) + c to exact samples of a=2, b=-1.5, c=0.5. (B, 3) -> (B, 20)."""
    t = torch.linspace(0, 3, 20, dtype=torch.float64)
    y = 2.0 * torch.exp(-1.5 * t) + 0.5
    return x[:, :1] * torch.exp(x[:, 1:2] * t) + x[:, 2:3] - y


def test_lm_finds_the_rosenbrock_minimum():
    x, cost, _ = levenberg_marquardt(_rosenbrock, torch.tensor([-1.2, 1.0],
                                                               dtype=torch.float64), 100)
    assert torch.allclose(x, torch.tensor([1.0, 1.0], dtype=torch.float64), atol=1e-6)
    assert cost < 1e-12


def test_broyden_updates_reach_the_same_minimum_with_fewer_jacobians():
    x0 = torch.tensor([1.0, -1.0, 0.0], dtype=torch.float64)
    plain = LevenbergMarquardt(_curve, x0)
    quasi = LevenbergMarquardt(_curve, x0, broyden=True)
    jacobians = {}
    for name, lm in (('plain', plain), ('quasi', quasi)):
        count = 0
        real = lm._jacobian

        def counted(real=real):
            nonlocal count
            count += 1
            return real()
        lm._jacobian = counted
        for _ in range(60):
            if lm.step():
                break
        jacobians[name] = count
    truth = torch.tensor([2.0, -1.5, 0.5], dtype=torch.float64)
    assert torch.allclose(plain.x, truth, atol=1e-5)
    assert torch.allclose(quasi.x, truth, atol=1e-4)
    # plain: one Jacobian a step; Broyden: fresh ones only when the updated model fails
    assert jacobians['plain'] == plain.steps
    assert jacobians['quasi'] < jacobians['plain']


def test_rows_solver_takes_the_steps_of_one_problem_at_a_time():
    """Three problems in lockstep (Rosenbrock from two starts, one from its minimum) end
    where each ends alone, with the same evaluation count, in fewer calls."""
    from mirror_pose_ros.fitting.solver import levenberg_marquardt_rows
    x0 = torch.tensor([[-1.2, 1.0], [2.0, -1.0], [1.0, 1.0]], dtype=torch.float64)
    calls = []

    def rows_fn(x, rows):
        calls.append(len(rows))
        return _rosenbrock(x)
    x, costs, evals = levenberg_marquardt_rows(rows_fn, x0, 100)
    alone = [levenberg_marquardt(_rosenbrock, x0[i], 100) for i in range(3)]
    for i, (xi, ci, _) in enumerate(alone):
        assert torch.allclose(x[i], xi, atol=1e-12) and abs(costs[i] - ci) < 1e-12
    assert torch.allclose(x[:2], torch.ones(2, 2, dtype=torch.float64), atol=1e-6)
    assert evals == sum(e for _, _, e in alone)
    assert len(calls) < 0.8 * evals  # 65 calls for 86 evaluations (deterministic)
