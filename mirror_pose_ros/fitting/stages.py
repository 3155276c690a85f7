"""Stages and their runner, mixed into :class:`~mirror_pose_ros.fitting.fitter.MirrorFitter`.

A stage (config ``stages``, read and checked once by :func:`load_config`) names the
parameters it optimises and its Levenberg-Marquardt budget: ``{name, params: [...], iters,
rel_tol?, broyden?, data3d?, torso_only?}``. A schedule is a list of stages; the fitter
runs ``<family>`` from a cold start, ``<family>_warm`` (or ``_warm_shape``) from the
previous frame, ``reflect_init`` and ``hypotheses`` inside the cold starts.
"""

import copy
import functools
import logging
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import torch
import yaml

from mirror_pose_ros.fitting import fast, lm
from mirror_pose_ros.fitting.formulations import prior_terms
from mirror_pose_ros.fitting.solver import levenberg_marquardt, levenberg_marquardt_rows
from mirror_pose_ros.fitting.state import body_key

LOG = logging.getLogger('mirror_pose_ros.fitting.fitter')
DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / 'config' / 'fitting.yaml'
PARAMS = {'betas', 'global_orient', 'body_pose', 'transl', 'plane', 'mirror_orient',
          'mirror_transl'}
STAGE_KEYS = {'name', 'params', 'iters', 'rel_tol', 'broyden', 'data3d', 'torso_only'}
SCHEDULES = ('reflect_init', 'reflect', 'paper', 'single', 'reflect_warm', 'paper_warm',
             'single_warm', 'reflect_warm_shape', 'paper_warm_shape', 'single_warm_shape',
             'hypotheses')


def check_stages(stages):
    """ValueError naming the schedule and stage when ``stages`` (config ``stages``) is not
    {schedule: [stage, ...]} with every schedule the fitter runs and valid stages."""
    if not isinstance(stages, dict):
        raise ValueError('fitting config: stages must be a mapping of schedules')
    for key in SCHEDULES:
        if not isinstance(stages.get(key), list) or not stages[key]:
            raise ValueError(f'fitting config: stages.{key} must be a non-empty list')
        for i, st in enumerate(stages[key]):
            where = f'fitting config: stages.{key}[{i}]'
            if not isinstance(st, dict) or set(st) - STAGE_KEYS:
                raise ValueError(f'{where}: keys must be among {sorted(STAGE_KEYS)}')
            if not isinstance(st.get('params'), list) or set(st['params']) - PARAMS:
                raise ValueError(f'{where}: params must be a list among {sorted(PARAMS)}')
            if not isinstance(st.get('iters'), int) or st['iters'] < 1:
                raise ValueError(f'{where}: iters must be an integer >= 1')


def load_config(path=None):
    """The fitting configuration (weights, stage schedules) as a dict, its stages checked
    (:func:`check_stages`). A content is parsed and checked once; every call returns a
    copy of its own to change."""
    if path is None:
        # The source tree, else the installed share folder (colcon / ament).
        prefixes = [sys.prefix] + os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
        candidates = [DEFAULT_CONFIG] + [Path(p) / 'share' / 'mirror_pose_ros' / 'config' /
                                         'fitting.yaml' for p in prefixes if p]
        path = next((c for c in candidates if c.is_file()), DEFAULT_CONFIG)
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'fitting configuration {path} not found')
    return copy.deepcopy(_parse_config(path.read_text()))


@functools.lru_cache(maxsize=8)
def _parse_config(text):
    """A configuration's text, parsed and checked once per distinct content."""
    config = yaml.safe_load(text)
    check_stages(config.get('stages'))
    return config


@dataclass
class Plan:
    """A frame's solve, stage by stage: the state (B = 1) and what is left to run."""

    state: dict
    stages: list
    prev: dict = None       # the previous frame's state (temporal terms), None when cold
    evaluations: int = 0


