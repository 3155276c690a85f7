"""Levenberg-Marquardt on stacked residuals, with a forward-difference Jacobian taken in
one batched evaluation (no autograd): for P parameters the residual function is called
once on a batch of P + 1 points. float64 throughout, so the differences are accurate.
"""

import math

import torch


class LevenbergMarquardt:
    """Minimize ||r(x)||^2 one step at a time (a long solve can be spread over frames).

    Args:
        residual_fn: (B, P) float64 -> (B, M) residuals, one row per point.
        x0: (P,) start.
        jacobian_fn: optional (x (P,), r (M,)) -> (M, P) Jacobian, for problems whose
            structure allows a cheaper one (default: P forward differences in one batch).
        broyden: after the first step, update the Jacobian with Broyden's rank-one formula
            J += (r_new - r - J s) s^T / (s^T s) instead of differencing it again; a fresh
            one is taken when a step with the updated Jacobian fails. For warm starts, where
            the first Jacobian is already a good model: most steps then cost one evaluation.
    Attributes: x (P,), cost, evaluations (rows of residual_fn computed / (P + 1) count
    1), steps taken, done (converged, stuck, or non-finite).
    """

    def __init__(self, residual_fn, x0, lam=1e-3, rel_tol=1e-7, max_lam=1e8,
                 jacobian_fn=None, broyden=False):
        self.residual_fn, self.jacobian_fn = residual_fn, jacobian_fn
        self.broyden, self.jac = broyden, None
        self.lam, self.rel_tol, self.max_lam = lam, rel_tol, max_lam
        self.x = x0.clone()
        self.r = residual_fn(self.x[None])[0]
        self.cost = float(self.r @ self.r)
        self.evaluations = 1
        self.steps = 0
        self.done = not math.isfinite(self.cost)

    def step(self):
        """One accepted step (or give up). Returns ``done``."""
        if self.done:
            return True
        self.steps += 1
        fresh = self.jac is None or not self.broyden
        if fresh:
            self.jac = self._jacobian()
        while True:
            accepted = self._damped_steps(self.jac, give_up_after=None if fresh else 2)
            if accepted is not None or fresh:
                break
            self.jac, fresh = self._jacobian(), True  # the updated model failed: a new one
        if accepted is None:
            self.done = True
            return True
        step, r_new = accepted
        if self.broyden:
            u = r_new - self.r - self.jac @ step
            self.jac = self.jac + torch.outer(u, step) / max(float(step @ step), 1e-300)
        rel = (self.cost - float(r_new @ r_new)) / max(self.cost, 1e-12)
        self.x, self.r, self.cost = self.x + step, r_new, float(r_new @ r_new)
        self.lam = max(self.lam / 3.0, 1e-9)
        self.done = rel < self.rel_tol
        return self.done

    def _jacobian(self):
        x, r = self.x, self.r
        self.evaluations += 1
        if self.jacobian_fn is not None:
            return self.jacobian_fn(x, r)
        h = 1e-6 * (1.0 + x.abs())
        batch = x[None].repeat(x.numel(), 1) + torch.diag(h)
        return ((self.residual_fn(batch) - r[None]) / h[:, None]).T  # (M, P)

    def _damped_steps(self, jac, give_up_after=None):
        """Raise the damping until a step lowers the cost. Returns (step, r_new) or None
        (None also after ``give_up_after`` failed tries)."""
        a = jac.T @ jac
        g = jac.T @ self.r
        tries = 0
        while self.lam < self.max_lam:
            damping = self.lam * (torch.diagonal(a) + 1e-6)
            try:
                step = torch.linalg.solve(a + torch.diag(damping), -g)
            except RuntimeError:
                self.lam *= 10.0
                continue
            r_new = self.residual_fn((self.x + step)[None])[0]
            self.evaluations += 1
            c_new = float(r_new @ r_new)
            if math.isfinite(c_new) and c_new < self.cost:
                return step, r_new
            self.lam *= 4.0
            tries += 1
            if give_up_after is not None and tries >= give_up_after:
                return None
        return None


