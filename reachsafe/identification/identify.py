"""Output-error fits of a grey-box model's effects to measured trajectories.

Each trajectory is simulated from its own initial state (a fitted parameter) under the *recorded* controls,
and the coefficients of the candidate effects are fitted by nonlinear least squares on the simulated-versus-
measured states, each weighted by its noise level (estimated from second differences of the data). Because
the simulated states are driven only by the recorded controls, the regressors carry no measurement noise, so
closed-loop logs (controls computed from noisy measurements) do not bias the fit the way equation-error
regression on differentiated data does.
"""

import dataclasses
import functools
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np

from reachsafe.errors import ReachsafeError
from reachsafe.identification.greybox import Effect, GreyBoxModel
from reachsafe.identification.logs import FlightLog
from reachsafe.identification.lsq import MAX_ITERATIONS, levenberg_marquardt
from reachsafe.systems import rk4

SUBSTEPS = 1
FORM_EVIDENCE = 6.0
"""BIC units by which an effect's second (or later) form must beat the fits tried before it: forms that the
data cannot tell apart keep the first, the catalog's default ("strong" evidence on the Kass-Raftery scale)."""
FREE_COLUMNS = (4, 8)
"""Jacobian widths compiled: a fit of q parameters uses the smallest that holds q (or one column per entry of
the parameter vector), so one compilation serves most fits."""


@dataclasses.dataclass(frozen=True)
class TrajectoryData:
    """A log as padded arrays: x (N, T, n_x) measured states, u (N, T, n_u) controls, t (N, T) time since the
    trajectory began, mask (N, T) real samples; ``hidden0`` (N, n_h) hidden states at the first sample
    (default: the model's ``hidden_start`` of the first control)."""

    x: np.ndarray
    u: np.ndarray
    t: np.ndarray
    mask: np.ndarray
    dt: float
    hidden0: np.ndarray | None = None

    @classmethod
    def of(cls, log: FlightLog) -> "TrajectoryData":
        """Padded arrays of ``log``; its excluded rows are masked and their values replaced by the nearest kept
        row's (they only serve as starting guesses)."""
        n, T = len(log), max(len(t) for t in log.t)
        n_x, n_u = log.x[0].shape[1], log.u[0].shape[1]
        x, u, t = np.zeros((n, T, n_x)), np.zeros((n, T, n_u)), np.zeros((n, T))
        mask = np.zeros((n, T), bool)
        for i in range(n):
            m = len(log.t[i])
            xi = log.x[i]
            keep = np.ones(m, bool) if log.excluded is None else ~log.excluded[i]
            if not keep.all():
                kept = np.flatnonzero(keep)
                nearest = kept[np.clip(np.searchsorted(kept, np.arange(m)), 0, len(kept) - 1)]
                xi = xi[nearest]
            x[i, :m], u[i, :m], t[i, :m], mask[i, :m] = xi, log.u[i], log.t[i] - log.t[i][0], keep
            x[i, m:], u[i, m:], t[i, m:] = xi[-1], log.u[i][-1], t[i, m - 1]
        return cls(x, u, t, mask, log.dt)

    def pick(self, rows) -> "TrajectoryData":
        return TrajectoryData(self.x[rows], self.u[rows], self.t[rows], self.mask[rows], self.dt,
                              None if self.hidden0 is None else self.hidden0[rows])


