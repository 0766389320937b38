"""From measured data to a better model: what the model gets wrong, which named effect causes it, the
extended model, and the gain (issue: identify).

Method (output error). Each flight is simulated from its own initial state (a fitted parameter) under the
*recorded* commands, and the coefficients of the candidate effects are fitted by nonlinear least squares on
the simulated-versus-measured z and v_z, each weighted by its noise level (estimated from second
differences of the data). Because the simulated states are driven only by the recorded commands, the
regressors carry no measurement noise, so closed-loop logs (commands computed from noisy measurements) do not
bias the fit the way equation-error regression on differentiated data does. Effects are selected by
stepwise BIC (forward additions with backward checks; each named effect needs a BIC drop of at least
``BIC_THRESHOLD`` and a residual reduction of at least ``MIN_REDUCTION``); coefficient uncertainty by a
bootstrap over flights. Remaining structure is reported as ``unexplained`` when
the lag-1 autocorrelation of the normalised z residuals exceeds ``WHITENESS_LIMIT`` (white measurement noise
gives about 0; a smooth unmodelled drift gives nearly 1).
"""

import dataclasses
import functools
import itertools
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from reachsafe.effects import CATALOG, Effect
from reachsafe.errors import ReachsafeError, check_finite, check_positive_int
from reachsafe.extended_model import safe_set_gain
from reachsafe.flightdata import FlightLog

BIC_THRESHOLD = 10.0
"""Minimum BIC drop to name an effect ("very strong" evidence on the Kass-Raftery scale)."""
MIN_REDUCTION = 0.02
"""Minimum relative drop of the residual sum of squares to name an effect. With tens of thousands of residuals
BIC alone names effects of negligible size that absorb the shape mismatch of an effect already named (a
catalog form never matches the true physics exactly); this floor keeps the report to effects that matter."""
WHITENESS_LIMIT = 0.3
SUBSTEPS = 1
FREE_COLUMNS = 4
MAX_ITERATIONS = 30
WINDOW = 100
"""Multi-step prediction window (samples): the quadrotor spec's horizon H."""
PREFIX = 20
"""Samples at the start of each held-out window on which its initial state is fitted."""


@dataclasses.dataclass(frozen=True)
class _Data:
    """A flight log as padded arrays: x (N, T, 2), u (N, T), t (N, T) time since the flight began, mask (N, T)."""

    x: np.ndarray
    u: np.ndarray
    t: np.ndarray
    mask: np.ndarray
    dt: float
    w0: np.ndarray | None = None
    """Thrust (lag) state at the first sample; default: settled on the first command."""

    @property
    def lag_start(self) -> np.ndarray:
        return self.u[:, 0] if self.w0 is None else self.w0

    @classmethod
    def of(cls, log: FlightLog) -> "_Data":
        n, T = len(log), max(len(t) for t in log.t)
        x, u, t, mask = np.zeros((n, T, 2)), np.zeros((n, T)), np.zeros((n, T)), np.zeros((n, T), bool)
        for i in range(n):
            m = len(log.t[i])
            x[i, :m], u[i, :m], t[i, :m], mask[i, :m] = log.x[i], log.u[i][:, 0], log.t[i] - log.t[i][0], True
            x[i, m:], u[i, m:], t[i, m:] = log.x[i][-1], log.u[i][-1, 0], t[i, m - 1]
        return cls(x, u, t, mask, log.dt)


def noise_levels(log: FlightLog) -> np.ndarray:
    """Measurement-noise std per state from second differences (robust: MAD), shape (n_x,)."""
    second = np.concatenate([np.diff(x, 2, axis=0) for x in log.x])
    return 1.4826 * np.median(np.abs(second - np.median(second, 0)), 0) / math.sqrt(6.0)