class StageRunner:
    """Runs stage schedules on a state: :meth:`_solve` (a frame), :meth:`_run_stage`."""

    def _solve(self, obs, data, previous):
        """Run the stages from a cold or warm start. Returns state, evaluations, and the
        cost without temporal terms (comparable between cold and warm solutions)."""
        plan = self._start(obs, data, previous)
        for stage in plan.stages:
            plan.evaluations += self._run_stage(plan.state, data, stage, plan.prev)
        return self._solved(plan.state, data, plan.evaluations)

    def _start(self, obs, data, previous):
        """Where a frame's solve starts, as a :class:`Plan`: the warm state (from
        ``previous``) or the cold start's (its own stages run here), and the stages left."""
        if previous is None:
            state, evaluations = self._cold_start(obs, data)
            plan = Plan(state, self.config['stages'][self.form.family], None, evaluations)
        else:
            state, stages = self._warm_plan(previous)
            plan = Plan(state, stages, {k: v.detach() for k, v in previous.items()})
        self._init_pose = state['body_pose'].detach().clone() if \
            self.form.family == 'paper' and previous is None else None
        self._last_fast_cost = None
        return plan

    def _solved(self, state, data, iterations):
        """(state, evaluations, cost) of a solved frame: the cost is the last stage's
        residuals less the temporal ones where the analytic path left them, else the
        objective's."""
        if self._last_fast_cost is not None:
            return state, iterations, self._last_fast_cost
        with torch.no_grad():
            cost, _ = self._objective(state, data, {}, None)
        return state, iterations, float(cost[0])

    def _warm_plan(self, previous):
        """The warm start's state and its stage schedule (a shape frame every
        ``shape_every`` frames where no shape window runs)."""
        shape_frame = self.seq_count % int(self.config.get('shape_every', 1)) == 0 and \
            self._window_config() is None
        stages = self.config['stages'][self.form.family + ('_warm_shape' if shape_frame
                                                           else '_warm')]
        return self._warm_start(previous), stages

    def frame_plan(self, frame):
        """The frame's solve as :meth:`_solve` runs it, for :func:`~.batch.fit_frames` to
        run stage by stage beside other bodies': its :class:`Plan` (:meth:`_start`), then
        :meth:`stage_problem` and :meth:`keep_stage_row` per stage and
        :meth:`finish_plan`. None on the torch path (:meth:`solve_frame` runs it).
        ValueError where the cold start cannot start."""
        if not self._analytic(self.form):
            return None
        return self._start(frame.obs, frame.data, frame.previous)

    def stage_problem(self, plan, stage, data):
        """The plan's ``stage`` as a one-row :class:`~.fast.Problem`, or None where it
        optimises nothing (betas fixed)."""
        names = self._stage_names(stage, plan.state)
        if not names:
            return None
        self._last_fast_cost = None
        return fast.Problem(self, self.form, stage, names, fast.state_row(plan.state), data,
                            0, plan.prev)

    def keep_stage_row(self, plan, stage, problem, row, x, cost, evaluations, r):
        """Row ``row`` of a solved (stacked) stage problem into the plan's state: its
        solution x (P,), cost, evaluations and residuals r (M,)."""
        self._keep_fast(plan.state, stage, problem, 0, x, cost, 1, r,
                        problem.forward_row(row, x))
        plan.evaluations += int(evaluations)

    def finish_plan(self, frame, plan):
        """``frame.solved`` from a plan whose stages have run, as :meth:`_solve` leaves it."""
        frame.solved = self._solved(plan.state, frame.data, plan.evaluations)

    def _warm_start(self, previous):
        """Where a warm frame starts: ``previous`` moved on at constant velocity (config
        ``warm_velocity``, the fraction of the last frame-to-frame change of root rotation,
        translation and pose added; 0 starts from ``previous`` itself). Only when
        ``previous`` is the stream's last state and the one before it has the same beta;
        otherwise (a new beta, a refit, a restart) ``previous`` as is."""
        state = {k: v.detach().clone() for k, v in previous.items()}
        older = getattr(self, '_before_previous', None)
        gain = float(self.config.get('warm_velocity', 1.0))
        if gain == 0 or older is None or previous is not self.previous_state or \
                not torch.equal(older['betas'], previous['betas']):
            return state
        for k in ('global_orient', 'body_pose', 'transl'):
            state[k] = state[k] + gain * (state[k] - older[k])
        return state

    def _run_stage(self, state, data, stage, prev, per_row=False, form=None):
        """One stage: Levenberg-Marquardt over the stage's parameters (float64).

        With ``per_row`` the batch rows of ``state`` are independent problems (hypotheses),
        solved in lockstep (:func:`levenberg_marquardt_rows`: the same steps as one after
        the other, in far fewer model calls).
        """
        names = self._stage_names(stage, state)
        if not names:
            return 0
        form = form or self.form
        if self._analytic(form):
            return self._run_stage_fast(state, data, stage, prev, names, form)
        fixed = {k: v.detach().double() for k, v in state.items()}
        sizes = [fixed[k].shape[1] for k in names]
        x0 = torch.cat([fixed[k] for k in names], dim=1)  # (R, P)

        def residuals(x, rows=None):
            """(N, P) -> (N, M); ``rows``: the problem (batch row of state) of each."""
            st = {k: v.expand(x.shape[0], -1) if rows is None else v[rows]
                  for k, v in fixed.items()}
            for k, part in zip(names, torch.split(x, sizes, dim=1)):
                st[k] = part
            rows_data = data if rows is None else data.take(rows)
            return torch.cat(list(self._residuals(st, rows_data, stage, prev, form).values()),
                             dim=1)
        if per_row:
            x, costs, n = levenberg_marquardt_rows(residuals, x0, int(stage['iters']),
                                                   rel_tol=float(stage.get('rel_tol', 1e-7)))
            keep = torch.isfinite(costs)
        else:
            x, cost, n = levenberg_marquardt(residuals, x0[0], int(stage['iters']),
                                             rel_tol=float(stage.get('rel_tol', 1e-7)),
                                             broyden=bool(stage.get('broyden', False)))
            x, keep = x[None], torch.tensor([math.isfinite(cost)])
        if not keep.all():
            LOG.warning('stage %s: non-finite cost, parameters kept', stage.get('name'))
        for k, part in zip(names, torch.split(x, sizes, dim=1)):
            state[k] = state[k].clone()
            state[k][keep] = part[keep].to(state[k].dtype)
        return n

    def _stage_names(self, stage, state):
        """The stage's parameters that are optimised (betas not while fixed)."""
        return [p for p in stage['params'] if p in state and not (
            p == 'betas' and self.fixed_betas is not None)]

    def _analytic(self, form):
        """Whether stages of ``form`` run on the analytic path (config ``solver``:
        ``analytic``, the default, or ``differences``, the torch forward-difference path)."""
        return self.config.get('solver', 'analytic') == 'analytic' and fast.supports(form)

    def _run_stage_fast(self, state, data, stage, prev, names, form):
        """The stage on the analytic path (:mod:`.fast`), one problem per batch row (several
        rows, a cold start's hypotheses, solved in lockstep)."""
        rows = next(iter(state.values())).shape[0]
        iters, rel_tol = int(stage['iters']), float(stage.get('rel_tol', 1e-7))
        self._last_fast_cost = None
        arrays = {k: v.detach().double().numpy() for k, v in state.items()}
        problems = [fast.Problem(self, form, stage, names,
                                 {k: a[i] for k, a in arrays.items()}, data, i, prev)
                    for i in range(rows)]
        if rows == 1:
            problem = problems[0]
            x, cost, n = lm.levenberg_marquardt(problem, problem.x0(), iters,
                                                rel_tol=rel_tol)
            self._keep_fast(state, stage, problem, 0, x, cost, 1, problem.final_r,
                            problem.forward_row(0, x))
            return n
        # hypotheses (a cold start's root alternatives): in lockstep, each row as alone
        stacked = fast.Problem.stack(problems)
        x, costs, n = lm.levenberg_marquardt_rows(stacked, stacked.x0_rows(), iters,
                                                  rel_tol=rel_tol)
        for i in range(rows):
            self._keep_fast(state, stage, stacked, i, x[i], float(costs[i]), rows, None, None)
        return int(n.sum())

    def _keep_fast(self, state, stage, problem, i, x, cost, rows, r, body):
        """A fast stage's solution x (P,) of row i into ``state``; with one row, the
        solver's body there (``body``: keypoints and joints of its last forward, or None)
        and the cost the frame reports (``r``: the residuals at x)."""
        if not math.isfinite(cost):
            LOG.warning('stage %s: non-finite cost, parameters kept', stage.get('name'))
            return
        for k, sl in problem.slices.items():
            state[k] = state[k].clone()
            state[k][i] = torch.as_tensor(x[sl], dtype=state[k].dtype)
        if rows == 1 and body is not None:
            # the body at the solution, from the solver's own last forward: the result
            # and the checks need not run it again (state.body_key)
            self._solved_body = (body_key(state), body[0], body[1])
        if rows == 1 and not (stage.get('data3d') or stage.get('torso_only')):
            # the cost _solve reports (all terms but the temporal ones), for free
            m = len(r) - problem.temporal_rows
            self._last_fast_cost = float(r[:m] @ r[:m])

    def _objective(self, state, data, stage, prev, form=None):
        """Total cost per batch row (B,) = sum of squared residuals, and the terms' costs
        (None on the analytic path, which gives the total only)."""
        form = form or self.form
        if self._analytic(form):
            rows = next(iter(state.values())).shape[0]
            costs = []
            for i in range(rows):
                problem = fast.Problem(self, form, stage, [], fast.state_row(state, i), data,
                                       i, prev)
                r = problem.evaluate(problem.x0())
                costs.append(float(r @ r))
            return torch.tensor(costs, dtype=torch.float64), None
        terms = self._residuals({k: v.double() for k, v in state.items()}, data, stage, prev,
                                form)
        costs = {k: (v ** 2).sum(-1) for k, v in terms.items()}
        return sum(costs.values()), costs

    def _residuals(self, state, data, stage, prev, form=None):
        """Weighted residuals whose squares sum to the objective; name -> (B, M): the
        formulation's data terms (``form``, default the fitter's), then the shared priors
        (:func:`~mirror_pose_ros.fitting.formulations.prior_terms`)."""
        form = form or self.form
        res = form.data_terms(self, state, data, stage)
        res.update(prior_terms(self, state, prev,
                               self._init_pose if form.family == 'paper' else None))
        return res
