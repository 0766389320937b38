"""Flight logs recorded under a protocol (the experiment design and the logger: rate, clock jitter, lost samples,
mid-flight starts, ...), from any vehicle in vertical flight, and a verdict on what identification names from
them: for tests and experiments on protocols identification was not written on.

A vehicle is anything with ``hover`` (the command the controller believes hovers), ``start(z, v_z, thrust)``
(a state; ``thrust`` None: the rotors at hover speed), ``advance(state, u, dt)`` and ``measured(state)`` (true z,
v_z): RotorPy's multirotor (``reachsafe.cases.rotorpy_loop.vehicle``) or ``GreyBoxTruth``, the grey-box model
itself with catalog effects switched on (synthetic logs of each catalog effect under the same protocols). A
vehicle may log signals of its own besides (``logged(state, u) -> {name: value}``): ``OnBattery`` flies any
vehicle on a battery whose voltage sags and logs it.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from reachsafe.errors import ReachsafeError
from reachsafe.identification.greybox import EffectValues
from reachsafe.identification.identify import Identifier
from reachsafe.identification.settings import SelectionSettings

RESOLVED_EXCITATION = 0.15
"""Command excitation (fraction of hover) from which a log must resolve every true effect (``judge``)."""
TOLERANCE = 0.10
"""Largest relative error of a named true effect's coefficients (or ``probe`` quantities) that passes."""


@dataclasses.dataclass(frozen=True)
class Protocol:
    """How flight logs are recorded: the experiment design and the logger, for logs on protocols that
    identification was not written on.

    Attributes
    ----------
    flights, duration
        number of flights and seconds each.
    rate
        logger and controller rate [Hz]; ``jitter``: relative clock jitter (each step uniform within
        +-jitter of 1 / rate, the step the vehicle is advanced by); ``drop``: probability that the logger
        loses a sample (the vehicle flies on; the log has a gap).
    excitation
        amplitude of the random piecewise-constant command excitation, as a fraction of the hover
        command, changed every ``excitation_period`` s.
    kp, kd
        PD gains of the altitude controller, u = hover (1 + kp (z_ref - z) - kd v_z) + excitation, on
        the noisy measured state; the set point changes every ``setpoint_every`` s (a range) within
        ``setpoints`` [m].
    settled
        True: the rotors start settled on the first command; False: at hover speed whatever the first
        command (a log that starts mid-flight).
    noise
        std of the white noise on z [m] and v_z [m/s].
    """

    flights: int = 12
    duration: float = 2.0
    rate: float = 100.0
    jitter: float = 0.0
    drop: float = 0.0
    excitation: float = 0.25
    excitation_period: float = 0.1
    kp: float = 0.6
    kd: float = 0.4
    setpoint_every: tuple = (0.4, 1.0)
    setpoints: tuple = (0.5, 2.5)
    settled: bool = True
    noise: tuple = (0.003, 0.02)


def draw_protocol(rng, samples: int = 4000) -> Protocol:
    """A recording protocol drawn at random over what real logs show (for tests and experiments on protocols
    nobody tuned on): excitation 5-50 % of hover, PD gains, set points changed every 0.3-3 s, flights of 3-120 s
    (shortened to fit ``samples`` logged samples in all, at least two flights), half of them starting
    mid-flight with the rotors not settled, clock jitter up to 2 %, up to 1 % of samples lost by the logger,
    50-500 Hz (log-uniform)."""
    rate = float(np.exp(rng.uniform(np.log(50.0), np.log(500.0))))
    seconds = samples / rate
    duration = float(min(rng.uniform(3.0, 120.0), max(3.0, seconds / 2)))
    return Protocol(flights=max(2, int(round(seconds / duration))), duration=duration, rate=rate,
                    jitter=float(rng.uniform(0.0, 0.02)), drop=float(rng.choice([0.0, rng.uniform(0.0, 0.01)])),
                    excitation=float(rng.uniform(0.05, 0.5)), excitation_period=float(rng.uniform(0.05, 0.3)),
                    kp=float(rng.uniform(0.3, 1.2)), kd=float(rng.uniform(0.2, 0.8)),
                    setpoint_every=(float(rng.uniform(0.3, 1.0)), float(rng.uniform(1.0, 3.0))),
                    settled=bool(rng.uniform() < 0.5), noise=(float(rng.uniform(0.001, 0.005)),
                                                             float(rng.uniform(0.01, 0.03))))


