"""Output-error fits of a grey-box model's effects to measured trajectories, by multiple shooting.

Each trajectory (a window of a flight, ``FlightLog.windows``) is simulated from its own initial state -- the
measured states and the hidden ones (an actuator's thrust state), all fitted -- under the *recorded*
controls, each sample advanced by its own logged time step, and the coefficients of the candidate effects
are fitted by nonlinear least squares on the simulated-versus-measured states, each weighted by its noise
level. Because the simulated states are driven only by the recorded controls, the regressors carry no
measurement noise, so closed-loop logs (controls computed from noisy measurements) do not bias the fit the way
equation-error regression on differentiated data does. Windows are not tied to each other (continuity is
left free): a long flight is then as well posed as many short ones, a gap costs nothing, and a window that
starts mid-manoeuvre gets the hidden state it really had instead of "settled on the first command". The
hidden initial states carry a weak prior (``HIDDEN_PRIOR``) at the model's ``hidden_start``, which only
decides them when no active effect uses them.
"""

import concurrent.futures
import dataclasses
import functools
import itertools
import math
import threading

import jax
import jax.numpy as jnp
import numpy as np

from reachsafe.errors import ReachsafeError
from reachsafe.identification.greybox import Effect, EffectValues, GreyBoxModel
from reachsafe.identification.logs import FlightLog
from reachsafe.identification.lsq import MAX_ITERATIONS, levenberg_marquardt
from reachsafe.identification.settings import SelectionSettings
from reachsafe.identification.statistics import normalised
from reachsafe.programs import StoredProgram, jaxpr_description
from reachsafe.runtime import require_x64
from reachsafe.systems import rk4

SUBSTEPS = 1
HIDDEN_PRIOR = 0.5
"""Prior standard deviation of a window's hidden initial state around the model's ``hidden_start`` (units of
the hidden state: for the quadrotor's thrust state, half of full thrust): negligible against a window's
samples when the hidden state is observable, and what fixes it when no active effect uses it."""
KEPT = 4
"""Picks of a log's trajectories and their arrays on the device kept with it (``TrajectoryData._kept``)."""
_KEPT_LOCK = threading.Lock()
FREE_COLUMNS = (4, 8)
"""Jacobian widths compiled: a fit of q parameters uses the smallest that holds q (or one column per entry of
the parameter vector), so one compilation serves most fits."""


def device_arrays(*arrays) -> tuple:
    """NumPy arrays on JAX's device as they are (``jax.device_put``: ``jnp.asarray`` compiles a small program for
    each new shape, a fresh process's first call to every one of them)."""
    return tuple(jax.device_put(np.asarray(a)) for a in arrays)


def at_once(function, items, threads: int) -> list:
    """``function`` of each of ``items``, in order, ``threads`` at a time (one: in turn, in this thread). Fits
    and evaluations are independent of each other and XLA runs without the GIL; the results do not depend on
    ``threads``."""
    items = list(items)
    if len(items) < 2 or threads < 2:
        return [function(item) for item in items]
    with concurrent.futures.ThreadPoolExecutor(threads) as pool:
        return list(pool.map(function, items))


