"""Several bodies' frames fitted together: each fitter's frame is begun and ended on its
own (:meth:`~.fitter.MirrorFitter.begin_frame`, :meth:`~.fitter.MirrorFitter.end_frame`);
between, each frame's stages (a warm frame's one, or a cold start's after its own
triangulation and inverse kinematics) run stage by stage, the bodies at the same stage
as the rows of one stacked problem (:meth:`~.fast.Problem.stack`,
:func:`~.lm.levenberg_marquardt_rows`): a solve is numpy calls on arrays of one row, and
B rows cost about what one does. Each body ends where its own
:meth:`~.fitter.MirrorFitter.fit_frame` would (to rounding: the same steps, damping and
stopping row by row).
"""

import time
from typing import List, Sequence, Tuple, Union

from mirror_pose_ros.fitting import fast, lm
from mirror_pose_ros.types import FitResult, Observation


def fit_frames(jobs: Sequence[Tuple[object, Observation, object]]
               ) -> List[Union[FitResult, ValueError]]:
    """Fit one frame of several bodies.

    Args:
        jobs: (fitter, observation, previous state or None) per body; each fitter at
            most once.
    Returns:
        per job, its FitResult, or the ValueError its fit raised (too few keypoints).
    """
    out: list = [None] * len(jobs)
    frames, plans = {}, {}
    for k, (fitter, obs, previous) in enumerate(jobs):
        try:
            frame = fitter.begin_frame(obs, previous)
            t0 = time.perf_counter()
            plan = fitter.frame_plan(frame)  # (a cold start's own part runs here)
        except ValueError as exc:
            out[k] = exc
            continue
        frame.spent += time.perf_counter() - t0
        frames[k] = frame
        if plan is not None:
            plans[k] = plan
    step = 0
    while any(step < len(plan.stages) for plan in plans.values()):
        _run_stage(jobs, frames, plans, step)
        step += 1
    for k, plan in plans.items():
        jobs[k][0].finish_plan(frames[k], plan)
    for k, frame in frames.items():
        fitter = jobs[k][0]
        try:
            if frame.solved is None:
                fitter.solve_frame(frame)
            out[k] = fitter.end_frame(frame)
        except ValueError as exc:
            out[k] = exc
    return out


def _run_stage(jobs, frames, plans, step):
    """Stage ``step`` of every plan that has one: the problems of one stage signature
    (and schedule) stacked, each body's share of the solve added to its time."""
    groups = {}
    for k, plan in plans.items():
        if step >= len(plan.stages):
            continue
        stage = plan.stages[step]
        t0 = time.perf_counter()
        problem = jobs[k][0].stage_problem(plan, stage, frames[k].data)
        frames[k].spent += time.perf_counter() - t0
        if problem is not None:
            key = (problem.signature, int(stage['iters']), float(stage.get('rel_tol', 1e-7)))
            groups.setdefault(key, []).append((k, stage, problem))
    for (_, iters, rel_tol), group in groups.items():
        t0 = time.perf_counter()
        if len(group) == 1:  # (alone: the one-row loop, as fit_frame runs it)
            problem = group[0][2]
            x, cost, n = lm.levenberg_marquardt(problem, problem.x0(), iters, rel_tol=rel_tol)
            x, costs, evaluations, residuals = x[None], [cost], [n], problem.final_r[None]
        else:
            problem = fast.Problem.stack([p for _, _, p in group])
            x, costs, evaluations = lm.levenberg_marquardt_rows(problem, problem.x0_rows(),
                                                                iters, rel_tol=rel_tol)
            residuals = problem.final_r
        share = (time.perf_counter() - t0) / len(group)
        for row, (k, stage, _) in enumerate(group):
            t1 = time.perf_counter()
            jobs[k][0].keep_stage_row(plans[k], stage, problem, row, x[row], float(costs[row]),
                                      evaluations[row], residuals[row])
            frames[k].spent += share + time.perf_counter() - t1
            frames[k].shared |= len(group) > 1