@functools.cache
def _simulator(effects: tuple):
    """Jitted simulation of z' = v, v' = k thrust + g + sum of active effect terms, w' = (u - w) / tau (lag),
    RK4 with SUBSTEPS per sample under zero-order hold. Returns states (N, T, 3) at the sample times."""
    slices, start = [], 0
    for e in effects:
        slices.append(slice(start, start + len(e.params)))
        start += len(e.params)
    lag = [i for i, e in enumerate(effects) if e.lag]

    def deriv(s, u, t, theta, active, k, g):
        z, v, w = s
        lag_on = active[lag[0]] > 0 if lag else False
        tau = theta[slices[lag[0]]][0] if lag else 1.0
        thrust = jnp.where(lag_on, w, u)
        a = k * thrust + g
        for e, sl, on in zip(effects, slices, active):
            if not e.lag:
                a = a + on * e.term(theta[sl], z, v, thrust, t, k)
        return jnp.stack([v, a, jnp.where(lag_on, (u - w) / tau, 0.0)])

    @jax.jit
    def simulate(theta, active, x0, w0, u, t, dt, k, g):
        def one(x0_i, w0_i, u_i, t_i):
            def advance(s, inputs):
                u_t, t_t = inputs
                h = dt / SUBSTEPS
                new = s
                for j in range(SUBSTEPS):
                    tj = t_t + j * h
                    k1 = deriv(new, u_t, tj, theta, active, k, g)
                    k2 = deriv(new + 0.5 * h * k1, u_t, tj + 0.5 * h, theta, active, k, g)
                    k3 = deriv(new + 0.5 * h * k2, u_t, tj + 0.5 * h, theta, active, k, g)
                    k4 = deriv(new + h * k3, u_t, tj + h, theta, active, k, g)
                    new = new + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                return new, s
            _, states = jax.lax.scan(advance, jnp.array([x0_i[0], x0_i[1], w0_i]), (u_i, t_i))
            return states
        return jax.vmap(one)(x0, w0, u, t)

    def residual_one(theta, active, x0_i, w0_i, u_i, t_i, xm_i, wt_i, dt, k, g):
        states = simulate(theta, active, x0_i[None], w0_i[None], u_i[None], t_i[None], dt, k, g)[0]
        return (states[:, :2].reshape(-1) - xm_i) * wt_i

    def linearised_one(theta, directions, active, x0_i, *rest):
        """Residuals and their Jacobians along the columns of ``directions`` (the free parameters) and x0."""
        def along(c, x0):
            return residual_one(theta + directions @ c, active, x0, *rest)
        c0 = jnp.zeros(directions.shape[1])
        jq, jx = jax.jacfwd(along, (0, 1))(c0, x0_i)
        return along(c0, x0_i), jq, jx

    axes = (None, None, 0, 0, 0, 0, 0, 0, None, None, None)
    residuals = jax.jit(jax.vmap(residual_one, in_axes=axes))
    linearised = jax.jit(jax.vmap(linearised_one, in_axes=(None,) + axes))
    return simulate, tuple(slices), (residuals, linearised)


@dataclasses.dataclass(frozen=True)
class Fit:
    """A fitted model: active effect names, the full parameter vector, per-flight initial states, weighted
    residual sum of squares ``rss`` over ``n`` residuals, and its BIC."""

    active: tuple
    theta: np.ndarray
    x0: np.ndarray
    rss: float
    n: int
    n_params: int

    @property
    def bic(self) -> float:
        return self.n * math.log(self.rss / self.n) + self.n_params * math.log(self.n)


def _needed(richer: Fit, poorer: Fit) -> bool:
    """True iff the richer model is worth its extra effect: BIC and effect-size criteria both met."""
    return (poorer.bic - richer.bic >= BIC_THRESHOLD) and (1.0 - richer.rss / poorer.rss >= MIN_REDUCTION)