@dataclasses.dataclass(frozen=True)
class TrajectoryData:
    """A log as padded arrays: x (N, T, n_x) measured states, u (N, T, n_u + n_s) controls and then the log's
    named signals (``FlightLog.signal_names``: the simulator's inputs, held over each step), t (N, T) time in flight
    (since the trajectory's flight began: ``FlightLog.origins``), mask (N, T) real samples, steps (N, T) the
    time from each sample to the next (0 on the last sample and the padding); ``hidden0`` (N, n_h) hidden
    states at the first sample (default: the model's ``hidden_start`` of the first control: the starting guess
    and prior of a fit)."""

    x: np.ndarray
    u: np.ndarray
    t: np.ndarray
    mask: np.ndarray
    dt: float
    hidden0: np.ndarray | None = None
    steps: np.ndarray | None = None

    def __post_init__(self):
        if self.steps is None:
            steps = np.zeros_like(self.t)
            steps[:, :-1] = np.maximum(np.diff(self.t, axis=1), 0.0)
            object.__setattr__(self, "steps", steps)

    @classmethod
    def of(cls, log: FlightLog) -> "TrajectoryData":
        """Padded arrays of ``log``; its excluded rows are masked and their values replaced by the nearest kept
        row's (they only serve as starting guesses)."""
        n, T = len(log), max(len(t) for t in log.t)
        inputs = log.u if log.signals is None else tuple(np.hstack([u, w]) for u, w in zip(log.u, log.signals))
        n_x, n_u = log.x[0].shape[1], inputs[0].shape[1]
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
            x[i, :m], u[i, :m], t[i, :m], mask[i, :m] = xi, inputs[i], log.t[i] - log.origins[i], keep
            x[i, m:], u[i, m:], t[i, m:] = xi[-1], inputs[i][-1], t[i, m - 1]
        return cls(x, u, t, mask, log.dt)

    def _kept(self, kind: str, key, make):
        """``make()``, kept with the log under ``key`` (the last ``KEPT`` of each ``kind``): the data do not change
        (the dataclass is frozen, and nothing writes into its arrays)."""
        with _KEPT_LOCK:  # fits run in threads
            kept = self.__dict__.setdefault(f"_{kind}", {})  # a frozen dataclass can hold a cache in its __dict__
            if key not in kept:
                if len(kept) >= KEPT:
                    kept.pop(next(iter(kept)))
                kept[key] = make()
            return kept[key]

    def pick(self, rows) -> "TrajectoryData":
        """The trajectories ``rows`` (the same object for the rows of a recent pick: a selection's screens use one
        pick, and what is kept with it is made once)."""
        rows = np.asarray(rows)
        return self._kept("picked", (rows.dtype.str, rows.shape, rows.tobytes()), lambda: TrajectoryData(
            self.x[rows], self.u[rows], self.t[rows], self.mask[rows], self.dt,
            None if self.hidden0 is None else self.hidden0[rows], self.steps[rows]))

    def on_device(self, hidden0, sigma) -> tuple:
        """The arrays a fit's programs take, on JAX's device: the hidden initial states ``hidden0`` (N, n_h), u, t,
        steps, the measured states (N, T n_x) and their weights (mask / ``sigma``), made once per ``hidden0`` and
        ``sigma``."""
        hidden0, sigma = np.asarray(hidden0, float), np.asarray(sigma, float)
        n, T, n_x = self.x.shape
        return self._kept("on_device", tuple((a.shape, a.tobytes()) for a in (hidden0, sigma)), lambda: device_arrays(
            hidden0, self.u, self.t, self.steps, self.x.reshape(n, T * n_x),
            (self.mask[..., None] / sigma).reshape(n, T * n_x)))


CONVERGED = ("converged", "stalled", "no descent")


@dataclasses.dataclass(frozen=True)
class Fit:
    """A fitted model: active effect names, the full parameter vector, per-trajectory initial states (N, n_x +
    n_h: measured, then hidden), weighted residual sum of squares ``rss`` over ``n`` residuals, its BIC, the
    ``status`` its optimiser stopped with (``converged`` unless it ran out of iterations; ``diverged``, with
    rss = +inf, where every start's simulation did), and ``forms``: the form index of each active effect that
    has several (``Effect.forms``; an effect not in it is in its first form)."""

    active: tuple
    theta: np.ndarray
    x0: np.ndarray
    rss: float
    n: int
    n_params: int
    status: str = "converged"
    forms: dict = dataclasses.field(default_factory=dict)

    @property
    def converged(self) -> bool:
        """Did the fit reach a minimum (``levenberg_marquardt``'s status is not "iteration limit")?"""
        return self.status in CONVERGED

    @property
    def bic(self) -> float:
        return self.n * math.log(self.rss / self.n) + self.n_params * math.log(self.n)


def split_inputs(model: GreyBoxModel, effects: tuple, slices: tuple, signals: tuple, references: tuple):
    """``fn(theta, active, forms, inputs) -> (control, EffectValues)``: an input vector (the model's controls,
    then the log's named ``signals``) as the model's ``derivative`` takes it."""
    n_u = len(model.controls)

    def split(theta, active, forms, inputs):
        return inputs[:n_u], EffectValues(effects, slices, theta, active, forms,
                                          {name: inputs[n_u + j] for j, name in enumerate(signals)},
                                          dict(zip(signals, references)))
    return split