def levenberg_marquardt(residual_fn, x0, iters, lam=1e-3, rel_tol=1e-7, max_lam=1e8,
                        jacobian_fn=None, broyden=False):
    """Minimize ||r(x)||^2 with at most ``iters`` steps (see :class:`LevenbergMarquardt`).

    Returns:
        x (P,), final cost, evaluations.
    """
    lm = LevenbergMarquardt(residual_fn, x0, lam, rel_tol, max_lam, jacobian_fn, broyden)
    for _ in range(iters):
        if lm.step():
            break
    return lm.x, lm.cost, lm.evaluations


def levenberg_marquardt_rows(residual_fn, x0, iters, lam=1e-3, rel_tol=1e-7, max_lam=1e8):
    """R independent problems of one kind (root hypotheses), solved in lockstep: each is
    the plain :func:`levenberg_marquardt` (own damping, own stopping), but every Jacobian
    and every trial step of all the problems still running is one call of ``residual_fn``.
    At these sizes a model forward costs about the same for 76 rows as for 152, so two
    hypotheses cost little more than one.

    Args:
        residual_fn: (x (N, P) float64, rows (N,) long: the problem of each row) ->
            (N, M) residuals.
        x0: (R, P) starts.
        iters: at most this many accepted steps per problem.
    Returns:
        x (R, P), costs (R,), evaluations (the sum over problems of what
        :func:`levenberg_marquardt` would count for each).
    """
    x = x0.clone()
    n_rows, p = x.shape
    all_rows = torch.arange(n_rows)
    r = residual_fn(x, all_rows)
    cost = (r * r).sum(1)
    lam = torch.full((n_rows,), float(lam), dtype=x.dtype)
    active = torch.isfinite(cost)
    evaluations = n_rows
    eye = torch.eye(p, dtype=x.dtype)
    for _ in range(iters):
        idx = active.nonzero()[:, 0]
        if len(idx) == 0:
            break
        xa, ra = x[idx], r[idx]
        h = 1e-6 * (1.0 + xa.abs())                                   # (A, P)
        batch = xa[:, None, :] + h[:, None, :] * eye                  # (A, P, P)
        fr = residual_fn(batch.reshape(-1, p), idx.repeat_interleave(p))
        jac = ((fr.reshape(len(idx), p, -1) - ra[:, None]) / h[..., None]).transpose(1, 2)
        evaluations += len(idx)
        a = jac.transpose(1, 2) @ jac                                 # (A, P, P)
        g = (jac.transpose(1, 2) @ ra[..., None])[..., 0]             # (A, P)
        pending = torch.ones(len(idx), dtype=torch.bool)
        while pending.any():
            k = pending.nonzero()[:, 0]
            rows = idx[k]
            give_up = lam[rows] >= max_lam
            if give_up.any():
                active[rows[give_up]] = False
                pending[k[give_up]] = False
                continue
            diag = torch.diagonal(a[k], dim1=1, dim2=2)
            system = a[k] + torch.diag_embed(lam[rows, None] * (diag + 1e-6))
            step, info = torch.linalg.solve_ex(system, -g[k])
            singular = info != 0
            lam[rows[singular]] *= 10.0
            ok_k, ok_rows = k[~singular], rows[~singular]
            if len(ok_k) == 0:
                continue
            r_new = residual_fn(x[ok_rows] + step[~singular], ok_rows)
            evaluations += len(ok_rows)
            c_new = (r_new * r_new).sum(1)
            better = torch.isfinite(c_new) & (c_new < cost[ok_rows])
            lam[ok_rows[~better]] *= 4.0
            rows_b = ok_rows[better]
            rel = (cost[rows_b] - c_new[better]) / cost[rows_b].clamp_min(1e-12)
            x[rows_b] = x[rows_b] + step[~singular][better]
            r[rows_b], cost[rows_b] = r_new[better], c_new[better]
            lam[rows_b] = (lam[rows_b] / 3.0).clamp_min(1e-9)
            active[rows_b[rel < rel_tol]] = False
            pending[ok_k[better]] = False
    return x, cost, evaluations