class Identifier:
    """Fits and selects effects for the vertical-quadrotor base model z' = v_z, v_z' = k u + g.

    Args:
        k: the thrust gain the user's model assumes; g: gravity.
        effects: names of candidate effects (default: the whole catalog, user-registered ones included).
    """

    def __init__(self, k: float = 12.0, g: float = -9.8, effects=None):
        names = tuple(CATALOG) if effects is None else tuple(effects)
        unknown = [n for n in names if n not in CATALOG]
        if unknown:
            raise ReachsafeError(f"unknown effect(s) {unknown}; the catalog has {sorted(CATALOG)}")
        if sum(CATALOG[n].lag for n in names) > 1:
            raise ReachsafeError("at most one lag effect can be a candidate")
        self.k, self.g = check_finite("k", k), check_finite("g", g)
        if self.k <= 0:
            raise ReachsafeError(f"the model's thrust gain k must be positive, got {k!r}")
        self.effects: tuple[Effect, ...] = tuple(CATALOG[n] for n in names)
        self.simulate, self.slices, self._residuals = _simulator(self.effects)

    # -- simulation -------------------------------------------------------------------------------------
    def _index(self, name):
        return [e.name for e in self.effects].index(name)

    def _active_mask(self, active):
        return jnp.array([1.0 if e.name in active else 0.0 for e in self.effects])

    def _initial_theta(self):
        """The full parameter vector at every effect's first starting values."""
        return np.concatenate([np.asarray(e.initial[0], float) for e in self.effects])

    def simulate_states(self, fit: Fit, data: _Data, x0=None):
        """Simulated (N, T, 3) states of ``data``'s flights under ``fit`` from ``x0`` (default: the fit's)."""
        return np.asarray(self.simulate(jnp.asarray(fit.theta), self._active_mask(fit.active),
                                        jnp.asarray(fit.x0 if x0 is None else x0), jnp.asarray(data.lag_start),
                                        jnp.asarray(data.u), jnp.asarray(data.t), data.dt, self.k, self.g))

    # -- fitting ----------------------------------------------------------------------------------------
    def fit(self, data: _Data, sigma, active=(), warm: Fit | None = None, initial_states_only: bool = False) -> Fit:
        """Least-squares fit of the ``active`` effects' parameters and every flight's initial state.

        ``warm`` supplies starting values for the effects it has active (and the initial states, if it has one
        per flight of ``data``); effects new to it start from each of their starting rows (a profile over their
        nonlinear parameters) and the best fit is kept. ``initial_states_only`` keeps ``warm``'s parameters."""
        active = tuple(active)
        fitted = () if initial_states_only else active
        free = np.concatenate([np.arange(self.slices[self._index(a)].start, self.slices[self._index(a)].stop)
                               for a in fitted]).astype(int) if fitted else np.zeros(0, int)
        lo = np.concatenate([[b[0] for b in CATALOG[a].bounds] for a in fitted]) if fitted else np.zeros(0)
        hi = np.concatenate([[b[1] for b in CATALOG[a].bounds] for a in fitted]) if fitted else np.zeros(0)
        mask = self._active_mask(active)
        n, T = data.u.shape
        weights = (data.mask[..., None] / np.asarray(sigma)).reshape(n, T * 2)
        u, t, x_meas = jnp.asarray(data.u), jnp.asarray(data.t), jnp.asarray(data.x.reshape(n, T * 2))
        w0, wts = jnp.asarray(data.lag_start), jnp.asarray(weights)
        base = self._initial_theta()
        known = () if warm is None else warm.active
        for name in known:
            base[self.slices[self._index(name)]] = warm.theta[self.slices[self._index(name)]]

        residuals, linearised = self._residuals
        nq = len(free)
        fixed = (mask,)
        width = FREE_COLUMNS if nq <= FREE_COLUMNS else len(base)  # a fixed width: one compilation for most fits
        directions = np.zeros((len(base), width))
        directions[free, np.arange(nq)] = 1.0

        def full(q):
            return jnp.asarray(base).at[free].set(q)
        tail = (w0, u, t, x_meas, wts, data.dt, self.k, self.g)

        def cost(q, x0):
            return float(np.sum(np.asarray(residuals(full(q), *fixed, jnp.asarray(x0), *tail)) ** 2))

        def levenberg_marquardt(q, x0):
            """Projected Levenberg-Marquardt on (q, x0), eliminating each flight's x0 by its Schur complement."""
            value, damping = cost(q, x0), 1e-3
            for _ in range(MAX_ITERATIONS):
                r, jq, jx = (np.asarray(a) for a in linearised(full(q), jnp.asarray(directions), *fixed,
                                                               jnp.asarray(x0), *tail))
                jq = jq[:, :, :nq]
                A, B = np.einsum("nmi,nmj->ij", jq, jq), np.einsum("nmi,nmj->nij", jq, jx)
                D = np.einsum("nmi,nmj->nij", jx, jx)
                gq, gx = np.einsum("nmi,nm->i", jq, r), np.einsum("nmi,nm->ni", jx, r)
                while True:
                    Dd = D + damping * np.eye(2) * np.einsum("nii->ni", D)[:, :, None]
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
                        return q, x0, value
                converged = value - new < 1e-8 * value
                q, x0, value, damping = q_new, x_new, new, max(damping / 10, 1e-9)
                if converged:
                    break
            return q, x0, value

        x0_start = warm.x0 if warm is not None and len(warm.x0) == n else data.x[:, 0]
        new = [a for a in fitted if a not in known]
        starts = []
        for combo in itertools.product(*[CATALOG[a].initial for a in new]):
            q0 = base.copy()
            for name, row in zip(new, combo):
                q0[self.slices[self._index(name)]] = row
            starts.append(q0[free])
        best = None
        for q0 in starts:
            q, x0, rss = levenberg_marquardt(np.clip(q0, lo, hi), x0_start.copy())
            if best is None or rss < best[2]:
                best = (q, x0, rss)
        q, x0, rss = best
        theta = base.copy()
        theta[free] = q
        return Fit(active, theta, x0, rss, int(2 * data.mask.sum()), nq)
    def coefficients(self, fit: Fit, name: str) -> dict:
        e = CATALOG[name]
        return dict(zip(e.params, (float(v) for v in fit.theta[self.slices[self._index(name)]])))

    def select(self, data: _Data, sigma):
        """Stepwise BIC selection. Returns (final fit, evidence per named effect, fits tried)."""
        current = self.fit(data, sigma)
        tried = 1
        while True:
            options = [e.name for e in self.effects if e.name not in current.active]
            if not options:
                break
            fits = [self.fit(data, sigma, current.active + (name,), warm=current) for name in options]
            tried += len(fits)
            best = min(fits, key=lambda f: f.bic)
            if not _needed(best, current):
                break
            current = best
            for name in current.active[:-1]:
                without = self.fit(data, sigma, tuple(a for a in current.active if a != name), warm=current)
                tried += 1
                if not _needed(current, without):
                    current = without
        evidence = {}
        for name in current.active:
            without = self.fit(data, sigma, tuple(a for a in current.active if a != name), warm=current)
            tried += 1
            evidence[name] = {"bic_drop": without.bic - current.bic,
                              "residual_reduction": 1.0 - current.rss / without.rss}
        return current, evidence, tried

    def bootstrap(self, data: _Data, sigma, fit: Fit, n_boot: int, seed: int) -> dict:
        """95 % intervals of the named coefficients by resampling flights (percentile bootstrap)."""
        rng = np.random.default_rng(seed)
        draws = {name: [] for name in fit.active}
        for _ in range(n_boot):
            pick = rng.integers(0, len(data.u), len(data.u))
            sample = _Data(data.x[pick], data.u[pick], data.t[pick], data.mask[pick], data.dt)
            refit = self.fit(sample, sigma, fit.active, warm=dataclasses.replace(fit, x0=fit.x0[pick]))
            for name in fit.active:
                draws[name].append(list(self.coefficients(refit, name).values()))
        return {name: {p: [float(np.percentile(np.array(v)[:, j], 2.5)), float(np.percentile(np.array(v)[:, j], 97.5))]
                       for j, p in enumerate(CATALOG[name].params)} for name, v in draws.items()}