@functools.lru_cache(maxsize=32)
def _simulator(model: GreyBoxModel, effects: tuple, signals: tuple = (), references: tuple = ()):
    """Jitted simulation of the model with every candidate effect (switched on by ``active``, each in its form of
    ``forms``), RK4 with SUBSTEPS per sample under zero-order hold of the inputs (controls and the named
    ``signals``, with their ``references``), each sample advanced by its own step.
    ``simulate(theta, active, forms, s0, u, t, steps)`` returns the full states (N, T, n_x + n_h) at the sample
    times from full initial states s0 (N, n_x + n_h); also jitted residuals and Jacobians for the fit. All three
    are ``StoredProgram``s: a later process loads each shape's traced program instead of tracing it again."""
    slices, start = [], 0
    for e in effects:
        slices.append(slice(start, start + len(e.params)))
        start += len(e.params)
    slices = tuple(slices)
    n_x = len(model.states)
    split = split_inputs(model, effects, slices, signals, references)

    @jax.jit
    def simulate(theta, active, forms, s0, u, t, steps):
        def one(s0_i, u_i, t_i, steps_i):
            def advance(s, inputs):
                u_t, t_t, dt = inputs
                control, values = split(theta, active, forms, u_t)
                h = dt / SUBSTEPS
                new = s
                for j in range(SUBSTEPS):
                    new = rk4(lambda state, time: model.derivative(state, control, time, values), new, t_t + j * h, h)
                return new, s
            _, states = jax.lax.scan(advance, s0_i, (u_i, t_i, steps_i))
            return states
        return jax.vmap(one)(s0, u, t, steps)

    def residual_one(theta, active, forms, s0_i, h0_i, u_i, t_i, steps_i, xm_i, wt_i):
        states = simulate(theta, active, forms, s0_i[None], u_i[None], t_i[None], steps_i[None])[0]
        prior = (s0_i[n_x:] - h0_i) / HIDDEN_PRIOR
        return jnp.concatenate([(states[:, :n_x].reshape(-1) - xm_i) * wt_i, prior])

    def linearised_one(theta, directions, active, forms, x0_i, *rest):
        """Residuals and their Jacobians along the columns of ``directions`` (the free parameters) and x0, in one
        simulation (the residuals ride along as the forward pass's auxiliary output)."""
        def along(c, x0):
            r = residual_one(theta + directions @ c, active, forms, x0, *rest)
            return r, r
        (jq, jx), r = jax.jacfwd(along, (0, 1), has_aux=True)(jnp.zeros(directions.shape[1]), x0_i)
        return r, jq, jx

    def description():
        """The model's derivative and its tangent, as JAX sees them: all the programs are made of besides
        reachsafe's own code (``StoredProgram``)."""
        def derivative(theta, active, forms, s, u, t):
            control, values = split(theta, active, forms, u)
            return model.derivative(s, control, t, values)

        def tangent(theta, active, forms, s, u, t, d_theta, d_s):
            return jax.jvp(lambda q, x: derivative(q, active, forms, x, u, t), (theta, s), (d_theta, d_s))
        size, n_s = slices[-1].stop if slices else 0, n_x + model.n_hidden
        q, x, u = np.zeros(size), np.zeros(n_s), np.zeros(len(model.controls) + len(signals))  # numpy: no eager JAX
        active, forms = np.zeros(len(effects)), np.zeros(len(effects), np.int32)
        parts = [jaxpr_description(jax.make_jaxpr(derivative)(q, active, forms, x, u, 0.0)),
                 jaxpr_description(jax.make_jaxpr(tangent)(q, active, forms, x, u, 0.0, q, x))]
        return None if None in parts else "\n".join(parts)

    axes = (None, None, None, 0, 0, 0, 0, 0, 0, 0)
    stored = functools.partial(StoredProgram, description=functools.cache(description))
    residuals = stored(jax.jit(jax.vmap(residual_one, in_axes=axes)), "residuals")
    linearised = stored(jax.jit(jax.vmap(linearised_one, in_axes=(None,) + axes)), "linearised")
    return stored(simulate, "simulate"), slices, residuals, linearised


def _identifier_of(model, candidates: tuple, shapes: bool, constrained: bool, settings,
                   optimiser=None, signals: tuple = (), references: tuple = ()) -> "Identifier":
    """An ``Identifier`` of ``model`` over the ``Effect``s ``candidates`` (how one is unpickled)."""
    identifier = Identifier.__new__(Identifier)
    identifier._build(model, candidates, shapes, constrained, settings, optimiser, signals, references)
    return identifier


