"""The Levenberg-Marquardt loops of the analytic path (:mod:`.fast`): one problem, and the
rows of a stacked :class:`~.fast.Problem` in lockstep (a frame's bodies,
:mod:`.batch`).

Shapes: x (P,) one problem's parameters, (B, P) one row per body.
"""

import math

import numpy as np

from mirror_pose_ros.fitting import views_kernel


def damped_step(a, g, lam, diag):
    """The step h of (a + diag(lam * diag)) h = -g for each row (a (B, P, P), g, diag
    (B, P), lam (B,)): h (B, P) and ok (B,) (False: singular, no step). By the compiled
    Cholesky where numba is (:func:`.views_kernel.damped_solve`), else np.linalg.solve
    (rows that fail it solved one by one)."""
    if views_kernel.AVAILABLE:
        return views_kernel.damped_solve(a, g, lam, diag)
    damped = a.copy()
    idx = np.arange(a.shape[1])
    damped[:, idx, idx] += lam[:, None] * diag
    ok = np.ones(len(a), dtype=bool)
    try:
        return np.linalg.solve(damped, -g[..., None])[..., 0], ok
    except np.linalg.LinAlgError:
        step = np.zeros(g.shape)
        for k in range(len(a)):
            try:
                step[k] = np.linalg.solve(damped[k], -g[k])
            except np.linalg.LinAlgError:
                ok[k] = False
        return step, ok


def levenberg_marquardt(problem, x0, iters, lam=1e-3, rel_tol=1e-7, max_lam=1e8):
    """Minimize ||r(x)||^2 of a :class:`~.fast.Problem` (the steps and damping of
    :class:`~mirror_pose_ros.fitting.solver.LevenbergMarquardt`, with the analytic
    Jacobian: a trial point's Jacobian is taken with its residuals, so an accepted step
    costs one evaluation). Stops after ``iters`` accepted steps, when a step lowers the
    cost by less than ``rel_tol`` of it, when the linear model predicts less than that for
    the next step (without evaluating it), or when no damping lowers it.

    Returns:
        x (P,), cost, evaluations; the residuals at x are left in ``problem.final_r``.
    """
    x = np.array(x0, dtype=np.float64)
    last_accepted = True
    r, a, g = problem.normal_equations(x)
    cost = float(r @ r)
    evaluations = 1
    problem.final_r = r
    if not math.isfinite(cost):
        return x, cost, evaluations
    for it in range(iters):
        # The last step's Jacobian would never be used: its residuals alone (the same
        # result, ~half an evaluation less: a warm frame's 3 evaluations -> 2.5)
        last = it == iters - 1
        diag = (np.diagonal(a) + 1e-6)[None]
        accepted = False
        while lam < max_lam:
            step, ok = damped_step(a[None], g[None], np.array([lam]), diag)
            if not ok[0]:
                lam *= 10.0
                continue
            step = step[0]
            # The linear model's decrease -2 g.h - h^T A h: below rel_tol of the cost, the
            # step is not worth an evaluation (a converged warm frame stops here).
            predicted = -2.0 * float(g @ step) - float(step @ a @ step)
            if predicted < rel_tol * cost:
                return x, cost, evaluations
            # After an accepted step the next is likely accepted too: its residuals and
            # normal equations in one go; after a rejection, the residuals first (the
            # forward is kept for the normal equations if it is accepted).
            trial = x + step
            if last_accepted and not last:
                r_new, a_new, g_new = problem.normal_equations(trial)
            else:
                r_new = a_new = g_new = problem.evaluate(trial)
            evaluations += 1
            c_new = float(r_new @ r_new)
            if math.isfinite(c_new) and c_new < cost:
                if last:
                    problem.final_r = r_new
                    return trial, c_new, evaluations
                if a_new is r_new:
                    r_new, a_new, g_new = problem.normal_equations(trial)
                accepted = last_accepted = True
                break
            last_accepted = False
            lam *= 4.0
        if not accepted:
            break
        rel = (cost - c_new) / max(cost, 1e-12)
        lam = max(lam / 3.0, 1e-9)
        x, r, a, g, cost = x + step, r_new, a_new, g_new, c_new
        problem.final_r = r
        if rel < rel_tol:
            break
    return x, cost, evaluations


def levenberg_marquardt_rows(problem, x0, iters, lam=1e-3, rel_tol=1e-7, max_lam=1e8):
    """:func:`levenberg_marquardt` on each row of a stacked :class:`~.fast.Problem`, in lockstep:
    every round each unfinished row takes the step (or the damped retry) the one-row loop
    would take next, and all rows are evaluated in one call. Each row's steps, damping
    and stopping are the one-row loop's, so each row ends where it alone would (to
    rounding). A finished row is evaluated at its solution in later rounds (no cheaper
    than leaving it out here, where a call's cost is its overhead).

    Args:
        x0: (B, P). Returns x (B, P), costs (B,), evaluations (B,) (as the one-row loop
        counts them); the residuals at x are left in ``problem.final_r`` (B, M).
    """
    x = np.array(x0, dtype=np.float64)
    b, p = x.shape
    r, a, g = problem.normal_equations_rows(x)
    cost = np.einsum('bm,bm->b', r, r)
    evaluations = np.ones(b, dtype=np.int64)
    lam = np.full(b, float(lam))
    steps = np.zeros(b, dtype=np.int64)
    active = np.isfinite(cost)
    if iters <= 0:
        active[:] = False
    diag = np.diagonal(a, axis1=1, axis2=2) + 1e-6
    while active.any():
        rows = np.flatnonzero(active)
        step = np.zeros((b, p))
        step[rows], solved = damped_step(a[rows], g[rows], lam[rows], diag[rows])
        failed = rows[~solved]
        lam[failed] *= 10.0
        active[failed[lam[failed] >= max_lam]] = False
        rows = rows[solved]
        sr = step[rows]
        # (h^T A h as h . (A h): a batched matmul, 5x a three-operand einsum's speed)
        predicted = -2.0 * np.einsum('bp,bp->b', g[rows], sr) - \
            np.einsum('bp,bp->b', sr, np.matmul(a[rows], sr[..., None])[..., 0])
        small = predicted < rel_tol * cost[rows]
        active[rows[small]] = False
        rows = rows[~small]
        if not len(rows):
            continue
        trial = x.copy()
        trial[rows] += step[rows]
        if np.all(steps[rows] == iters - 1):
            # every row's last step: its Jacobian would never be used (an accepted row is
            # done, a rejected one retries from the normal equations it has)
            r_new, a_new, g_new = problem.evaluate_rows(trial), a, g
        else:
            r_new, a_new, g_new = problem.normal_equations_rows(trial)
        evaluations[rows] += 1
        c_new = np.einsum('bm,bm->b', r_new, r_new)[rows]
        ok = np.isfinite(c_new) & (c_new < cost[rows])
        good, bad = rows[ok], rows[~ok]
        rel = (cost[good] - c_new[ok]) / np.maximum(cost[good], 1e-12)
        x[good], r[good], a[good], g[good] = trial[good], r_new[good], a_new[good], g_new[good]
        cost[good] = c_new[ok]
        diag[good] = np.diagonal(a[good], axis1=1, axis2=2) + 1e-6
        lam[good] = np.maximum(lam[good] / 3.0, 1e-9)
        steps[good] += 1
        active[good[(steps[good] >= iters) | (rel < rel_tol)]] = False
        lam[bad] *= 4.0
        active[bad[lam[bad] >= max_lam]] = False
    problem.final_r = r
    return x, cost, evaluations

