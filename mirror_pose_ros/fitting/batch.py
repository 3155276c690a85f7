"""Several bodies' frames fitted together: each fitter's frame is begun and ended on its
own (:meth:`~.fitter.MirrorFitter.begin_frame`, :meth:`~.fitter.MirrorFitter.end_frame`),
and the warm solves between, one Levenberg-Marquardt stage each, run as the rows of one
stacked problem (:meth:`~.fast.Problem.stack`, :func:`~.lm.levenberg_marquardt_rows`):
a warm frame's solve is ~2 ms of numpy calls on arrays of one row, and B rows cost about
what one does. Each body ends where its own :meth:`~.fitter.MirrorFitter.fit_frame`
would (to rounding: the same steps, damping and stopping row by row); cold starts and
frames of other schedules are solved one by one.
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
    frames = {}
    for k, (fitter, obs, previous) in enumerate(jobs):
        try:
            frames[k] = fitter.begin_frame(obs, previous)
        except ValueError as exc:
            out[k] = exc
    groups = {}  # stage signature -> [(job index, state, stage, problem)]
    for k, frame in frames.items():
        t0 = time.perf_counter()
        warm = jobs[k][0].warm_problem(frame)
        frame.spent += time.perf_counter() - t0
        if warm is not None:
            groups.setdefault(warm[2].signature, []).append((k, *warm))
    for group in groups.values():
        if len(group) < 2:
            continue  # (alone: solved as fit_frame does, below)
        t0 = time.perf_counter()
        stage = group[0][2]
        stacked = fast.Problem.stack([problem for _, _, _, problem in group])
        x, costs, evaluations = lm.levenberg_marquardt_rows(
            stacked, stacked.x0_rows(), int(stage['iters']),
            rel_tol=float(stage.get('rel_tol', 1e-7)))
        share = (time.perf_counter() - t0) / len(group)
        for row, (k, state, stage, _) in enumerate(group):
            frame = frames[k]
            t1 = time.perf_counter()
            jobs[k][0].keep_warm_solution(frame, state, stage, stacked, row, x[row],
                                          float(costs[row]), evaluations[row])
            frame.spent += share + time.perf_counter() - t1
    for k, frame in frames.items():
        fitter = jobs[k][0]
        try:
            if frame.solved is None:
                fitter.solve_frame(frame)
            out[k] = fitter.end_frame(frame)
        except ValueError as exc:
            out[k] = exc
    return out