class Identifier:
    """Fits the effects of a grey-box model to trajectories (output error).

    Parameters
    ----------
    model
        the ``GreyBoxModel``.
    effects
        names of candidate effects (default: the model's whole catalog).
    settings
        the ``SelectionSettings`` its form choices and screens follow (default: the defaults).
    optimiser
        the bounded least-squares solver, ``fn(cost, linearised, q, x0, lo, hi, iterations) -> (q,
        x0, rss, status)`` (default: ``lsq.levenberg_marquardt``).
    signals
        the named signals of the logs it fits (``FlightLog.signal_names``, in that order) and
        ``references`` their medians (``FlightLog.signal_references``); ``of_log`` takes both from a log.
        The default candidates are the catalog's effects that read no signal but these.

    ``candidates`` are the names of the candidate effects; ``effects`` the candidates and, with ``shapes``,
    their flexible ``shape``s after them (``Effect.shape``: fitted only in the selection's shape check, never
    named; ``flexible()`` is that identifier, kept apart so that ordinary fits do not carry the extra terms).
    """

    def __init__(self, model: GreyBoxModel, effects=None, shapes: bool = False, constrained: bool = True,
                 settings=None, optimiser=None, signals=(), references=None):
        catalog, signals = model.catalog, tuple(signals)
        names = tuple(n for n in catalog if set(catalog[n].signals) <= set(signals)) if effects is None else \
            tuple(effects)
        unknown = [n for n in names if n not in catalog]
        if unknown:
            raise ReachsafeError(f"unknown effect(s) {unknown}; the catalog of {model.name} has {sorted(catalog)}")
        references = (1.0,) * len(signals) if references is None else tuple(float(r) for r in references)
        self._build(model, tuple(catalog[n] for n in names), shapes, constrained, settings, optimiser, signals,
                    references)

    @classmethod
    def of_log(cls, model: GreyBoxModel, log: FlightLog, effects=None, **options) -> "Identifier":
        """An identifier for ``log``'s inputs: its named signals and their references."""
        return cls(model, effects, signals=log.signal_names, references=log.signal_references, **options)

    def __reduce__(self):
        """Pickled as what it is made of, the candidate ``Effect``s themselves (a worker process need not have
        them in its catalog); its compiled programs are made again where it is unpickled."""
        return _identifier_of, (self.model, self.effects[:len(self.candidates)], self._flexible is self,
                                self.constrained, self.settings, self.optimiser, self.signals, self.references)

    def _build(self, model, candidates: tuple, shapes: bool, constrained: bool, settings, optimiser,
               signals: tuple = (), references: tuple = ()) -> None:
        require_x64("identification")
        self.settings = SelectionSettings() if settings is None else settings
        self.model, self.constrained = model, constrained
        self.optimiser = levenberg_marquardt if optimiser is None else optimiser
        self.candidates = tuple(e.name for e in candidates)
        if len(references) != len(signals) or len(set(signals)) != len(signals):
            raise ReachsafeError(f"signals {list(signals)} need distinct names and one reference each, got "
                                 f"{list(references)}")
        self.signals, self.references = signals, references
        for e in candidates:
            if e.curve is not None and e.curve_of not in model.controls:
                raise ReachsafeError(f"effect {e.name!r}: its curve runs over {e.curve_of!r}, which is not a control "
                                     f"of {model.name} ({list(model.controls)})")
            missing = [name for name in e.signals if name not in signals]
            if missing:
                raise ReachsafeError(f"effect {e.name!r} reads the logged signal(s) {missing}, which the log does "
                                     f"not name (its signals: {list(signals) or 'none'}; reachsafe identify "
                                     f"--signal {missing[0]}=COLUMN)")
        extra = tuple(e.shape for e in candidates if e.shape is not None) if shapes else ()
        self.effects: tuple[Effect, ...] = candidates + extra
        self.simulate, self.slices, self._residuals, self._linearised = _simulator(model, self.effects, signals,
                                                                                   references)
        self.size = sum(len(e.params) for e in self.effects)
        self._flexible = self if shapes else None

    def index(self, name: str) -> int:
        return [e.name for e in self.effects].index(name)

    def shapes(self, active) -> tuple:
        """Names of the flexible shapes of the ``active`` effects that have one."""
        return tuple(e.shape.name for e in self.effects if e.name in active and e.shape is not None)

    def flexible(self) -> "Identifier":
        """The same candidates with their flexible shapes (made once)."""
        if self._flexible is None:
            self._flexible = _identifier_of(self.model, self.effects[:len(self.candidates)], True, self.constrained,
                                            self.settings, self.optimiser, self.signals, self.references)
        return self._flexible

    def unconstrained(self) -> "Identifier":
        """The same candidates searched over their whole search ranges, physical or not (to tell what the data
        ask for beyond the physical ranges)."""
        return _identifier_of(self.model, self.effects[:len(self.candidates)], False, False, self.settings,
                              self.optimiser, self.signals, self.references)

    def widen(self, fit: Fit) -> Fit:
        """``fit`` as a fit of ``flexible()`` (the shapes' entries at their starting values)."""
        flexible = self.flexible()
        theta = flexible._initial_theta()
        theta[:len(fit.theta)] = fit.theta
        return dataclasses.replace(fit, theta=theta)

    def active_mask(self, active):
        return jax.device_put(np.array([1.0 if e.name in active else 0.0 for e in self.effects]))

    def form_vector(self, forms: dict):
        """Each effect's form index (``Fit.forms``; 0 for the others), as the simulator takes them."""
        return jax.device_put(np.array([forms.get(e.name, 0) for e in self.effects], np.int32))


    def values(self, fit: Fit, signals=None) -> EffectValues:
        """The effects as ``fit`` has them, as the model's ``derivative`` takes them (``signals``: name -> value
        of each signal, default its reference)."""
        signals = dict(zip(self.signals, self.references), **(signals or {}))
        return EffectValues(self.effects, self.slices, jax.device_put(fit.theta), self.active_mask(fit.active),
                            self.form_vector(fit.forms), signals, dict(zip(self.signals, self.references)))

    def _initial_theta(self):
        """The full parameter vector at every effect's first starting values."""
        return np.concatenate([np.asarray(e.initial[0], float) for e in self.effects])

    def hidden0(self, data: TrajectoryData) -> np.ndarray:
        """The hidden initial states of ``data`` (every fit and simulation starts here, so the data's inputs are
        checked here: the model's controls, then this identifier's signals)."""
        n_u = len(self.model.controls)
        if data.u.shape[-1] != n_u + len(self.signals):
            raise ReachsafeError(f"the data carry {data.u.shape[-1]} inputs per sample; this identifier takes the "
                                 f"{n_u} control(s) of {self.model.name} and the signals {list(self.signals)} "
                                 "(Identifier.of_log makes one for a log's signals)")
        return np.asarray(self.model.hidden_start(data.u[:, 0, :n_u])) if data.hidden0 is None else data.hidden0

    def start(self, data: TrajectoryData, x0=None) -> np.ndarray:
        """Full initial states (N, n_x + n_h): ``x0`` (default: the first measured states), with the hidden part
        from ``data.hidden0`` where ``x0`` has only the measured states."""
        x0 = data.x[:, 0] if x0 is None else np.asarray(x0)
        return x0 if x0.shape[1] > data.x.shape[2] else np.concatenate([x0, self.hidden0(data)], 1)

    def simulate_states(self, fit: Fit, data: TrajectoryData, x0=None):
        """Simulated (N, T, n_x + n_h) states of ``data``'s trajectories under ``fit`` from ``x0`` (default: the
        fit's initial states; measured states only take the hidden ones from ``data``)."""
        s0 = self.start(data, fit.x0 if x0 is None else x0)
        return np.asarray(self.simulate(*device_arrays(fit.theta), self.active_mask(fit.active),
                                        self.form_vector(fit.forms), *device_arrays(s0, data.u, data.t, data.steps)))

    def coefficients(self, fit: Fit, name: str) -> dict:
        """The fitted values of the parameters that effect ``name`` uses in its fitted form."""
        i = self.index(name)
        e, values = self.effects[i], fit.theta[self.slices[i]]
        return {e.params[j]: float(values[j]) for j in e.used(fit.forms.get(name, 0))}

    def form(self, fit: Fit, name: str) -> str | None:
        """The name of the form of effect ``name`` that ``fit`` uses (None for an effect with one form)."""
        forms = self.effects[self.index(name)].forms
        return forms[fit.forms.get(name, 0)] if forms else None

    def _problem(self, data: TrajectoryData, sigma, active, fitted, forms: dict):
        """What a fit of the ``fitted`` parameters with the ``active`` effects on, in their ``forms``, needs: the
        free entries of the parameter vector, their bounds, the active mask, the form vector, the data arrays and
        the Jacobian directions."""
        free, lo, hi = [], [], []
        for a in fitted:
            i = self.index(a)
            e = self.effects[i]
            bounds = e.fit_bounds(self.constrained)
            for j in e.used(forms.get(a, 0)):
                free.append(self.slices[i].start + j)
                lo.append(bounds[j][0])
                hi.append(bounds[j][1])
        free, lo, hi = np.array(free, int), np.array(lo, float), np.array(hi, float)
        tail = data.on_device(self.hidden0(data), sigma)
        width = min([w for w in FREE_COLUMNS if w >= len(free)] + [self.size])
        directions = np.zeros((self.size, max(width, len(free))))
        directions[free, np.arange(len(free))] = 1.0
        return free, lo, hi, self.active_mask(active), self.form_vector(forms), tail, jax.device_put(directions)

    def jacobian(self, data: TrajectoryData, sigma, fit: Fit):
        """Weighted residuals (N, m) of ``fit`` and their Jacobians (N, m, n_q) in its fitted coefficients and
        (N, m, n_x + n_h) in each trajectory's initial state (the m residuals end with the hidden-state prior)."""
        free, _, _, mask, forms, tail, directions = self._problem(data, sigma, fit.active, fit.active, fit.forms)
        r, jq, jx = (np.asarray(a) for a in self._linearised(fit.theta, directions, mask, forms, fit.x0, *tail))
        return r, jq[:, :, :len(free)], jx

    def covariance(self, data: TrajectoryData, sigma, fit: Fit, columns=None) -> np.ndarray:
        """The cluster-robust sandwich covariance of the fitted coefficients (in ``coefficients`` order, effect by
        effect) at the fit, one Jacobian: A^-1 (sum_i s_i s_i^T) A^-1 with the trajectories as clusters, each
        trajectory's initial state profiled out (its Schur complement), so correlated residuals within a window and
        noise levels that differ from the estimate do not make it too small (with no more windows than
        coefficients it is singular, and the classical covariance A^-1 rss / dof stands in). ``columns``: indices
        (in that order)
        of the coefficients left free, the others held at their fitted values (a conditional covariance)."""
        r, jq, jx = self.jacobian(data, sigma, fit)
        if columns is not None:
            jq = jq[:, :, list(columns)]
        coupling = np.linalg.pinv(np.einsum("nmi,nmj->nij", jx, jx)) @ np.einsum("nmi,nmj->nij", jx, jq)
        profiled = jq - np.einsum("nmi,nij->nmj", jx, coupling)
        A = np.einsum("nmi,nmj->ij", profiled, profiled)
        scores = np.einsum("nmi,nm->ni", profiled, r)
        n = len(scores)
        A_inv = np.linalg.pinv(A)
        if n <= A.shape[0]:  # fewer windows than coefficients: the sandwich is singular; the classical covariance
            return A_inv * float(np.sum(r ** 2)) / max(int(np.count_nonzero(r)) - A.shape[0], 1)
        return A_inv @ (scores.T @ scores) @ A_inv * n / max(n - 1, 1)

    def correlation(self, data: TrajectoryData, sigma, fit: Fit) -> np.ndarray:
        """The correlation matrix of the fitted coefficients (``covariance`` normalised)."""
        return normalised(self.covariance(data, sigma, fit))


    def fit(self, data: TrajectoryData, sigma, active=(), warm: Fit | None = None,
            initial_states_only: bool = False, iterations: int | None = None, screen: int | None = None,
            forms: dict | None = None) -> Fit:
        """Least-squares fit of the ``active`` effects' parameters and every trajectory's initial state.

        ``warm`` supplies starting values for the effects it has active (and the initial states, if it has one
        per trajectory of ``data``); effects new to it start from each of their starting rows and forms (a
        profile over their nonlinear parameters) and the best fit is kept. ``initial_states_only`` keeps
        ``warm``'s parameters; ``iterations`` caps the Levenberg-Marquardt steps (default ``MAX_ITERATIONS``;
        1: a screening step); ``screen`` gives every start that many steps and converges only the best of each
        combination of forms; ``forms`` ({name: form index}) holds new effects to one of their forms."""
        iterations = MAX_ITERATIONS if iterations is None else iterations
        plan = FitPlan.of(self, data, sigma, tuple(active), warm, initial_states_only, iterations, screen,
                          forms or {})
        fits = {kind: plan.as_fit(attempt) for kind, attempt in plan.best_of_each_kind().items()}
        default = fits.pop((0,) * len(plan.new), None)
        other = min(fits.values(), key=lambda f: f.bic) if fits else None
        if default is None or (other is not None and self.settings.form_wins(self, data, sigma, default, other)):
            default = other  # the data must clearly prefer another form to the default one
        return plan.diverged() if default is None else default