def _windows(data: _Data, states: np.ndarray, length: int, stride: int):
    """Cut flights into windows: initial measured state, lag state, commands, times and measurements."""
    pieces = []
    for i in range(len(data.u)):
        valid = int(data.mask[i].sum())
        for s in range(0, valid - length + 1, stride):
            pieces.append((data.x[i, s], states[i, s, 2], data.u[i, s:s + length], data.t[i, s:s + length],
                           data.x[i, s:s + length]))
    x0, w0, u, t, x = (np.array(p) for p in zip(*pieces))
    return x0, w0, u, t, x


def _rollouts(identifier: Identifier, fit: Fit, data: _Data):
    """The lag state along each flight (from its first measured state) and a batch simulator under ``fit``."""
    full = identifier.simulate_states(fit, data, x0=data.x[:, 0])
    theta, active = jnp.asarray(fit.theta), identifier._active_mask(fit.active)

    def run(x0, w0, u, t):
        return np.asarray(identifier.simulate(theta, active, jnp.asarray(x0), jnp.asarray(w0), jnp.asarray(u),
                                              jnp.asarray(t), data.dt, identifier.k, identifier.g))
    return full, run


def one_step_errors(identifier: Identifier, fit: Fit, log: FlightLog) -> dict:
    """One-step prediction errors (N, n_x) from every measured state, with the features at that sample."""
    data = _Data.of(log)
    full, run = _rollouts(identifier, fit, data)
    x0, w0, u, t, x = _windows(data, full, 2, 1)
    return {"one_step_residual": run(x0, w0, u, t)[:, 1, :2] - x[:, 1], "one_step_state": x0,
            "one_step_u": u[:, 0], "one_step_t": t[:, 0]}