def record(vehicle, protocol: Protocol, seed: int = 0) -> dict:
    """Long-format log columns (``trajectory``, ``t`` as logged, ``z``, ``vz``, ``u`` as commanded, clipped to
    [0, 1], and whatever the vehicle's ``logged`` gives, as it stands when the command is sent) of ``vehicle``
    flown under ``protocol``: read them with ``reachsafe.identification.from_columns`` as any logger's
    output."""
    p, hover = protocol, vehicle.hover
    rng = np.random.default_rng(seed)
    steps = int(round(p.duration * p.rate))
    rows = {"trajectory": [], "t": [], "z": [], "vz": [], "u": []}
    logged = getattr(vehicle, "logged", None)
    for flight in range(p.flights):
        state = vehicle.start(rng.uniform(*p.setpoints), 0.0)
        target, next_target, next_excitation = rng.uniform(*p.setpoints), rng.uniform(*p.setpoint_every), 0.0
        excitation, t, first = 0.0, 0.0, True
        for _ in range(steps):
            if t >= next_target:
                target, next_target = rng.uniform(*p.setpoints), t + rng.uniform(*p.setpoint_every)
            if t >= next_excitation - 1e-12:
                excitation, next_excitation = rng.uniform(-1, 1) * p.excitation * hover, t + p.excitation_period
            z_true, v_true = vehicle.measured(state)
            z = z_true + p.noise[0] * rng.standard_normal()
            v = v_true + p.noise[1] * rng.standard_normal()
            u = float(np.clip(hover * (1 + p.kp * (target - z) - p.kd * v) + excitation, 0.0, 1.0))
            if rng.uniform() >= p.drop:
                values = {"trajectory": flight, "t": t, "z": z, "vz": v, "u": u,
                          **(logged(state, u) if logged else {})}
                for key, value in values.items():
                    rows.setdefault(key, []).append(value)
            if first and p.settled:
                state = vehicle.start(z_true, v_true, u)
            first = False
            dt = (1 + p.jitter * rng.uniform(-1, 1)) / p.rate
            state = vehicle.advance(state, u, dt)
            t += dt
    return {key: np.asarray(values, float) for key, values in rows.items()}


class GreyBoxTruth:
    """A vehicle whose true dynamics are the grey-box ``model``'s own ``derivative`` with catalog ``effects``
    switched on ({name: (form or None, {parameter: value})}, the other parameters at their first starting
    values), integrated with RK4 in ``substeps`` steps per logged step; time in flight from each flight's start.
    The controller believes the model's hover command, -g / k."""

    def __init__(self, model, effects: dict, substeps: int = 4):
        identifier = Identifier(model, effects=tuple(effects) or None)  # no effect: the whole catalog, all off
        theta, forms = identifier._initial_theta(), {}
        for name, (form, values) in effects.items():
            i = identifier.index(name)
            effect = identifier.effects[i]
            unknown = sorted(set(values) - set(effect.params))
            if unknown or (form is not None and form not in effect.forms):
                raise ReachsafeError(f"{name}: unknown parameter(s) {unknown} or form {form!r}; it has "
                                     f"{list(effect.params)} and forms {list(effect.forms)}")
            block = theta[identifier.slices[i]]
            for param, value in values.items():
                block[effect.params.index(param)] = value
            if effect.forms:
                forms[name] = effect.forms.index(form or effect.forms[0])
            theta[identifier.slices[i]] = block
        self.model, self.effects, self.hover = model, dict(effects), -model.g / model.k
        values = EffectValues(identifier.effects, identifier.slices, jnp.asarray(theta),
                              identifier.active_mask(tuple(effects)), identifier.form_vector(forms))

        def f(state, u, t):
            return model.derivative(state, u, t, values)

        def advance(state, u, t, dt):
            h, u = dt / substeps, jnp.reshape(u, (1,))
            for j in range(substeps):
                tj = t + j * h
                k1 = f(state, u, tj)
                k2 = f(state + h / 2 * k1, u, tj + h / 2)
                k3 = f(state + h / 2 * k2, u, tj + h / 2)
                k4 = f(state + h * k3, u, tj + h)
                state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            return state
        self._advance = jax.jit(advance)

    def start(self, z, vz, thrust=None):
        """(z, v_z, hidden states, time in flight); the hidden thrust state at ``thrust`` (default hover)."""
        hidden = np.full(self.model.n_hidden, self.hover if thrust is None else float(np.clip(thrust, 0.0, 1.0)))
        return np.r_[float(z), float(vz), hidden], 0.0

    def advance(self, state, u, dt):
        s, t = state
        return np.asarray(self._advance(jnp.asarray(s), float(u), float(t), float(dt))), t + dt

    @staticmethod
    def measured(state):
        return float(state[0][0]), float(state[0][1])


