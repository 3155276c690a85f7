"""Levenberg-Marquardt on stacked residuals, with a forward-difference Jacobian taken in
one batched evaluation (no autograd): for P parameters the residual function is called
once on a batch of P + 1 points. float64 throughout, so the differences are accurate.
"""

import math

import torch


def levenberg_marquardt(residual_fn, x0, iters, lam=1e-3, rel_tol=1e-7, max_lam=1e8,
                        jacobian_fn=None):
    """Minimize ||r(x)||^2.

    Args:
        residual_fn: (B, P) float64 -> (B, M) residuals, one row per point.
        x0: (P,) start; iters: maximum accepted-or-rejected steps.
        jacobian_fn: optional (x (P,), r (M,)) -> (M, P) Jacobian, for problems whose
            structure allows a cheaper one (default: P forward differences in one batch).
    Returns:
        x (P,), final cost, evaluations (rows of residual_fn computed / (P + 1) counts 1).
    """
    x = x0.clone()
    p = x.numel()
    r = residual_fn(x[None])[0]
    cost = float(r @ r)
    evaluations = 1
    if not math.isfinite(cost):
        return x, cost, evaluations
    for _ in range(iters):
        if jacobian_fn is None:
            h = 1e-6 * (1.0 + x.abs())
            batch = x[None].repeat(p, 1) + torch.diag(h)
            jac = ((residual_fn(batch) - r[None]) / h[:, None]).T  # (M, P)
        else:
            jac = jacobian_fn(x, r)
        evaluations += 1
        a = jac.T @ jac
        g = jac.T @ r
        improved = False
        while lam < max_lam:
            damping = lam * (torch.diagonal(a) + 1e-6)
            try:
                step = torch.linalg.solve(a + torch.diag(damping), -g)
            except RuntimeError:
                lam *= 10.0
                continue
            cand = x + step
            r_new = residual_fn(cand[None])[0]
            evaluations += 1
            c_new = float(r_new @ r_new)
            if math.isfinite(c_new) and c_new < cost:
                rel = (cost - c_new) / max(cost, 1e-12)
                x, r, cost = cand, r_new, c_new
                lam = max(lam / 3.0, 1e-9)
                improved = True
                break
            lam *= 4.0
        if not improved or rel < rel_tol:
            break
    return x, cost, evaluations
