"""How well a fitted model predicts trajectories it was not fitted on: one-step errors from every measured
state, open-loop rollouts over windows of the spec's horizon (in seconds, at any sample rate), the whiteness
of the residuals, and where structure remains, the logged signals it follows (``leads``)."""

import numpy as np

from reachsafe.identification.identify import Fit, Identifier, TrajectoryData, at_once
from reachsafe.identification.logs import FlightLog
from reachsafe.identification.statistics import clopper_pearson
from reachsafe.scenario import DEFAULT_EPS

WINDOW = 1.0
"""Multi-step prediction window [s]: the spec's horizon (the model's ``horizon`` overrides it)."""
PREFIX = 0.2
"""Seconds at the start of each held-out window on which its initial state is fitted."""
GAUSS_NEWTON_STEPS = 3
LEADS = 5
"""Leads a report lists at most."""


def window_rows(data: TrajectoryData, length: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """The trajectory and first sample of each window of ``length`` samples, ``stride`` apart."""
    real = np.argmax(data.t == data.t.max(axis=1, keepdims=True), axis=1) + 1  # the padding repeats the last time
    starts = [np.arange(0, r - length + 1, stride) for r in real]
    return np.repeat(np.arange(len(real)), [len(s) for s in starts]), np.concatenate(starts).astype(int)


def windows(data: TrajectoryData, states: np.ndarray, length: int, stride: int):
    """Cut trajectories into windows of ``length`` samples: initial measured state, hidden state, controls,
    times, steps, measurements and which of them are kept (not glitches)."""
    n_x = data.x.shape[2]
    rows, first = window_rows(data, length, stride)
    rows, at = rows[:, None], first[:, None] + np.arange(length)
    steps = data.steps[rows, at]
    steps[:, -1] = 0.0
    return (data.x[rows[:, 0], first], states[rows[:, 0], first, n_x:], data.u[rows, at], data.t[rows, at], steps,
            data.x[rows, at], data.mask[rows, at])


def _rollouts(identifier: Identifier, fit: Fit, data: TrajectoryData):
    """The hidden states along each trajectory (from its first measured state) and a batch simulator."""
    full = identifier.simulate_states(fit, data, x0=data.x[:, 0])

    def run(x0, h0, u, t, steps):
        return identifier.simulate_states(fit, TrajectoryData(x0[:, None], u, t, None, data.dt, hidden0=h0,
                                                              steps=steps), x0=x0)
    return full, run


def samples(seconds: float, dt: float) -> int:
    """Samples in ``seconds`` at the median step ``dt``."""
    return max(2, int(round(seconds / dt)))


def initial_states(run, x0, h0, u, t, steps, x, weight, iterations: int = GAUSS_NEWTON_STEPS,
                   step: float = 1e-6):
    """Weighted least-squares initial states of each window (measured part; the fitted model's own
    coefficients fixed) by Gauss-Newton with finite-difference Jacobians: the windows' outputs are nearly
    linear in their initial state, so a few steps converge, and only the batch simulator is needed."""
    n, T, n_x = x.shape
    for _ in range(iterations):
        simulated = run(x0, h0, u, t, steps)[:, :, :n_x]
        r = ((simulated - x) * weight).reshape(n, T * n_x)
        J = np.stack([((run(x0 + step * e, h0, u, t, steps)[:, :, :n_x] - simulated) / step * weight)
                      .reshape(n, T * n_x) for e in np.eye(n_x)], -1)
        JtJ = np.einsum("nmi,nmj->nij", J, J) + 1e-12 * np.eye(n_x)
        x0 = x0 - np.linalg.solve(JtJ, np.einsum("nmi,nm->ni", J, r)[..., None])[..., 0]
    return x0


def one_step_errors(identifier: Identifier, fit: Fit, log: FlightLog) -> dict:
    """One-step prediction errors (N, n_x) from every measured state, with the features at that sample."""
    data = TrajectoryData.of(log)
    full, run = _rollouts(identifier, fit, data)
    x0, h0, u, t, steps, x, kept = windows(data, full, 2, 1)
    n_x = data.x.shape[2]
    good = kept.all(axis=1)
    return {"one_step_residual": (run(x0, h0, u, t, steps)[:, 1, :n_x] - x[:, 1])[good], "one_step_state": x0[good],
            "one_step_u": u[good, 0], "one_step_t": t[good, 0]}


def prediction_errors(identifier: Identifier, fit: Fit, log: FlightLog, sigma, window: int) -> dict:
    """Held-out prediction errors of ``fit`` on ``log`` (no coefficient refitted): the one-step RMSE per state
    from each measured state, and, for open-loop rollouts of ``window`` samples (the spec's horizon), the sup
    of the output error after a prefix of ``PREFIX`` seconds (a fifth of the window at most) on which only
    the window's initial state is fitted (mean over windows, and the max: the data-driven SSM distance in the
    spec's output). Starting a rollout from one raw measurement would put the velocity noise (2 cm/s gives
    2 cm in 1 s) into every model's error alike."""
    data = TrajectoryData.of(log)
    full, run = _rollouts(identifier, fit, data)
    one_step = one_step_errors(identifier, fit, log)
    x0, h0, u, t, steps, x, kept = windows(data, full, window, max(1, window // 2))
    lead = min(samples(PREFIX, log.dt), max(1, window // 5))
    prefix = np.zeros(u.shape[:2], bool)
    prefix[:, :lead] = True
    prefix &= kept
    x0 = initial_states(run, x0, h0, u, t, steps, x, prefix[..., None] / np.asarray(sigma))
    simulated = run(x0, h0, u, t, steps)
    k = identifier.model.output
    valid = kept[:, lead:]
    error = np.where(valid, np.abs(simulated[:, lead:, k] - x[:, lead:, k]), 0.0)
    sup = np.max(error, axis=1)
    detail = {**one_step, "window_measured": x[:, :, k], "window_simulated": simulated[:, :, k],
              "window_sup_error": sup}
    rmse = np.sqrt(np.mean(one_step["one_step_residual"] ** 2, 0))
    return {"one_step_rmse": dict(zip(log.state_names, rmse.tolist())),
            "multi_step_sup_error": float(np.mean(sup)),
            "multi_step_rmse": float(np.sqrt(np.sum(error ** 2) / np.count_nonzero(valid))),
            "ssm_distance": float(np.max(sup)),
            "windows": int(len(sup)), "window_s": float(np.median(t[:, -1] - t[:, 0]) + log.dt)}, detail


FOLDS = 4
"""Groups of flights (at most) that the carry-over check leaves out in turn (``carry_over``)."""


def carry_over(identifier: Identifier, fit: Fit, train: FlightLog, window: float, sigma, horizon: int,
               folds: int = FOLDS) -> dict:
    """Whether each effect of ``fit`` carries over to flights its fit did not use: the fit flights ``train`` in
    up to ``folds`` groups of whole flights (every ``folds``-th flight of their canonical order), each group left
    out in turn; ``fit`` refitted on the other groups' ``window``-s windows with and without each effect (from
    ``fit``'s values) and both predicting the group left out (``prediction_errors`` over ``horizon`` samples).
    Returns {name: {"with": pooled RMSE, "without": pooled RMSE, "folds": k}}, empty with fewer than two
    groups (nothing to leave out)."""
    flights = list(dict.fromkeys(train.flights))
    groups = [flights[k::folds] for k in range(min(folds, len(flights)))]
    if len(groups) < 2 or not fit.active:
        return {}
    threads = identifier.settings.threads
    left_out = [train.of_flights(group) for group in groups]
    rest = [TrajectoryData.of(train.of_flights([f for f in flights if f not in group]).windows(window))
            for group in groups]
    lengths = [min(horizon, min(len(t) for t in out.t)) for out in left_out]

    def with_all(k):
        full = identifier.fit(rest[k], sigma, fit.active, warm=fit)
        return full, prediction_errors(identifier, full, left_out[k], sigma, lengths[k])[0]
    fulls = at_once(with_all, range(len(groups)), threads)

    def without(move):
        k, name = move
        poorer = identifier.fit(rest[k], sigma, tuple(a for a in fit.active if a != name), warm=fulls[k][0])
        return prediction_errors(identifier, poorer, left_out[k], sigma, lengths[k])[0]["multi_step_rmse"]
    moves = [(k, name) for k in range(len(groups)) for name in fit.active]
    rmses = dict(zip(moves, at_once(without, moves, threads)))
    squares, weight = {name: np.zeros(2) for name in fit.active}, 0
    for k, (_, errors) in enumerate(fulls):
        weight += errors["windows"]
        for name in fit.active:
            squares[name] += np.array([errors["multi_step_rmse"], rmses[(k, name)]]) ** 2 * errors["windows"]
    return {name: {"with": float(np.sqrt(a / weight)), "without": float(np.sqrt(b / weight)),
                   "folds": len(groups)} for name, (a, b) in squares.items()}


def certificate(fitted: dict, held_out_sup: np.ndarray, eps: float = DEFAULT_EPS) -> dict:
    """The data-driven distance d of the fitted flights checked on flights the fit did not use: ``fitted`` the
    extended model's ``prediction_errors`` on the fit flights (d is their ``ssm_distance``, the largest sup error
    of a window of the spec's horizon), ``held_out_sup`` the sup error of each held-out window. Returns d, the
    count and fraction of held-out windows above it with its 95 % Clopper-Pearson interval, and the ``verdict``
    at the rate ``eps``: "respected" (the interval lies below eps), "exceeded" (above it) or "undecided" (too
    few held-out windows to tell). Windows overlap by half and those of one flight are not independent: the
    check is a test of d on unseen flights, not the scenario guarantee of SPEC."""
    d = float(fitted["ssm_distance"])
    above, n = int(np.sum(~(held_out_sup <= d))), int(len(held_out_sup))  # a non-finite error counts as above
    lo, hi = clopper_pearson(above, n)
    verdict = "respected" if hi <= eps else "exceeded" if lo > eps else "undecided"
    return {"d": d, "fit_windows": int(fitted["windows"]), "held_out_windows": n, "above": above,
            "rate": above / max(n, 1), "ci95": [lo, hi], "eps": eps, "verdict": verdict,
            "held_out_max": float(np.max(held_out_sup)) if n else float("nan")}


def whiteness(identifier: Identifier, fit: Fit, data: TrajectoryData, sigma) -> dict:
    """Lag-1 autocorrelation of the normalised output residuals of the fit, pooled over trajectories, and the
    residual to noise power ratio."""
    states = identifier.simulate_states(fit, data)
    k = identifier.model.output
    r = (states[:, :, k] - data.x[:, :, k]) / sigma[k]
    m = data.mask
    pairs = m[:, 1:] & m[:, :-1]
    lag1 = float(np.sum((r[:, 1:] * r[:, :-1])[pairs]) / np.sum((r ** 2)[m]))
    return {"lag1_autocorrelation": lag1, "residual_to_noise": float(np.mean((r ** 2)[m]))}


def leads(identifier: Identifier, fit: Fit, log: FlightLog, sigma) -> list:
    """What the structure ``fit`` leaves points at: the logged columns (the named signals and the file's other
    columns, ``FlightLog.signals`` and ``others``; in a log without either, the model's states and time in
    flight), their squares and their products with each control,
    ranked by the partial correlation of each with each state's one-step residual (the prediction minus the
    measurement, over the noise), both partialled on the model's own regressors (a constant, the states, the
    controls and time in flight, so a signal the model already uses scores nothing). A lead, not a cause: the
    signal most like what is missing, for the user to model.

    Returns
    -------
    list of dict
        At most ``LEADS``, strongest first: ``signal`` (an expression of logged columns), ``state``,
        ``partial_correlation``, ``samples``.
    """
    signals = [{**(others or {}), **{name: w[:, j] for j, name in enumerate(log.signal_names)}}
               for others, w in zip(log.others or [None] * len(log), log.signals or [None] * len(log))]
    if not signals[0]:  # no other columns: the model's own, beyond linear
        signals = [{**{name: x[:, j] for j, name in enumerate(identifier.model.states)}, "t": t - origin}
                   for x, t, origin in zip(log.x, log.t, log.origins)]
    data = TrajectoryData.of(log)
    full, run = _rollouts(identifier, fit, data)
    x0, h0, u, t, steps, x, kept = windows(data, full, 2, 1)
    n_x, good = data.x.shape[2], kept.all(axis=1)
    residual = ((run(x0, h0, u, t, steps)[:, 1, :n_x] - x[:, 1]) / sigma)[good]
    rows, first = window_rows(data, 2, 1)
    names = list(signals[0])
    padded = np.zeros(data.t.shape + (len(names),))
    for i, columns in enumerate(signals):
        column = np.stack([columns[k] for k in names], 1)
        padded[i, :len(column)], padded[i, len(column):] = column, column[-1]
    logged = padded[rows, first][good]
    controls = u[good, 0]
    candidates, labels = [logged, logged ** 2], [names, [f"{k}**2" for k in names]]
    for j, c in enumerate(identifier.model.controls):
        candidates.append(logged * controls[:, j:j + 1])
        labels.append([f"{k} * {c}" for k in names])
    regressors = np.column_stack([np.ones(len(controls)), x0[good], controls, t[good, 0]])
    q, _ = np.linalg.qr(regressors)
    candidates, labels = np.concatenate(candidates, 1), sum(labels, [])
    partial_c = candidates - q @ (q.T @ candidates)
    partial_r = residual - q @ (q.T @ residual)
    spread = np.linalg.norm(candidates - candidates.mean(0), axis=0)
    left = np.linalg.norm(partial_c, axis=0)
    usable = left > 1e-6 * np.maximum(spread, 1e-300)  # not (nearly) a combination of the model's regressors
    r = (partial_r.T @ partial_c) / np.maximum(np.outer(np.linalg.norm(partial_r, axis=0), left), 1e-300)
    r[:, ~usable] = 0.0
    best = np.argsort(-np.abs(r).max(axis=0))[:LEADS]
    states = identifier.model.states
    return [{"signal": labels[k], "state": states[int(np.argmax(np.abs(r[:, k])))],
             "partial_correlation": float(r[np.argmax(np.abs(r[:, k])), k]), "samples": int(len(controls))}
            for k in best if usable[k] and abs(r[:, k]).max() > 0]