class OnBattery:
    """``vehicle`` flown on a battery: every command reaches the motors scaled by the voltage, as thrust
    ~ rotor speed^2 with rotor speed ~ the voltage applied, u (V / v_ref)^2 (clipped to 1), where V is the
    pack's open-circuit voltage less its sag under load, V = V_oc - sag u, and V_oc drains with the charge
    drawn, V_oc' = -drain u. Each flight starts on a pack charged to a voltage drawn from ``charged``; the
    voltage is logged as ``vbat`` (with what the vehicle logs). The true law is the power form of
    ``battery_voltage`` with n = ``exponent`` (2; 0: the voltage is logged but changes nothing), referred to
    v_ref: against the log's median voltage V_med, a thrust gain error (V_med / v_ref)^n - 1 besides."""

    def __init__(self, vehicle, v_ref: float = 3.9, sag: float = 0.3, drain: float = 0.02,
                 charged: tuple = (3.7, 4.2), exponent: float = 2.0, seed: int = 0):
        self.vehicle, self.v_ref, self.sag, self.drain, self.charged = vehicle, v_ref, sag, drain, charged
        self.exponent = exponent
        self.hover, self._rng, self._charge = vehicle.hover, np.random.default_rng(seed), None

    def start(self, z, vz, thrust=None):
        if thrust is None or self._charge is None:  # a new flight (not the settling restart of its first step)
            self._charge = float(self._rng.uniform(*self.charged))
        return self.vehicle.start(z, vz, thrust), self._charge

    def voltage(self, state, u) -> float:
        return state[1] - self.sag * u

    def advance(self, state, u, dt):
        inner, charge = state
        applied = min(1.0, u * (self.voltage(state, u) / self.v_ref) ** self.exponent)
        return self.vehicle.advance(inner, applied, dt), charge - self.drain * u * dt

    def measured(self, state):
        return self.vehicle.measured(state[0])

    def logged(self, state, u) -> dict:
        inner = getattr(self.vehicle, "logged", None)
        return {**(inner(state[0], u) if inner else {}), "vbat": self.voltage(state, u)}


