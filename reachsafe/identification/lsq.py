"""Projected Levenberg-Marquardt for output-error fits with one initial state per trajectory.

The unknowns are the shared parameters q (bounded) and one initial state x0_i per trajectory. Each
trajectory's residuals depend on q and its own x0_i only, so the normal equations are block-arrowhead: the
x0 blocks are eliminated by their Schur complements and only a (len(q) x len(q)) system is solved per step.
"""

import numpy as np

MAX_ITERATIONS = 30
STALL = (3, 3e-5)
"""A fit stops when its last 3 steps together lowered the cost by less than this relative amount: it is
crawling along a flat valley (the shape parameters of an effect at zero size), gaining less than a BIC unit
on logs of 10^4 or more residuals."""


def levenberg_marquardt(cost, linearised, q, x0, lo, hi, iterations: int = MAX_ITERATIONS):
    """Minimise ``cost(q, x0)`` (sum of squared residuals) over q in [lo, hi] and x0 (n, n_x).

    ``linearised(q, x0) -> (r (n, m), jq (n, m, >= len(q)), jx (n, m, n_x))``: the residuals of each trajectory
    and their Jacobians with respect to q (the first len(q) columns are used) and to its initial state.
    At most ``iterations`` steps. Returns ``(q, x0, cost, status)``: status "converged" (a step lowered the cost
    by less than 1e-8 of it), "stalled" (``STALL``), "no descent" (no damping finds a lower cost: a minimum to
    the cost's precision), "diverged" (a non-finite cost) or "iteration limit" (stopped before any of these:
    not converged)."""
    nq, n_x = len(q), x0.shape[1]
    value, damping = cost(q, x0), 1e-3
    if not np.isfinite(value):
        return q, x0, value, "diverged"
    history = [value]
    for _ in range(iterations):
        r, jq, jx = linearised(q, x0)
        jq = np.ascontiguousarray(jq[:, :, :nq])
        jqT, jxT = jq.transpose(0, 2, 1), jx.transpose(0, 2, 1)  # matrix products (BLAS), not einsum: these
        A, B, D = np.sum(jqT @ jq, axis=0), jqT @ jx, jxT @ jx  # are most of a step's time outside the simulation
        gq, gx = np.sum(jqT @ r[:, :, None], axis=0)[:, 0], (jxT @ r[:, :, None])[:, :, 0]
        while True:
            Dd = D + damping * np.eye(n_x) * np.einsum("nii->ni", D)[:, :, None]
            Dinv = np.linalg.inv(Dd)
            if nq:
                S = A + damping * np.diag(np.diag(A)) - np.einsum("nij,njk,nlk->il", B, Dinv, B)
                rhs = gq - np.einsum("nij,njk,nk->i", B, Dinv, gx)
                dq = -np.linalg.solve(S + 1e-12 * np.eye(nq), rhs)
            else:
                dq = np.zeros(0)
            q_new = np.clip(q + dq, lo, hi)
            x_new = x0 - np.einsum("nij,nj->ni", Dinv, gx + np.einsum("nji,j->ni", B, q_new - q))
            new = cost(q_new, x_new)
            if new <= value:
                break
            damping *= 10
            if damping > 1e8:
                return q, x0, value, "no descent"
        converged = value - new < 1e-8 * value
        q, x0, value, damping = q_new, x_new, new, max(damping / 10, 1e-9)
        history.append(value)
        stalled = len(history) > STALL[0] and history[-1 - STALL[0]] - value < STALL[1] * value
        if converged or stalled:
            return q, x0, value, "converged" if converged else "stalled"
    return q, x0, value, "iteration limit"
