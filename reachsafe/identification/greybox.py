"""Grey-box models: a base model with named candidate effects, the hypotheses about what it is missing.

A ``GreyBoxModel`` declares its measured states (all fitted, by output error), its controls, which state is
the specification's output, any hidden states that effects add (an actuator's internal state), and its
catalog of ``Effect``s. ``derivative`` is the continuous-time vector field of the full state (measured, then
hidden) with the active effects switched on (``EffectValues``: which are on, their parameters and forms);
everything else (fit, selection, bootstrap, held-out
evaluation) is generic (``reachsafe.identification``).
"""

import abc
import dataclasses
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp

from reachsafe.errors import ReachsafeError


@dataclasses.dataclass(frozen=True)
class Effect:
    """A named effect.

    Attributes
    ----------
    name
        its name in reports.
    params
        parameter names; ``initial`` starting values (several rows: starts of a profile over the
        nonlinear ones, the best fit wins); ``bounds`` (lo, hi) per parameter; ``units`` per parameter.
    term
        the effect's contribution ``term(p, *args)``, p its parameters and ``args`` what its model passes
        (``EffectValues.add_terms``); an effect that reads logged signals gets, after ``args``, each signal's
        value and then each one's reference (``signals``); an effect with forms gets its form's index last,
        ``term(p, *args, form)`` (a traced integer: one compiled simulator serves every form). None for an
        effect that acts through a hidden state.
    description
        what it means physically.
    hidden
        True if the effect acts through the model's hidden state (e.g. a first-order lag).
    physical
        (lo, hi) per parameter that its physics allows (drag >= 0, a time constant > 0), None for
        the search bounds. A fit outside it, or at a search bound, does not name the effect: it is
        evidence of structure the catalog's form does not have (``reachsafe.identification.selection``).
    forms
        names of alternative functional forms of the same physical effect (e.g. a lag on the command
        or on rotor speed), the data choose: every fit tries each and keeps the best. The form is a
        discrete choice of the fit (``Fit.forms``), never a parameter: ``term`` gets its index, and the
        model's ``derivative`` reads it with ``EffectValues.form``.
    shape
        a more flexible version of this effect's shape (a smooth basis: extra terms that are added on
        top of its form when selection checks whether a further effect is only soaking up the shape
        mismatch of this one); never named itself.
    null
        per parameter the value at which the effect vanishes (None: no such value); an effect whose
        95 % interval contains it on any parameter is never named.
    excitation
        what data would show this effect apart from others (named when it is confounded).
    form_params
        per form, the names of the parameters it uses (default: all of them for every form).
    curve
        for an effect whose coefficients may trade off over the range flown (a thrust curve's gain and
        offset near hover), ``curve(p, x, model, form)``: the quantity it changes as a function of the
        model's control ``curve_of`` (at p = 0, the model's own), ``curve_label`` what that is, with its unit.
        Such an effect is judged and reported by its curve (``reachsafe.identification.curves``).
    signals
        names of the logged signals the effect reads besides the model's states and controls (a battery
        voltage ``vbat``, a horizontal speed ``vh``: ``reachsafe identify --signal vh="sqrt(vx**2 + vy**2)"``).
        Its term gets each one's value at the sample and its reference (the median over the log that was
        read: ``FlightLog.signal_references``); it is a candidate only where the log has them all.
    acts_on
        the part of the model's equations its term belongs to ("" by default: added to the whole right
        hand side; a model names its parts, the quadrotor's "thrust": its thrust acceleration), and
        ``relative``: the term is a relative change of that part, which it multiplies by (1 + term), instead
        of an addition to it (a battery's voltage scales the whole thrust, a gain error in it included;
        ``EffectValues.add_terms`` and ``scale``).
    """

    name: str
    params: tuple
    initial: tuple
    bounds: tuple
    units: tuple
    term: Callable | None
    description: str
    hidden: bool = False
    physical: tuple | None = None
    forms: tuple = ()
    shape: "Effect | None" = None
    null: tuple | None = None
    excitation: str = ""
    form_params: tuple | None = None
    curve: Callable | None = None
    curve_of: str = ""
    curve_label: str = ""
    signals: tuple = ()
    acts_on: str = ""
    relative: bool = False

    def __post_init__(self):
        n = len(self.params)
        if not all(len(row) == n for row in self.initial) or len(self.bounds) != n or len(self.units) != n:
            raise ReachsafeError(f"effect {self.name!r}: initial, bounds and units need one entry per parameter")
        if (self.term is None) != self.hidden:
            raise ReachsafeError(f"effect {self.name!r}: give a term, or hidden=True, not both")
        if self.physical is not None and len(self.physical) != n:
            raise ReachsafeError(f"effect {self.name!r}: physical needs one (lo, hi) per parameter")
        if len(self.forms) == 1:
            raise ReachsafeError(f"effect {self.name!r}: give two or more forms, or none")
        if self.shape is not None and (self.shape.hidden or self.shape.forms or self.shape.shape is not None):
            raise ReachsafeError(f"effect {self.name!r}: its shape must be a plain term effect")
        if self.null is not None and len(self.null) != n:
            raise ReachsafeError(f"effect {self.name!r}: null needs one value (or None) per parameter")
        if self.form_params is not None and (len(self.form_params) != len(self.forms) or any(
                p not in self.params for names in self.form_params for p in names)):
            raise ReachsafeError(f"effect {self.name!r}: form_params needs, per form, names among {self.params}")
        if (self.curve is None) != (not self.curve_of):
            raise ReachsafeError(f"effect {self.name!r}: give a curve with the control it runs over (curve_of), "
                                 "or neither")
        if not isinstance(self.signals, tuple) or not all(isinstance(s, str) and s.isidentifier()
                                                          for s in self.signals):
            raise ReachsafeError(f"effect {self.name!r}: signals must be a tuple of names, got {self.signals!r}")
        if (self.signals or self.relative) and self.hidden:
            raise ReachsafeError(f"effect {self.name!r}: an effect that reads signals or is relative needs a term")

    def used(self, form: int) -> tuple:
        """Indices of the parameters that form ``form`` uses."""
        if self.form_params is None:
            return tuple(range(len(self.params)))
        return tuple(self.params.index(p) for p in self.form_params[form])

    def fit_bounds(self, constrained: bool) -> tuple:
        """Search bounds per parameter, cut to the physical range when ``constrained`` (a drag cannot go
        negative to make room for another effect)."""
        if not constrained or self.physical is None:
            return self.bounds
        return tuple((max(lo, plo), min(hi, phi)) for (lo, hi), (plo, phi) in zip(self.bounds, self.physical))

    def through_null(self, interval: dict) -> str | None:
        """Why the 95 % ``interval`` (parameter -> [lo, hi]) does not resolve the effect, or None."""
        for name, null in zip(self.params, self.null or ()):
            if null is not None and name in interval and interval[name][0] <= null <= interval[name][1]:
                lo, hi = interval[name]
                return f"the 95 % interval of {name}, [{lo:.4g}, {hi:.4g}], contains {null:g} (no effect)"
        return None

    def implausible(self, values, form: int = 0) -> str | None:
        """Why fitted ``values`` (one per parameter) cannot be this effect, or None: outside the range its
        physics allows, or within 0.1 % of the search range from a search bound that lies inside that range
        (the fit wanted to go further than the search let it; a bound that is also a physical limit, such as
        an exponential shape as the limit of a power law, may be reached)."""
        for i, (name, value) in enumerate(zip(self.params, values)):
            if i not in self.used(form):
                continue
            lo, hi = self.bounds[i]
            allowed = (lo, hi) if self.physical is None else self.physical[i]
            if not allowed[0] <= value <= allowed[1]:
                return f"{name} = {value:.4g} is outside the physical range [{allowed[0]:g}, {allowed[1]:g}]"
            near = 1e-3 * (hi - lo)
            if (value - lo <= near and lo > allowed[0]) or (hi - value <= near and hi < allowed[1]):
                return f"{name} = {value:.4g} sits at a bound of its search range [{lo:g}, {hi:g}]"
        return None