@dataclasses.dataclass(frozen=True)
class Fit:
    """A fitted model: active effect names, the full parameter vector, per-trajectory initial states, weighted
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


@functools.cache
def _simulator(model: GreyBoxModel, effects: tuple):
    """Jitted simulation of the model with every candidate effect (switched on by ``active``), RK4 with
    SUBSTEPS per sample under zero-order hold. Returns the full states (N, T, n_x + n_h) at the sample times,
    and jitted residuals and Jacobians for the fit."""
    slices, start = [], 0
    for e in effects:
        slices.append(slice(start, start + e.size))
        start += e.size
    slices = tuple(slices)
    n_x = len(model.states)

    @jax.jit
    def simulate(theta, active, x0, h0, u, t, dt):
        def one(x0_i, h0_i, u_i, t_i):
            def advance(s, inputs):
                u_t, t_t = inputs
                h = dt / SUBSTEPS
                new = s
                for j in range(SUBSTEPS):
                    new = rk4(lambda state, time: model.derivative(state, u_t, time, theta, active, effects, slices),
                              new, t_t + j * h, h)
                return new, s
            _, states = jax.lax.scan(advance, jnp.concatenate([x0_i, h0_i]), (u_i, t_i))
            return states
        return jax.vmap(one)(x0, h0, u, t)

    def residual_one(theta, active, x0_i, h0_i, u_i, t_i, xm_i, wt_i, dt):
        states = simulate(theta, active, x0_i[None], h0_i[None], u_i[None], t_i[None], dt)[0]
        return (states[:, :n_x].reshape(-1) - xm_i) * wt_i

    def linearised_one(theta, directions, active, x0_i, *rest):
        """Residuals and their Jacobians along the columns of ``directions`` (the free parameters) and x0."""
        def along(c, x0):
            return residual_one(theta + directions @ c, active, x0, *rest)
        c0 = jnp.zeros(directions.shape[1])
        jq, jx = jax.jacfwd(along, (0, 1))(c0, x0_i)
        return along(c0, x0_i), jq, jx

    axes = (None, None, 0, 0, 0, 0, 0, 0, None)
    residuals = jax.jit(jax.vmap(residual_one, in_axes=axes))
    linearised = jax.jit(jax.vmap(linearised_one, in_axes=(None,) + axes))
    return simulate, slices, residuals, linearised


class Identifier:
    """Fits the effects of a grey-box model to trajectories (output error).

    Args:
        model: the ``GreyBoxModel``.
        effects: names of candidate effects (default: the model's whole catalog).

    ``candidates`` are the names of the candidate effects; ``effects`` the candidates and, with ``shapes``,
    their flexible ``shape``s after them (``Effect.shape``: fitted only in the selection's shape check, never
    named; ``flexible()`` is that identifier, kept apart so that ordinary fits do not carry the extra terms).
    """

    def __init__(self, model: GreyBoxModel, effects=None, shapes: bool = False):
        catalog = model.catalog
        names = tuple(catalog) if effects is None else tuple(effects)
        unknown = [n for n in names if n not in catalog]
        if unknown:
            raise ReachsafeError(f"unknown effect(s) {unknown}; the catalog of {model.name} has {sorted(catalog)}")
        self.model = model
        candidates = tuple(catalog[n] for n in names)
        self.candidates = names
        extra = tuple(e.shape for e in candidates if e.shape is not None) if shapes else ()
        self.effects: tuple[Effect, ...] = candidates + extra
        self.simulate, self.slices, self._residuals, self._linearised = _simulator(model, self.effects)
        self.size = sum(e.size for e in self.effects)
        self._flexible = self if shapes else None

    def index(self, name: str) -> int:
        return [e.name for e in self.effects].index(name)

    def shapes(self, active) -> tuple:
        """Names of the flexible shapes of the ``active`` effects that have one."""
        return tuple(e.shape.name for e in self.effects if e.name in active and e.shape is not None)

    def flexible(self) -> "Identifier":
        """The same candidates with their flexible shapes (made once)."""
        if self._flexible is None:
            self._flexible = Identifier(self.model, self.candidates, shapes=True)
        return self._flexible

    def widen(self, fit: Fit) -> Fit:
        """``fit`` as a fit of ``flexible()`` (the shapes' entries at their starting values)."""
        flexible = self.flexible()
        theta = flexible._initial_theta()
        theta[:len(fit.theta)] = fit.theta
        return dataclasses.replace(fit, theta=theta)

    def active_mask(self, active):
        return jnp.array([1.0 if e.name in active else 0.0 for e in self.effects])

    def _initial_theta(self):
        """The full parameter vector at every effect's first starting values (and first form)."""
        return np.concatenate([np.r_[np.asarray(e.initial[0], float), [0.0] * (e.size - len(e.params))]
                               for e in self.effects])

    def hidden0(self, data: TrajectoryData) -> np.ndarray:
        return np.asarray(self.model.hidden_start(data.u[:, 0])) if data.hidden0 is None else data.hidden0

    def simulate_states(self, fit: Fit, data: TrajectoryData, x0=None):
        """Simulated (N, T, n_x + n_h) states of ``data``'s trajectories under ``fit`` from ``x0`` (default:
        the fit's)."""
        return np.asarray(self.simulate(jnp.asarray(fit.theta), self.active_mask(fit.active),
                                        jnp.asarray(fit.x0 if x0 is None else x0), jnp.asarray(self.hidden0(data)),
                                        jnp.asarray(data.u), jnp.asarray(data.t), data.dt))

    def coefficients(self, fit: Fit, name: str) -> dict:
        e = self.effects[self.index(name)]
        return dict(zip(e.params, (float(v) for v in fit.theta[self.slices[self.index(name)]])))

    def form(self, fit: Fit, name: str) -> str | None:
        """The name of the form of effect ``name`` that ``fit`` uses (None for an effect with one form)."""
        e = self.effects[self.index(name)]
        return e.forms[int(round(fit.theta[self.slices[self.index(name)]][-1]))] if e.forms else None

    def _problem(self, data: TrajectoryData, sigma, active, fitted):
        """What a fit of the ``fitted`` parameters with the ``active`` effects on needs: the free entries of the
        parameter vector, their bounds, the active mask, the data arrays and the Jacobian directions."""
        catalog = {e.name: e for e in self.effects}
        free = np.concatenate([np.arange(self.slices[self.index(a)].start,
                                         self.slices[self.index(a)].start + len(catalog[a].params))
                               for a in fitted]).astype(int) if fitted else np.zeros(0, int)
        lo = np.concatenate([[b[0] for b in catalog[a].bounds] for a in fitted]) if fitted else np.zeros(0)
        hi = np.concatenate([[b[1] for b in catalog[a].bounds] for a in fitted]) if fitted else np.zeros(0)
        n, T, n_x = data.x.shape
        weights = (data.mask[..., None] / np.asarray(sigma)).reshape(n, T * n_x)
        tail = (jnp.asarray(self.hidden0(data)), jnp.asarray(data.u), jnp.asarray(data.t),
                jnp.asarray(data.x.reshape(n, T * n_x)), jnp.asarray(weights), data.dt)
        width = min([w for w in FREE_COLUMNS if w >= len(free)] + [self.size])
        directions = np.zeros((self.size, max(width, len(free))))
        directions[free, np.arange(len(free))] = 1.0
        return free, lo, hi, self.active_mask(active), tail, jnp.asarray(directions)

    def jacobian(self, data: TrajectoryData, sigma, fit: Fit):
        """Weighted residuals (N, m) of ``fit`` and their Jacobians (N, m, n_q) in its fitted coefficients and
        (N, m, n_x) in each trajectory's initial state."""
        free, _, _, mask, tail, directions = self._problem(data, sigma, fit.active, fit.active)
        r, jq, jx = (np.asarray(a) for a in self._linearised(fit.theta, directions, mask, fit.x0, *tail))
        return r, jq[:, :, :len(free)], jx

    def fit(self, data: TrajectoryData, sigma, active=(), warm: Fit | None = None,
            initial_states_only: bool = False, iterations: int = MAX_ITERATIONS, screen: int | None = None) -> Fit:
        """Least-squares fit of the ``active`` effects' parameters and every trajectory's initial state.

        ``warm`` supplies starting values for the effects it has active (and the initial states, if it has one
        per trajectory of ``data``); effects new to it start from each of their starting rows and forms (a
        profile over their nonlinear parameters) and the best fit is kept. ``initial_states_only`` keeps
        ``warm``'s parameters; ``iterations`` caps the Levenberg-Marquardt steps (1: a screening step);
        ``screen`` gives every start that many steps and converges only the best (of each kind of form)."""
        active = tuple(active)
        fitted = () if initial_states_only else active
        catalog = {e.name: e for e in self.effects}
        free, lo, hi, mask, tail, directions = self._problem(data, sigma, active, fitted)
        n, _, n_x = data.x.shape
        base = self._initial_theta()
        known = () if warm is None else warm.active
        for name in known:
            base[self.slices[self.index(name)]] = warm.theta[self.slices[self.index(name)]]

        def at(start, q):
            theta = start.copy()
            theta[free] = q
            return theta

        def cost_at(start, q, x0):
            return float(np.sum(np.asarray(self._residuals(at(start, q), mask, x0, *tail)) ** 2))

        def linearised_at(start, q, x0):
            return tuple(np.asarray(a) for a in self._linearised(at(start, q), directions, mask, x0, *tail))

        x0_start = warm.x0 if warm is not None and len(warm.x0) == n else data.x[:, 0]
        new = [a for a in fitted if a not in known]
        best = [None, None]  # the best fit with every new effect in its default form, and with another form
        starts = [[(row, form) for row in catalog[a].initial for form in range(max(1, len(catalog[a].forms)))]
                  for a in new]
        for combo in itertools.product(*starts):
            start = base.copy()
            for name, (row, form) in zip(new, combo):
                sl = self.slices[self.index(name)]
                start[sl] = np.r_[row, [form] * (catalog[name].size - len(row))]
            q, x0, rss = levenberg_marquardt(lambda q, x0: cost_at(start, q, x0),
                                             lambda q, x0: linearised_at(start, q, x0),
                                             np.clip(start[free], lo, hi), x0_start.copy(), lo, hi,
                                             iterations if screen is None else screen)
            other = any(form for _, form in combo)
            if best[other] is None or rss < best[other][3]:
                best[other] = (start, q, x0, rss)
        if screen is not None:  # converge the best screened start of each kind
            best = [None if b is None else (b[0], *levenberg_marquardt(
                lambda q, x0, start=b[0]: cost_at(start, q, x0), lambda q, x0, start=b[0]: linearised_at(start, q, x0),
                b[1], b[2], lo, hi, iterations)) for b in best]
        default, other = best  # the data must clearly prefer a second form to the default one
        if default is None or (other is not None and
                               n_x * data.mask.sum() * math.log(default[3] / other[3]) > FORM_EVIDENCE):
            default = other
        theta, q, x0, rss = default
        theta = theta.copy()
        theta[free] = q
        return Fit(active, theta, x0, rss, int(n_x * data.mask.sum()), len(free))
