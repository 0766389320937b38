"""The extended model as level-set dynamics, from any grey-box model: its own ``derivative`` with a fit's effects.

``to_dynamics(identifier, fit)`` is what "extend the model" means for a model reachsafe has never seen: hj
dynamics of the measured states (and, where a fitted effect acts through them, the hidden states) under the
grey-box model's vector field with the fitted effects switched on. Where the field is affine in the control
(checked numerically at the fit's own window states, over the control box) it is split into drift and control
Jacobian, exactly (secants over the box: an affine function has no other), and hj's bang-bang optimum and
dissipation apply. Where it is affine in a monotone map of each control instead, f(x, u) = f(x, lo) +
sum_j G_j(x) c_j(u_j) with c_j rising from 0 at the box's lower bound to 1 at its upper one, the same for every
state (a rotor-speed lag, affine in sqrt(u)), the Hamiltonian p . f is monotone in each c_j: its optimum is the
same bang-bang corner, and hj's dissipation bound is |f(x, lo)| + sum_j |G_j(x)| (``separable``). Otherwise the
Hamiltonian is maximised over a grid of ``CONTROL_POINTS`` controls per axis (which holds the box's corners).

A logged signal that a fitted effect reads (a battery's voltage, the horizontal speed) is not a state of the
level sets: each is either fixed at a value the user gives or a disturbance over a range (by default the range
logged), against the controller: the Hamiltonian is max over the control grid of min over a grid of
``DISTURBANCE_POINTS`` values per signal (which holds the range's ends, where an effect monotone in its signal
has its worst case), and every rollout of the model holds it at its reference (``nominal_disturbance``).
``GreyBoxDynamics.signals`` says which each one is.
"""

import itertools
import weakref

import hj_reachability as hj
import jax
import jax.numpy as jnp
import numpy as np

from reachsafe.errors import ReachsafeError
from reachsafe.identification.identify import split_inputs

CONTROL_POINTS = 65
"""Controls per axis of the grid the Hamiltonian is maximised over where the field is not affine in them."""
DISTURBANCE_POINTS = 5
"""Values per signal of the grid the Hamiltonian is minimised over where a signal is a disturbance."""
AFFINE_TOLERANCE = 1e-9
"""Relative deviation from the secant model above which a field counts as not affine in its control."""


_DERIVATIVES = weakref.WeakKeyDictionary()


def _derivative(identifier):
    """``identifier.model.derivative`` with its effects, compiled once per identifier and shared by every fit's
    dynamics (the parameters, the active mask and the forms are arguments, not constants: a new fit compiles
    nothing)."""
    if identifier not in _DERIVATIVES:
        model = identifier.model
        split = split_inputs(model, identifier.effects, identifier.slices, identifier.signals, identifier.references)

        def derivative(state, inputs, time, theta, active, forms):
            control, values = split(theta, active, forms, inputs)
            return model.derivative(state, control, time, values)
        _DERIVATIVES[identifier] = jax.jit(derivative)
    return _DERIVATIVES[identifier]


def signal_roles(identifier, fit, signals) -> dict:
    """Each logged signal of ``identifier`` as the level sets take it: {name: {"value": v} (fixed) or {"range":
    [lo, hi]} (a disturbance)}, from ``signals`` (name -> a value or (lo, hi)); every signal a fitted effect
    reads must be given, the others stay at their reference (no active effect reads them)."""
    signals = dict(signals or {})
    unknown = sorted(set(signals) - set(identifier.signals))
    if unknown:
        raise ReachsafeError(f"signal(s) {unknown} are not signals of the fit (its signals: "
                             f"{list(identifier.signals) or 'none'})")
    read = {s for name in fit.active for s in identifier.effects[identifier.index(name)].signals}
    missing = sorted(read - set(signals))
    if missing:
        raise ReachsafeError(f"the fitted effects read the logged signal(s) {missing}: give each a value or a range "
                             "(lo, hi) for the level sets")
    roles = {}
    for name, reference in zip(identifier.signals, identifier.references):
        given = signals.get(name, reference)
        values = [float(v) for v in np.atleast_1d(np.asarray(given, dtype=float))]
        if len(values) not in (1, 2) or not all(np.isfinite(values)) or values != sorted(values):
            raise ReachsafeError(f"signal {name!r} needs a finite value or a range (lo, hi) with lo <= hi, got "
                                 f"{given!r}")
        roles[name] = {"value": values[0]} if len(values) == 1 or values[0] == values[1] else {"range": values}
    return roles