@dataclasses.dataclass(frozen=True)
class Start:
    """Where one start of a fit begins: the full parameter vector and the form of each effect."""

    theta: np.ndarray
    forms: dict


@dataclasses.dataclass(frozen=True)
class Attempt:
    """A start run by Levenberg-Marquardt: its ``start``, the fitted free parameters ``q``, the initial states
    ``x0``, the weighted residual sum of squares and the optimiser's status."""

    start: Start
    q: np.ndarray
    x0: np.ndarray
    rss: float
    status: str


@dataclasses.dataclass
class FitPlan:
    """One call of ``Identifier.fit``: the effects it fits, its starts (each new effect from each of its
    starting rows and forms), the windows the starts run on (a spread sample when they are screened) and the
    fit problems, made once per combination of forms.

    ``kinds`` are the combinations of the new effects' forms, ``starts`` the starts in the same order."""

    identifier: "Identifier"
    data: TrajectoryData
    sigma: object
    active: tuple
    fitted: tuple
    new: list
    kinds: list
    starts: list
    x0_start: np.ndarray
    sample: np.ndarray
    iterations: int
    screen: int | None
    base: Start
    problems: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def of(cls, identifier, data, sigma, active, warm, initial_states_only, iterations, screen, forms) -> "FitPlan":
        fitted = () if initial_states_only else active
        base = cls.base_start(identifier, active, warm)
        known = () if warm is None else warm.active
        new = [a for a in fitted if a not in known]
        brief = identifier.settings.screen_start_steps
        combos = cls.combinations(identifier, new, forms, first_only=iterations <= brief and screen is None)
        if screen is None and iterations > brief and len(combos) > 2:
            screen = brief  # many starts: screen them all, converge the best of each kind
        n = data.x.shape[0]
        x0_start = warm.x0 if warm is not None and len(warm.x0) == n else identifier.start(data)
        sample = identifier.settings.screen_rows(n) if screen is not None else np.arange(n)
        plan = cls(identifier, data, sigma, active, fitted, new, [tuple(f for _, f in c) for c in combos], [],
                   x0_start, sample, iterations, screen, base)
        plan.starts = [plan.start_of(combo) for combo in combos]
        for start in plan.starts:  # every problem made before the starts run at once
            plan.problem(start.forms), plan.problem(start.forms, plan.part)
        return plan

    @staticmethod
    def base_start(identifier, active, warm) -> Start:
        """Every effect's first starting values, those ``warm`` has active taken from it, with their forms."""
        theta = identifier._initial_theta()
        known = () if warm is None else warm.active
        for name in known:
            theta[identifier.slices[identifier.index(name)]] = warm.theta[identifier.slices[identifier.index(name)]]
        return Start(theta, {name: form for name, form in ({} if warm is None else warm.forms).items()
                             if name in known and name in active})

    @staticmethod
    def combinations(identifier, new: list, forms: dict, first_only: bool) -> list:
        """Every combination of the ``new`` effects' (starting row, form): each form (or the one ``forms`` holds)
        from each starting row, or its first row only (a screen)."""
        catalog = {e.name: e for e in identifier.effects}
        choices = [[(row, form) for row in (catalog[a].initial[:1] if first_only else catalog[a].initial)
                    for form in range(max(1, len(catalog[a].forms))) if forms.get(a, form) == form] for a in new]
        return list(itertools.product(*choices))

    @property
    def part(self) -> str:
        """The windows the starts run on: "all", or the spread "sample" of a screen."""
        return "sample" if len(self.sample) < len(self.data.x) else "all"

    def windows(self, part: str) -> TrajectoryData:
        return self.data.pick(self.sample) if part == "sample" else self.data

    def start_of(self, combo) -> Start:
        """The start of a combination of the new effects' (starting row, form)."""
        theta, forms = self.base.theta.copy(), dict(self.base.forms)
        for name, (row, form) in zip(self.new, combo):
            theta[self.identifier.slices[self.identifier.index(name)]] = row
            if self.identifier.effects[self.identifier.index(name)].forms:
                forms[name] = form
        return Start(theta, forms)

    def problem(self, forms: dict, part: str = "all"):
        """``Identifier._problem`` in ``forms`` on ``part`` of the data (made once per combination)."""
        key = (part,) + tuple(sorted(forms.items()))
        if key not in self.problems:
            self.problems[key] = self.identifier._problem(self.windows(part), self.sigma, self.active, self.fitted,
                                                          forms)
        return self.problems[key]

    def run(self, start: Start, q, x0, steps: int, part: str = "all") -> Attempt:
        """Levenberg-Marquardt from ``start`` (free parameters ``q``, initial states ``x0``) for ``steps``."""
        free, lo, hi, mask, form_vector, tail, directions = self.problem(start.forms, part)
        identifier = self.identifier

        def at(q):
            theta = start.theta.copy()
            theta[free] = q
            return theta

        def cost(q, x0):
            with np.errstate(over="ignore", invalid="ignore"):  # a diverging start is skipped, not an error
                return float(np.sum(np.asarray(identifier._residuals(at(q), mask, form_vector, x0, *tail)) ** 2))

        def linearised(q, x0):
            return tuple(np.asarray(a) for a in identifier._linearised(at(q), directions, mask, form_vector, x0,
                                                                      *tail))
        return Attempt(start, *identifier.optimiser(cost, linearised, q, x0, lo, hi, steps))

    def first_run(self, start: Start) -> Attempt:
        free, lo, hi = self.problem(start.forms)[:3]
        return self.run(start, np.clip(start.theta[free], lo, hi), self.x0_start[self.sample],
                        self.iterations if self.screen is None else self.screen, self.part)

    def best_of_each_kind(self) -> dict:
        """The best start of each combination of forms of the new effects, by BIC (forms with more parameters
        pay for them), converged on every window where the starts were screened; a start whose simulation
        diverges is skipped, never kept."""
        settings = self.identifier.settings
        best, scores = {}, {}
        n_obs = self.data.x.shape[2] * float(self.windows(self.part).mask.sum())
        for kind, start, attempt in zip(self.kinds, self.starts, at_once(self.first_run, self.starts,
                                                                         settings.threads)):
            if not np.isfinite(attempt.rss):
                continue
            score = n_obs * np.log(max(attempt.rss, 1e-300)) + len(self.problem(start.forms)[0]) * np.log(n_obs)
            if score < scores.get(kind, np.inf):
                best[kind], scores[kind] = attempt, score
        if self.screen is not None:
            best = dict(zip(best, at_once(self.converged, list(best.values()), settings.threads)))
        return best

    def converged(self, attempt: Attempt) -> Attempt:
        """A screened start run to convergence on every window (the screened ones start where their screen left
        them)."""
        x0 = self.x0_start.copy()
        x0[self.sample] = attempt.x0
        return self.run(attempt.start, attempt.q, x0, self.iterations)

    def as_fit(self, attempt: Attempt) -> Fit:
        free = self.problem(attempt.start.forms)[0]
        theta = attempt.start.theta.copy()
        theta[free] = attempt.q
        return Fit(tuple(self.active), theta, attempt.x0, attempt.rss, int(self.data.x.shape[2] * self.data.mask.sum()),
                   len(free), attempt.status, dict(attempt.start.forms))

    def diverged(self) -> Fit:
        """Every start diverged: a fit that loses to every other (BIC +inf), never named."""
        free = self.problem(self.base.forms)[0]
        return Fit(self.active, self.base.theta, self.x0_start, math.inf, int(self.data.x.shape[2] *
                   self.data.mask.sum()), len(free), "diverged", dict(self.base.forms))