class EffectCatalog(Mapping):
    """A model's candidate effects by name: its built-in effects, made once when it is built (re-importing the
    model's module builds a fresh catalog), and effects a user adds with ``register``. The built-in names are
    reserved: they can be neither taken nor removed.

    Parameters
    ----------
    built_in : sequence of Effect
        The model's own effects.

    Examples
    --------
    >>> import dataclasses
    >>> from reachsafe.identification.greybox import Effect, EffectCatalog
    >>> drag = Effect("drag", ("c",), ((0.0,),), ((0.0, 1.0),), ("1/s",), lambda p, v: -p[0] * v, "drag")
    >>> catalog = EffectCatalog([drag])
    >>> _ = catalog.register(dataclasses.replace(drag, name="more_drag"))
    >>> list(catalog), catalog.unregister("more_drag"), list(catalog)
    (['drag', 'more_drag'], None, ['drag'])
    >>> catalog.unregister("drag")
    Traceback (most recent call last):
    reachsafe.errors.ReachsafeError: effect 'drag' is built in and cannot be removed
    """

    def __init__(self, built_in):
        self._built_in = {e.name: e for e in built_in}
        if len(self._built_in) != len(tuple(built_in)):
            raise ReachsafeError("the built-in effects need distinct names")
        self._added: dict = {}

    def register(self, effect: Effect) -> Effect:
        """Add ``effect`` (its name must be new)."""
        if effect.name in self:
            raise ReachsafeError(f"an effect named {effect.name!r} is already in the catalog"
                                 + (" (built in)" if effect.name in self._built_in else ""))
        self._added[effect.name] = effect
        return effect

    def unregister(self, name: str) -> None:
        """Remove the effect ``name`` that ``register`` added (a name not in the catalog is ignored)."""
        if name in self._built_in:
            raise ReachsafeError(f"effect {name!r} is built in and cannot be removed")
        self._added.pop(name, None)

    def __getitem__(self, name: str) -> Effect:
        return self._added[name] if name in self._added else self._built_in[name]

    def __iter__(self):
        return iter([*self._built_in, *self._added])

    def __len__(self):
        return len(self._built_in) + len(self._added)