class GreyBoxDynamics(hj.ControlAndDisturbanceAffineDynamics):
    """hj dynamics of ``identifier.model`` with the effects of ``fit`` (``to_dynamics``).

    ``states`` names the state dimensions (the measured states, then the hidden ones where a fitted effect is
    hidden); ``affine`` whether the control enters affinely, ``separable`` whether it enters affinely or through
    a monotone map of each control (then ``open_loop_dynamics`` is f(x, lo) and ``control_jacobian`` the columns
    G_j = f(x, lo + span_j e_j) - f(x, lo), the field's change from each control's lower bound to its upper); the
    time is forward time plus ``flight_time`` (for effects that depend on time in flight). ``signals`` says how
    each logged signal enters (``signal_roles``): fixed at a value, or a disturbance over a range (then the
    Hamiltonian is taken over grids of both, never affine)."""

    def __init__(self, identifier, fit, flight_time: float = 0.0, control_points: int = CONTROL_POINTS,
                 signals=None):
        model = identifier.model
        lo = jnp.array([b[0] for b in model.control_bounds], dtype=float)
        hi = jnp.array([b[1] for b in model.control_bounds], dtype=float)
        self.signals = signal_roles(identifier, fit, signals)
        self._disturbed = [j for j, name in enumerate(identifier.signals) if "range" in self.signals[name]]
        self._fixed = jnp.array([self.signals[name].get("value", 0.0) for name in identifier.signals], dtype=float)
        d_lo, d_hi = (jnp.array([self.signals[identifier.signals[j]]["range"][k] for j in self._disturbed] or [0.0],
                                dtype=float) for k in (0, 1))
        self.identifier, self.fit, self.flight_time = identifier, fit, float(flight_time)
        self._theta, self._active = jnp.asarray(fit.theta), identifier.active_mask(fit.active)
        self._forms = identifier.form_vector(fit.forms)
        hidden = any(identifier.effects[identifier.index(name)].hidden for name in fit.active)
        self.n_measured = len(model.states)
        self.n = self.n_measured + (model.n_hidden if hidden else 0)
        self.states = tuple(model.states) + tuple(f"hidden_{i}" for i in range(self.n - self.n_measured))
        self._lo, self._span = lo, hi - lo
        axes = [np.linspace(float(a), float(b), control_points) for a, b in zip(lo, hi)]
        self._candidates = jnp.array(list(itertools.product(*axes)))
        self._disturbances = jnp.array(list(itertools.product(*[
            np.linspace(float(a), float(b), DISTURBANCE_POINTS) for a, b in zip(d_lo, d_hi)])))
        super().__init__("max", "min", hj.sets.Box(lo, hi), hj.sets.Box(d_lo, d_hi if self._disturbed else d_lo))
        if self._disturbed:  # rollouts hold each disturbance signal at its reference, clipped into its range
            references = [identifier.references[j] for j in self._disturbed]
            self.nominal_disturbance = jnp.clip(jnp.array(references, dtype=float), d_lo, d_hi)
        probes = np.asarray(fit.x0, dtype=float)[:64, :self.n] if len(fit.x0) else np.zeros((1, self.n))
        if probes.ndim != 2 or probes.shape[1] != self.n:
            raise ReachsafeError(f"the fit's window initial states have shape {np.shape(fit.x0)}; the extended "
                                 f"model needs one column per state of {list(self.states)}")
        self.affine = not self._disturbed and self._is_affine(jnp.asarray(probes))
        self.separable = self.affine or not self._disturbed and self._is_separable(jnp.asarray(probes),
                                                                                    control_points)

    def field(self, state, control, time, disturbance=None):
        """d state / dt under ``control`` at forward time ``time`` (and, where signals are disturbances, their
        values ``disturbance``; default: each range's lower end): the grey-box model's ``derivative``."""
        model = self.identifier.model
        full = state if self.n == self.n_measured + model.n_hidden else jnp.concatenate(
            [state, jnp.zeros(model.n_hidden)])  # no fitted effect uses the hidden states: they stay out
        signals = self._fixed
        if self._disturbed:
            d = self.disturbance_space.lo if disturbance is None else disturbance
            signals = signals.at[jnp.array(self._disturbed)].set(d)
        return _derivative(self.identifier)(full, jnp.concatenate([control, signals]), self.flight_time + time,
                                            self._theta, self._active, self._forms)[:self.n]

    def _secants(self, state, time):
        """f at the box's lower corner and the secant slope along each control axis (exact when affine)."""
        f0 = self.field(state, self._lo, time)
        corners = self._lo + jnp.diag(self._span)
        slopes = jax.vmap(lambda u: self.field(state, u, time))(corners) - f0
        return f0, (slopes / self._span[:, None]).T

    def _is_affine(self, probes) -> bool:
        def deviation(state, u):
            f0, jacobian = self._secants(state, 0.0)
            exact = self.field(state, u, 0.0)
            return jnp.max(jnp.abs(exact - f0 - jacobian @ (u - self._lo)) / (1.0 + jnp.abs(exact)))
        picks = self._candidates[np.unique(np.linspace(0, len(self._candidates) - 1, 9).round().astype(int))]
        worst = jax.vmap(lambda s: jax.vmap(lambda u: deviation(s, u))(picks))(probes)
        if not bool(jnp.all(jnp.isfinite(worst))):
            raise ReachsafeError("the fitted model's vector field is not finite at the fit's own window states")
        return bool(jnp.max(worst) <= AFFINE_TOLERANCE)

    def _is_separable(self, probes, points: int) -> bool:
        """Is the field affine in a monotone map of each control (module docstring)? Each axis's profile c_j is
        fitted at its ``points`` grid values over the probe states; it must rise from 0 to 1, reproduce the
        field along the axis at every probe, and the axes' changes must add up at the corners and at the
        probes' picks of the control grid (within ``AFFINE_TOLERANCE``)."""
        n_u, lows = len(self._lo), self._lo
        f_lo = jax.vmap(lambda s: self.field(s, lows, 0.0))(probes)
        profiles, columns = [], []
        for j in range(n_u):
            values = self._lo[j] + self._span[j] * jnp.linspace(0.0, 1.0, points)
            along = jax.vmap(lambda v: lows.at[j].set(v))(values)
            change = jax.vmap(lambda s, f0: jax.vmap(lambda u: self.field(s, u, 0.0))(along) - f0)(probes, f_lo)
            column = change[:, -1]  # (S, n): G_j at each probe
            scale = jnp.sum(column ** 2)
            if not bool(jnp.isfinite(scale)) or float(scale) == 0.0:
                return False  # the field does not change along this control (or is not finite): no bang-bang
            profile = jnp.einsum("skn,sn->k", change, column) / scale
            fitted = profile[None, :, None] * column[:, None, :]
            if not float(jnp.max(jnp.abs(change - fitted) / (1.0 + jnp.abs(change + f_lo[:, None])))) <= \
                    AFFINE_TOLERANCE or not bool(jnp.all(jnp.diff(profile) >= -AFFINE_TOLERANCE)):  # NaN: not
                return False
            profiles.append(profile)
            columns.append(column)
        corners = [jnp.asarray(index) for index in itertools.product(*[(0, points - 1)] * n_u)]
        spread = np.unique(np.linspace(0, points ** n_u - 1, 9).round().astype(int))
        picks = corners + [jnp.asarray(np.unravel_index(k, (points,) * n_u)) for k in spread]
        for index in picks:
            u = self._lo + self._span * index / (points - 1)
            exact = jax.vmap(lambda s: self.field(s, u, 0.0))(probes)
            predicted = f_lo + sum(profiles[j][index[j]] * columns[j] for j in range(n_u))
            if not float(jnp.max(jnp.abs(exact - predicted) / (1.0 + jnp.abs(exact)))) <= AFFINE_TOLERANCE:
                return False  # a NaN anywhere is not separable
        return True

    def __call__(self, state, control, disturbance, time):
        if self.affine:
            return super().__call__(state, control, disturbance, time)
        return self.field(state, control, time, disturbance if self._disturbed else None)

    def open_loop_dynamics(self, state, time):
        f0, jacobian = self._secants(state, time)
        return f0 - jacobian @ self._lo if self.affine else f0

    def control_jacobian(self, state, time):
        jacobian = self._secants(state, time)[1]
        return jacobian if self.affine else jacobian * self._span[None, :]

    def disturbance_jacobian(self, state, time):
        return jnp.zeros((self.n, 1))

    def optimal_control_and_disturbance(self, state, time, grad_value):
        if self.separable:  # hj's corner of the box in u is the corner in the monotone map c
            return super().optimal_control_and_disturbance(state, time, grad_value)
        if self._disturbed:  # max over the controls of min over the signals' values
            values = jax.vmap(lambda u: jax.vmap(lambda d: grad_value @ self.field(state, u, time, d))(
                self._disturbances))(self._candidates)
            best = jnp.argmax(jnp.min(values, axis=1))
            return self._candidates[best], self._disturbances[jnp.argmin(values[best])]
        values = jax.vmap(lambda u: grad_value @ self.field(state, u, time))(self._candidates)
        return self._candidates[jnp.argmax(values)], jnp.zeros(1)

    def partial_max_magnitudes(self, state, time, value, grad_value_box):
        if self.affine:
            return super().partial_max_magnitudes(state, time, value, grad_value_box)
        if self.separable:  # |f(x, lo)| + sum_j |G_j(x)|: c_j spans [0, 1]
            f0, jacobian = self._secants(state, time)  # one evaluation of the secants for both terms
            return jnp.abs(f0) + jnp.abs(jacobian) @ self._span
        if self._disturbed:
            return jnp.max(jax.vmap(lambda u: jax.vmap(lambda d: jnp.abs(self.field(state, u, time, d)))(
                self._disturbances))(self._candidates), axis=(0, 1))
        return jnp.max(jax.vmap(lambda u: jnp.abs(self.field(state, u, time)))(self._candidates), axis=0)