def judge(report: dict, truth: dict, protocol: Protocol, probes: dict | None = None) -> dict:
    """An identification report (``report.json``'s content, ``IdentificationReport.to_json``) against the
    ``truth`` it was recorded from ({name: (form or None, {parameter: value})}): ``verdict`` "pass" when nothing
    false is named and, with excitation of at least ``RESOLVED_EXCITATION``, exactly the true effects are, each
    true coefficient within ``TOLERANCE``; "reported unresolved" when nothing false is named and every true
    effect missing is one the report says these data cannot resolve (in a ``confounded`` group, or smaller than
    its ``detection_limits`` size, where the truth is that one coefficient): an honest answer, but not the
    effect. An effect whose form the report says the data cannot resolve counts in its true form when that is
    one of the tied forms (its coefficient is then that form's). ``probes`` ({name: (coefficients, report) ->
    array}) compares what an effect predicts instead of its coefficients, for effects whose parameters trade off
    against each other (a ground effect's height scale and exponent), where the report's ``state_range`` says
    the log flew: outside it the data say nothing. Returns the named effects (form, or the tied forms joined by
    " ~ "), relative errors (the largest per effect) and the verdict."""
    return _Judge(report, truth, probes or {}).judged(protocol)


@dataclasses.dataclass(frozen=True)
class _Judge:
    """``judge``'s reading of one report against one truth."""

    report: dict
    truth: dict
    probes: dict

    @property
    def tie(self) -> float:
        return self.report.get("settings", {}).get("form_evidence", SelectionSettings.form_evidence)

    def in_true_form(self, effect: dict) -> dict | None:
        """The named effect's coefficients in its true form (a tied form's where the form is not resolved), or
        None where it is named in another form."""
        form = self.truth[effect["name"]][0]
        if form is None or effect.get("form") == form:
            return effect["coefficients"]
        tied = effect.get("other_forms", {}).get(form)
        if not effect.get("form_resolved", True) and tied and tied["bic_difference"] < self.tie:
            return tied["coefficients"]
        return None

    def error(self, name: str, coefficients: dict) -> float:
        values = self.truth[name][1]
        if name in self.probes:
            true = np.asarray(self.probes[name](values, self.report), float)
            return float(np.max(np.abs(np.asarray(self.probes[name](coefficients, self.report), float) / true - 1)))
        return max((coefficients[p] / v - 1 for p, v in values.items()), key=abs)

    def unresolvable(self, name: str) -> str | None:
        """Why the report says these data cannot resolve the true effect ``name``, or None."""
        if any(name in group["effects"] for group in self.report.get("confounded", [])):
            return "confounded"
        limit, values = self.report.get("detection_limits", {}).get(name), self.truth[name][1]
        if limit and set(values) == {limit["param"]} and abs(values[limit["param"]]) < limit["smallest"]:
            return "below its detection limit"
        return None

    def judged(self, protocol: Protocol) -> dict:
        named = {e["name"]: e for e in self.report["effects"]}
        false = [n for n, e in named.items() if n not in self.truth or self.in_true_form(e) is None]
        errors = {n: self.error(n, self.in_true_form(e)) for n, e in named.items() if n not in false}
        missing = sorted(set(self.truth) - set(named))
        forms = {n: e.get("form") if e.get("form_resolved", True) else " ~ ".join(
            [e["form"]] + [f for f, v in e["other_forms"].items() if v["bic_difference"] < self.tie])
            for n, e in named.items()}
        return {"named": forms, "errors": errors, "verdict": self.verdict(false, missing, errors, protocol)}

    def verdict(self, false: list, missing: list, errors: dict, protocol: Protocol) -> str:
        reasons = {n: self.unresolvable(n) for n in missing}
        resolvable = protocol.excitation >= RESOLVED_EXCITATION
        if false:
            return f"false: {', '.join(false)}"
        if resolvable and missing and all(reasons.values()):
            return "reported unresolved: " + ", ".join(f"{n} ({why})" for n, why in reasons.items())
        if resolvable and missing:
            return f"missing: {', '.join(missing)}"
        if any(abs(e) > TOLERANCE for e in errors.values()):
            return f"coefficient off by more than {TOLERANCE:.0%}"
        return "pass"


@dataclasses.dataclass(frozen=True)
class CatalogTruth:
    """Synthetic logs of catalog effects: the true ``effects`` ({name: (form or None, {parameter: value})}) of a
    ``GreyBoxTruth``, the set points of a protocol that lets them show (None: the protocol's own) and the
    ``probes`` ``judge`` compares instead of coefficients."""

    effects: dict
    setpoints: tuple | None = None
    probes: dict = dataclasses.field(default_factory=dict)

    def protocol(self, protocol: Protocol) -> Protocol:
        return protocol if self.setpoints is None else dataclasses.replace(protocol, setpoints=self.setpoints)