class GreyBoxModel(abc.ABC):
    """A base model and its catalog of candidate effects (subclasses are frozen dataclasses: hashable, so the
    simulator compiled for a model is reused).

    Attributes (class or instance):
        name: the model's name (``reachsafe identify --model NAME``).
        states: names of the measured states, in log column order.
        controls: names of the controls; ``control_bounds``: (lo, hi) per control.
        output: index in ``states`` of the spec's output (held-out SSM distance, whiteness test).
        n_hidden: number of hidden states appended to the state.
        horizon: the spec's horizon [s]: the length of the held-out prediction windows.
        rotor_signal: for a multirotor whose first control is a thrust command normalised so that thrust ~
            omega^2, the name of the logged signal that would measure its rotor speed (a fraction of full
            speed); where a log names it, the report fits the lag from the command to it
            (``reachsafe.identification.rotors``). None: the model has no such actuator.
    """

    name: str
    states: tuple
    controls: tuple
    control_bounds: tuple
    output: int = 0
    n_hidden: int = 0
    horizon: float = 1.0
    rotor_signal: str | None = None

    @property
    @abc.abstractmethod
    def catalog(self) -> dict:
        """Candidate effects by name."""

    @abc.abstractmethod
    def derivative(self, s, u, t, effects: "EffectValues"):
        """ds/dt of the full state ``s`` (measured, then hidden) under control ``u`` at time in flight ``t`` (from
        the flight's first logged sample, in every window and segment of it: ``FlightLog.origins``), with the
        candidate effects as ``effects`` has them: which are on, their parameters and their forms
        (JAX-traceable)."""

    def hidden_start(self, u0):
        """Hidden states at the start of a log from its first control (default: zeros)."""
        return jnp.zeros(jnp.shape(u0)[:-1] + (self.n_hidden,))

    def describe(self) -> dict:
        """Parameters of the base model, for reports."""
        return {}


@dataclasses.dataclass(frozen=True)
class EffectValues:
    """The candidate effects as a model's ``derivative`` sees them: ``effects`` (the ``Effect``s, in the fit's
    order), ``theta`` all their parameters (``slices[i]``: those of ``effects[i]``), ``active`` 1.0 per effect
    switched on, 0.0 elsewhere, ``forms`` each effect's form index (0 for one form), and the logged signals at
    the sample: ``signals`` (name -> value) and their ``references`` (name -> the log's median); all but
    ``effects``, ``slices`` and ``references`` may be traced."""

    effects: tuple
    slices: tuple
    theta: object
    active: object
    forms: object
    signals: Mapping = dataclasses.field(default_factory=dict)
    references: Mapping = dataclasses.field(default_factory=dict)

    def on(self, i: int):
        """Is ``effects[i]`` switched on (a traced bool)?"""
        return self.active[i] > 0

    def params(self, i: int):
        """The parameters of ``effects[i]``."""
        return self.theta[self.slices[i]]

    def form(self, i: int):
        """The index of ``effects[i]``'s form (a traced integer; 0 for an effect with one form)."""
        return self.forms[i]

    @property
    def hidden(self) -> tuple:
        """Indices of the effects that act through a hidden state."""
        return tuple(i for i, e in enumerate(self.effects) if e.hidden)

    def _term(self, i: int, args, like):
        """``effects[i]``'s term (zeros shaped like ``like`` where it is off, ``switched``), its signals, their
        references and its form after ``args``."""
        e = self.effects[i]
        extra = (*(self.signals[s] for s in e.signals), *(self.references[s] for s in e.signals),
                 *((self.forms[i],) if e.forms else ()))
        return switched(self.active[i], lambda: e.term(self.params(i), *args, *extra), like)

    def add_terms(self, total, *args, part: str = ""):
        """``total`` plus the ``term(p, *args)`` of every switched-on effect that adds one to ``part``
        (``Effect.acts_on``), in order, each as a real branch, shaped like ``total``; an effect's signals and
        their references follow ``args`` (``Effect.signals``)."""
        for i, e in enumerate(self.effects):
            if not e.hidden and not e.relative and e.acts_on == part:
                total = total + self._term(i, args, total)
        return total

    def scale(self, total, *args, part: str):
        """``total`` (the model's ``part``) times (1 + term) of every switched-on relative effect on it."""
        for i, e in enumerate(self.effects):
            if e.relative and e.acts_on == part:
                total = total * (1.0 + self._term(i, args, total))
        return total


def switched(on, term, like):
    """``term()`` where ``on`` (an effect's entry of the ``active`` mask) is 1, zeros shaped like ``like`` where
    it is 0, as a real branch: the mask is the same for every trajectory of a batch, so the simulator skips the
    terms of inactive effects instead of computing and discarding them (most of a fit's cost)."""
    return jax.lax.cond(on > 0, term, lambda: jnp.zeros_like(like))