def to_dynamics(identifier, fit, flight_time: float = 0.0, control_points: int = CONTROL_POINTS,
                signals=None) -> GreyBoxDynamics:
    """Level-set dynamics of the grey-box model of ``identifier`` extended by the effects of ``fit``.

    Parameters
    ----------
    identifier : Identifier
        The fitter the fit came from (its model, candidate effects and parameter layout).
    fit : Fit
        The selected fit (``EffectSelector.fit_``); its window initial states are where affinity is checked.
    flight_time : float
        Time in flight at the start of the horizon, for effects that depend on it.
    control_points : int
        Controls per axis of the grid over which a Hamiltonian that is not affine in the control is maximised.
    signals : dict, optional
        Per logged signal a fitted effect reads, a value (fixed) or a range (lo, hi): a disturbance against the
        controller (``EffectSelector`` passes the range logged unless the user fixes a value).

    Returns
    -------
    GreyBoxDynamics
        hj dynamics; wrap it as ``reachsafe.DiscretizedSystem(dynamics, dt, output_dims=(model.output,))`` for
        ``reachsafe.ModelSafeSets`` (the hidden states, where a fitted effect uses them, are the last dimensions).

    Raises
    ------
    ReachsafeError
        A vector field that is not finite at the fit's window states, window states without a column per
        state of the dynamics, or a signal a fitted effect reads without a value or range.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> import numpy as np
    >>> from reachsafe.identification.dynamics import to_dynamics
    >>> from reachsafe.cases.quadrotor import VerticalFlight
    >>> from reachsafe.identification import Fit, Identifier
    >>> identifier = Identifier(VerticalFlight(k=12.0))
    >>> theta = identifier._initial_theta()
    >>> theta[identifier.slices[identifier.index("quadratic_drag")]][0] = 0.1      # -0.1 v |v|
    >>> fit = Fit(("quadratic_drag",), theta, np.array([[1.0, 0.5, 0.8]]), 1.0, 1, 1)
    >>> dynamics = to_dynamics(identifier, fit)
    >>> dynamics.affine, dynamics.states, dynamics.open_loop_dynamics(jnp.array([1.0, 2.0]), 0.0)
    (True, ('z', 'vz'), Array([  2. , -10.2], dtype=float64))
    """
    return GreyBoxDynamics(identifier, fit, flight_time, control_points, signals)