_HEIGHTS = np.array([0.15, 0.2, 0.3, 0.4])


def _flown_heights(report: dict) -> np.ndarray:
    """``_HEIGHTS`` moved into the heights the log's fit windows flew (the report's ``state_range`` of z)."""
    lo, hi = report["state_range"]["z"]
    return np.unique(np.clip(_HEIGHTS, lo, hi))


CATALOG_TRUTHS = {
    "thrust_gain": CatalogTruth({"thrust_gain": ("linear", {"delta_k": -0.9})}),  # motors 7.5 % weak
    "gravity_bias": CatalogTruth({"gravity_bias": (None, {"b": -0.35})}),  # an unmodelled 3.6 % payload
    "linear_drag": CatalogTruth({"linear_drag": ("constant", {"c": 0.3})}),
    "quadratic_drag": CatalogTruth({"quadratic_drag": (None, {"c": 0.1})}),
    "actuator_lag": CatalogTruth({"actuator_lag": ("command", {"tau": 0.05})}),
    "asymmetric_lag": CatalogTruth({"actuator_lag": ("asymmetric", {"tau": 0.03, "tau_down": 0.08})}),
    "thrust_decay": CatalogTruth({"thrust_decay": (None, {"rate": 0.004})}),  # battery sag, 0.4 % a second
    # 12.5 % more thrust at 0.1 m, 5.6 % at 0.2 m: shows only near the floor, so the set points are low there;
    # its height scale and exponent trade off, so what it predicts is compared, at heights inside the set
    # points' range (at its edge, 0.1 m, a log has few samples) that the log flew
    "ground_effect": CatalogTruth({"ground_effect": (None, {"a": 0.5, "h": 0.1, "p": 2.0})}, setpoints=(0.1, 0.8),
                                  probes={"ground_effect": lambda c, report: c["a"] * (
                                      1 + _flown_heights(report) / c["h"]) ** -c["p"]}),
    # a propeller map k1 omega + k2 omega^2 (share = k1 / (k1 + k2) = 0.3) behind a lag on rotor speed, with rotor
    # drag: the model's gain is right at full thrust, so delta_k = 0 and the curve is the finding
    "propeller_map": CatalogTruth({"thrust_gain": ("rotor_speed", {"share": 0.3}),
                                   "actuator_lag": ("rotor_speed", {"tau": 0.04}),
                                   "linear_drag": ("rotor_drag", {"c": 0.5})}),
}
"""One synthetic truth per catalog effect (both non-default lag forms: the rotor-speed form is RotorPy's own), and
a propeller map with the lag and drag that come with it."""


def table(rows: list, subject: str = "truth") -> str:
    """The Markdown table of judged protocol rows (``experiments/protocols.py``'s ``results.json``): the protocol
    as recorded, what was named, each true effect's coefficient error and the verdict."""
    lines = [f"| # | {subject} | rate Hz | flights x s | excitation | jitter | lost | settled | named (form) | "
             "coefficient errors | verdict |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        q = row["protocol"]
        errors = " / ".join(f"{100 * row['errors'][n]:+.1f} %" if n in row["errors"] else "-" for n in row["truth"])
        named = ", ".join(f"{n} ({f})" if f else n for n, f in row["named"].items()) or "nothing"
        lines.append(f"| {row['protocol_index']} | {row['vehicle']} | {q['rate']:.0f} | {q['flights']} x "
                     f"{q['duration']:.1f} | {100 * q['excitation']:.0f} % | {100 * q['jitter']:.1f} % | "
                     f"{100 * q['drop']:.2f} % | {'yes' if q['settled'] else 'no'} | {named} | {errors} | "
                     f"{row['verdict']} |")
    return "\n".join(lines)
