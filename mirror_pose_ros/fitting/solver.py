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