def prediction_errors(identifier: Identifier, fit: Fit, log: FlightLog, sigma, window: int = WINDOW) -> dict:
    """Held-out prediction errors of ``fit`` on ``log`` (no coefficient refitted): the one-step RMSE per state
    from each measured state, and, for open-loop rollouts of ``window`` samples, the sup of |z error| after a
    ``PREFIX``-sample prefix on which only the window's initial state is fitted (mean over windows, and the
    max: the data-driven SSM distance in the spec's output z). Starting a rollout from one raw measurement
    would put the velocity noise (2 cm/s gives 2 cm in 1 s) into every model's error alike."""
    data = _Data.of(log)
    full, run = _rollouts(identifier, fit, data)
    one_step = one_step_errors(identifier, fit, log)
    x0, w0, u, t, x = _windows(data, full, window, window // 2)
    prefix = np.zeros(u.shape, bool)
    prefix[:, :PREFIX] = True
    windows = _Data(x=x, u=u, t=t, mask=prefix, dt=data.dt, w0=w0)
    x0 = identifier.fit(windows, sigma, fit.active, warm=dataclasses.replace(fit, x0=x0),
                        initial_states_only=True).x0
    simulated = run(x0, w0, u, t)
    error = np.abs(simulated[:, PREFIX:, 0] - x[:, PREFIX:, 0])
    sup = np.max(error, axis=1)
    detail = {**one_step, "window_measured": x[:, :, 0], "window_simulated": simulated[:, :, 0],
              "window_sup_error": sup}
    rmse = np.sqrt(np.mean(one_step["one_step_residual"] ** 2, 0))
    return {"one_step_rmse": dict(zip(log.state_names, rmse.tolist())),
            "multi_step_sup_error": float(np.mean(sup)), "multi_step_rmse": float(np.sqrt(np.mean(error ** 2))),
            "ssm_distance": float(np.max(sup)),
            "windows": int(len(sup)), "window_s": window * data.dt}, detail


def whiteness(identifier: Identifier, fit: Fit, data: _Data, sigma) -> dict:
    """Lag-1 autocorrelation of the normalised z residuals of the fit, pooled over flights, and the residual
    to noise power ratio."""
    states = identifier.simulate_states(fit, data)
    r = (states[:, :, 0] - data.x[:, :, 0]) / sigma[0]
    m = data.mask
    pairs = m[:, 1:] & m[:, :-1]
    lag1 = float(np.sum((r[:, 1:] * r[:, :-1])[pairs]) / np.sum((r ** 2)[m]))
    return {"lag1_autocorrelation": lag1, "residual_to_noise": float(np.mean((r ** 2)[m]))}


def identify_log(log: FlightLog, k: float = 12.0, *, held_out: float = 0.25, n_boot: int = 20,
                 seed: int = 0, safe_sets: bool = False, grid_points: int = 81) -> dict:
    """What is wrong, why, the extended model and the gain: fit and select on flights, test on held-out ones.
    Returns ``(report, details)``; ``details`` holds the arrays behind the figures.

    Returns a JSON-ready report with ``effects`` (most important first: name, coefficients, ci95, evidence =
    BIC rise when the effect is removed), ``unexplained``, ``baseline`` and ``extended`` held-out errors and
    their relative ``gain``; with ``safe_sets``, the E_spec(d) areas of both models over the quadrotor spec's
    X0, each with d its held-out SSM distance (``safe_set_area``)."""
    if not 0 < held_out < 1:
        raise ReachsafeError(f"held_out must lie in (0, 1), got {held_out!r}")
    check_positive_int("number of bootstrap resamples", n_boot)
    if safe_sets and (isinstance(grid_points, bool) or not isinstance(grid_points, int) or grid_points < 11):
        raise ReachsafeError(f"grid points per axis must be an integer >= 11, got {grid_points!r}")
    start = time.perf_counter()
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(log))
    n_test = max(1, int(round(held_out * len(log))))
    train, test = log.subset(order[n_test:]), log.subset(order[:n_test])
    data, sigma = _Data.of(train), noise_levels(train)
    identifier = Identifier(k)
    fit, evidence, tried = identifier.select(data, sigma)
    base = identifier.fit(data, sigma)
    intervals = identifier.bootstrap(data, sigma, fit, n_boot, seed) if fit.active else {}
    effects = sorted(({"name": name, "coefficients": identifier.coefficients(fit, name), "ci95": intervals[name],
                       "evidence": evidence[name], "units": dict(zip(CATALOG[name].params,
                                                                                           CATALOG[name].units)),
                       "description": CATALOG[name].description} for name in fit.active),
                     key=lambda e: -e["evidence"]["bic_drop"])
    white = whiteness(identifier, fit, data, sigma)
    baseline, base_detail = prediction_errors(identifier, base, test, sigma)
    extended, extended_detail = prediction_errors(identifier, fit, test, sigma)

    def reduction(before, after):
        return 1.0 - after / before if before > 0 else 0.0

    report = {
        "model": "quadrotor-vertical", "k": k, "dt": log.dt, "flights": {"fit": len(train), "held_out": len(test)},
        "noise_std": dict(zip(log.state_names, sigma.tolist())),
        "effects": effects, "unexplained": white["lag1_autocorrelation"] > WHITENESS_LIMIT, "whiteness": white,
        "baseline": baseline, "extended": extended,
        "gain": {"one_step_rmse": {s: reduction(baseline["one_step_rmse"][s], extended["one_step_rmse"][s])
                                   for s in log.state_names},
                 "multi_step_sup_error": reduction(baseline["multi_step_sup_error"], extended["multi_step_sup_error"]),
                 "multi_step_rmse": reduction(baseline["multi_step_rmse"], extended["multi_step_rmse"]),
                 "ssm_distance": reduction(baseline["ssm_distance"], extended["ssm_distance"])},
        "fits_tried": tried, "bic_threshold": BIC_THRESHOLD, "min_reduction": MIN_REDUCTION,
    }
    if safe_sets:
        report["safe_set_area"] = safe_set_gain(identifier, fit, baseline["ssm_distance"],
                                                extended["ssm_distance"], points=grid_points).summary()
    report["seconds"] = round(time.perf_counter() - start, 2)
    return report, {"baseline": base_detail, "extended": extended_detail,
                    "training_baseline": one_step_errors(identifier, base, train),
                    "dt": log.dt}
