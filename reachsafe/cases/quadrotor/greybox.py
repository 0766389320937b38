"""The vertical quadrotor as a grey-box model: the base model z' = v_z, v_z' = k u + g and a catalog of named
physical effects, the hypotheses about what it is missing.

Each effect but the lag adds a term ``term(p, z, vz, thrust, t, k)`` to v_z' (``term(..., form)`` for one with
forms; the thrust effects to its thrust part, which the relative ones scale, see below); ``actuator_lag`` instead
filters the command through the hidden thrust state w (normalised like u), and the thrust follows w. Three
effects have further forms, chosen by the data, for how multirotors work (thrust k_eta omega^2 per rotor,
omega_c = omega_max sqrt(u)):

- ``thrust_gain``: "linear", delta_k u; "offset", k offset + delta_k u; "quadratic", delta_k u + k quadratic
  u^2; or "rotor_speed", delta_k u + k share (omega - u) with omega = sqrt(u) the normalised rotor speed (a
  propeller map k1 omega + k2 omega^2: share = k1 / (k1 + k2) of the model's full thrust). Near hover the two
  coefficients of a curve trade off; the effect is judged by its curve over the commands flown
  (``thrust_curve``, ``reachsafe.identification.curves``). Behind a rotor-speed lag u is the lagged thrust state
  w, so omega = sqrt(w) is the lagged rotor speed itself.
- ``actuator_lag``: "command", w' = (u - w) / tau; or "rotor_speed", a first-order lag on rotor speed,
  omega' = (omega_c - omega) / tau, which for w = (omega / omega_max)^2 reads w' = 2 sqrt(w) (sqrt(u) - sqrt(w)) / tau
  (a large step up is slower than the command lag, a step down faster); or "asymmetric", the command lag with
  its own time constant tau_down while the command is below w (many ESCs spin down passively, more slowly).
- ``linear_drag``: "constant", -c v_z; or "rotor_drag", the rotor's H-force -c sqrt(thrust) v_z, proportional
  to rotor speed x v_z (c at full rotor speed).

Three effects read logged signals besides z, v_z and u (``Effect.signals``; a candidate only where the log names
them, ``reachsafe identify --signal``): ``battery_voltage`` (the thrust at a command scales with the battery's
voltage ``vbat`` relative to its median over the log: by 1 + a (V / V_ref - 1), or by (V / V_ref)^n, n = 2 for
a motor whose speed follows the voltage it is given), ``translational_lift`` (the extra thrust of a rotor
moving edgewise at horizontal speed ``vh``: by 1 + c vh^2) and ``translational_drag`` (the vertical part of a
body's quadratic drag at its whole airspeed: -c sqrt(vh^2 + v_z^2) v_z). The first two scale the whole thrust
acceleration, a gain error or ground effect in it included (``Effect.relative``): the thrust part of v_z' is
(k thrust + the thrust effects' terms) times their factors, and the other terms see the thrust times the
factors (the rotor drag follows the rotor speed the battery gives).

Each of ground effect, the drags and the decay also has a flexible ``shape`` (a smooth basis in z, v_z or t),
which selection uses to check that a further effect is not only soaking up its shape mismatch. Users can add
their own effects with ``register_effect``.
"""

import dataclasses

import jax.numpy as jnp

from reachsafe.errors import ReachsafeError, check_finite
from reachsafe.identification.greybox import Effect, EffectCatalog, GreyBoxModel, switched

INF = float("inf")


@dataclasses.dataclass(frozen=True)
class VerticalFlight(GreyBoxModel):
    """z' = v_z, v_z' = (k thrust + thrust terms) x thrust factors + g + the other terms; thrust = u, or the lag
    state w.

    Parameters
    ----------
    k
        the thrust gain the user's model assumes [m/s^2 at u = 1]; g: gravity [m/s^2].
    """

    k: float = 12.0
    g: float = -9.8
    name = "quadrotor-vertical"
    states = ("z", "vz")
    controls = ("u",)
    control_bounds = ((0.0, 1.0),)
    output = 0
    n_hidden = 1
    rotor_signal = "omega"

    def __post_init__(self):
        check_finite("k", self.k)
        check_finite("g", self.g)
        if self.k <= 0:
            raise ReachsafeError(f"the model's thrust gain k must be positive, got {self.k!r}")

    @property
    def catalog(self) -> dict:
        return dict(CATALOG)

    def derivative(self, s, u, t, effects):
        z, v, w = s
        lag = effects.hidden
        lag_on = effects.on(lag[0]) if lag else False
        tau, tau_down = effects.params(lag[0]) if lag else (1.0, 1.0)
        thrust = jnp.where(lag_on, w, u[0])
        args = (z, v, thrust, t, self.k)
        factor = effects.scale(jnp.ones_like(thrust), *args, part="thrust")  # the relative effects' (battery...)
        thrust_acceleration = effects.add_terms(self.k * thrust, *args, part="thrust") * factor
        a = effects.add_terms(thrust_acceleration + self.g, z, v, thrust * factor, t, self.k)  # the rotors' thrust
        rate = switched(lag_on, lambda: lag_rate(w, u[0], tau, tau_down, effects.form(lag[0])), w) if lag else \
            jnp.zeros_like(w)
        return jnp.stack([v, a, rate])

    def hidden_start(self, u0):
        """The log starts with the thrust settled on the first command: w = u."""
        return u0[..., :1]

    def describe(self) -> dict:
        return {"k": self.k}


def root(x):
    """sqrt with a finite slope at 0, for a state the fit differentiates (a thrust state can touch 0 under a
    zero command)."""
    return jnp.sqrt(jnp.maximum(x, 1e-6))


def lag_rate(w, u, tau, tau_down, form):
    """dw/dt of the lagged thrust w: form 0 lags the command, form 1 the rotor speed, form 2 the command with
    tau_down where it falls (see the module). The command's rotor speed is the exact sqrt(u): u is data, never
    differentiated, and a zero command spins the rotors down toward 0."""
    command = (u - w) / jnp.where((form == 2) & (u < w), tau_down, tau)
    speed = jnp.sqrt(jnp.maximum(u, 0.0))
    return jnp.where(form == 1, 2.0 * root(w) * (speed - root(w)) / tau, command)


# The catalog's terms, named functions (not lambdas) so that a model built from them pickles for worker
# processes by reference: term(p, z, vz, thrust, t, k[, form]) -> the added acceleration [m/s^2].

def thrust_gain_term(p, z, vz, thrust, t, k, form):
    return p[0] * thrust + jnp.where(form == 1, k * p[1], 0.0) + jnp.where(form == 2, k * p[2] * thrust ** 2, 0.0) \
        + jnp.where(form == 3, k * p[3] * (root(thrust) - thrust), 0.0)


def thrust_curve(p, u, model, form):
    """The thrust acceleration at a settled command u: k u plus the thrust_gain term."""
    return model.k * u + thrust_gain_term(p, 0.0, 0.0, u, 0.0, model.k, form)


def bias_curve(p, u, model, form):
    """The thrust acceleration at a settled command u with a constant bias: k u + b (a bias and a thrust offset
    draw the same curve)."""
    return model.k * u + p[0]


def gravity_bias_term(p, z, vz, thrust, t, k):
    return p[0] + 0.0 * z


def linear_drag_term(p, z, vz, thrust, t, k, form):
    return -p[0] * vz * jnp.where(form == 1, root(thrust), 1.0)


def quadratic_drag_term(p, z, vz, thrust, t, k):
    return -p[0] * vz * jnp.abs(vz)


def ground_effect_term(p, z, vz, thrust, t, k):
    return p[0] * k * thrust * (1.0 + jnp.maximum(z, 0.0) / p[1]) ** -p[2]


def thrust_decay_term(p, z, vz, thrust, t, k):
    return -p[0] * k * thrust * t


def battery_voltage_term(p, z, vz, thrust, t, k, vbat, vbat_ref, form):
    ratio = vbat / vbat_ref
    return jnp.where(form == 1, ratio ** p[1] - 1.0, p[0] * (ratio - 1.0))


def translational_lift_term(p, z, vz, thrust, t, k, vh, vh_ref):
    return p[0] * vh ** 2


def translational_drag_term(p, z, vz, thrust, t, k, vh, vh_ref):
    return -p[0] * jnp.sqrt(vh ** 2 + vz ** 2 + 1e-12) * vz


def ground_shape_term(p, z, vz, thrust, t, k):
    return k * thrust * (p[0] * jnp.exp(-z / 0.1) + p[1] * jnp.exp(-z / 0.3) + p[2] * jnp.exp(-z / 0.9))


def drag_shape_term(p, z, vz, thrust, t, k):
    return -p[0] * jnp.tanh(vz) - p[1] * vz * jnp.exp(-vz ** 2)


def decay_shape_term(p, z, vz, thrust, t, k):
    return k * thrust * (p[0] * (t / 3) ** 2 + p[1] * (t / 3) ** 3)


def _shape(name, params, description, term, acts_on=""):
    return Effect(f"{name} shape", params, ((0.0,) * len(params),), ((-20.0, 20.0),) * len(params),
                  ("m/s^2",) * len(params), term, description, acts_on=acts_on)


GROUND_SHAPE = _shape("ground_effect", ("g1", "g2", "g3"), "thrust k u sum_j g_j exp(-z / h_j), h = 0.1, 0.3, 0.9 m",
                      ground_shape_term, acts_on="thrust")
DRAG_SHAPE = _shape("drag", ("s1", "s2"), "odd saturating shapes in v_z: -s1 tanh(v_z) - s2 v_z exp(-v_z^2)",
                    drag_shape_term)
DECAY_SHAPE = _shape("thrust_decay", ("r2", "r3"), "k u (r2 (t/3)^2 + r3 (t/3)^3): curvature of the drift",
                     decay_shape_term, acts_on="thrust")

BUILT_IN = (
    Effect("thrust_gain", ("delta_k", "offset", "quadratic", "share"), ((0.0, 0.0, 0.0, 0.0),),
           ((-20.0, 20.0), (-0.5, 0.5), (-5.0, 5.0), (-2.0, 2.0)), ("m/s^2", "1", "1", "1"),
           thrust_gain_term,
           "the thrust map is wrong: true gain k + delta_k (linear), a thrust curve with an offset, "
           "k (u + offset) + delta_k u (offset: what a motor's thrust ~ omega^2 with omega affine in the "
           "command gives near its operating range), or a quadratic curve (k + delta_k) u + k quadratic u^2 (a "
           "thrust stand's map in the command), or a curve in the rotor speed omega = sqrt(u), (k + delta_k) u + "
           "k share (omega - u) (rotor_speed: a propeller map k1 omega + k2 omega^2, share = k1 / (k1 + k2))",
           physical=((-INF, INF),) * 4, null=(0.0, None, None, None),
           forms=("linear", "offset", "quadratic", "rotor_speed"),
           form_params=(("delta_k",), ("delta_k", "offset"), ("delta_k", "quadratic"), ("delta_k", "share")),
           excitation="thrust commands over a wider range (a gain error grows with u)",
           curve=thrust_curve, curve_of="u", curve_label="thrust acceleration [m/s^2]", acts_on="thrust"),
    Effect("gravity_bias", ("b",), ((0.0,),), ((-5.0, 5.0),), ("m/s^2",),
           gravity_bias_term,
           "a constant acceleration offset (mass or gravity error, a trim bias)", physical=((-INF, INF),),
           null=(0.0,), excitation="thrust commands over a wider range (a bias does not change with u)",
           curve=bias_curve, curve_of="u", curve_label="thrust acceleration [m/s^2]"),
    Effect("linear_drag", ("c",), ((0.0,),), ((-5.0, 5.0),), ("1/s",),
           linear_drag_term,
           "drag proportional to v_z: acceleration -c v_z (constant), or the rotors' H-force -c sqrt(u) v_z "
           "proportional to rotor speed (rotor_drag, c at full rotor speed)", physical=((0.0, INF),),
           forms=("constant", "rotor_drag"), shape=DRAG_SHAPE, null=(0.0,),
           excitation="fast climbs and descents at several thrust levels"),
    Effect("quadratic_drag", ("c",), ((0.0,),), ((-2.0, 2.0),), ("1/m",),
           quadratic_drag_term,
           "aerodynamic drag: acceleration -c v_z |v_z|", physical=((0.0, INF),), null=(0.0,),
           excitation="fast climbs and descents (quadratic drag grows with v_z^2)"),
    # p = 80 is the exponential limit of the power law within the search: reaching it is a shape, not a cut-off
    Effect("ground_effect", ("a", "h", "p"), ((0.0, 0.05, 2.0), (0.0, 2.0, 20.0)),
           ((-2.0, 2.0), (0.01, 10.0), (1.0, 80.0)), ("1", "m", "1"),
           ground_effect_term,
           "extra thrust near the floor: k u a (1 + z / h)^-p (p = 2: the inverse-square decay of rotor theory, "
           "large p: an exponential decay)", physical=((0.0, INF), (0.0, INF), (1.0, 80.0)), shape=GROUND_SHAPE,
           null=(0.0, None, None), excitation="hover at several heights below one rotor diameter", acts_on="thrust"),
    Effect("actuator_lag", ("tau", "tau_down"), ((0.03, 0.03), (0.1, 0.1)), ((0.005, 0.5), (0.005, 0.5)),
           ("s", "s"), None,
           "the thrust follows the command through a first-order lag of time constant tau, on the command "
           "(command), on rotor speed with thrust ~ omega^2 (rotor_speed), or on the command with its own time "
           "constant tau_down for spinning down (asymmetric: an ESC that spins down passively)", hidden=True,
           physical=((0.0, INF), (0.0, INF)), forms=("command", "rotor_speed", "asymmetric"), null=(0.0, None),
           form_params=(("tau",), ("tau",), ("tau", "tau_down")), excitation="fast command steps"),
    Effect("thrust_decay", ("rate",), ((0.0,),), ((-1.0, 1.0),), ("1/s",),
           thrust_decay_term,
           "the thrust gain drifts during a flight (battery sag): k (1 - rate t)", physical=((0.0, INF),),
           shape=DECAY_SHAPE, null=(0.0,), excitation="longer flights at a steady command", acts_on="thrust"),
    Effect("battery_voltage", ("a", "n"), ((0.0, 0.0),), ((-10.0, 10.0), (-10.0, 10.0)), ("1", "1"),
           battery_voltage_term,
           "the thrust scales with the battery voltage V (logged as vbat) against its median V_ref: by 1 + a (V / "
           "V_ref - 1) (linear) or (V / V_ref)^n (power: n = 2 where rotor speed follows the voltage)",
           physical=((0.0, INF), (0.0, INF)), null=(0.0, 0.0), forms=("linear", "power"),
           form_params=(("a",), ("n",)), signals=("vbat",), acts_on="thrust", relative=True,
           excitation="flights over the battery's whole discharge at several commands"),
    Effect("translational_lift", ("c",), ((0.0,),), ((-2.0, 2.0),), ("s^2/m^2",),
           translational_lift_term,
           "extra thrust in edgewise flight at horizontal speed vh (the rotors meet fresh air): the thrust "
           "times 1 + c vh^2", physical=((0.0, INF),), null=(0.0,), signals=("vh",), acts_on="thrust",
           relative=True,
           excitation="level flight at several horizontal speeds"),
    Effect("translational_drag", ("c",), ((0.0,),), ((-2.0, 2.0),), ("1/m",),
           translational_drag_term,
           "the vertical part of quadratic drag at the whole airspeed: -c sqrt(vh^2 + v_z^2) v_z (vh the "
           "horizontal speed)", physical=((0.0, INF),), null=(0.0,), signals=("vh",),
           excitation="climbs and descents while flying horizontally at several speeds"),
)
"""The catalog's own effects."""
CATALOG = EffectCatalog(BUILT_IN)
"""The quadrotor's candidate effects: ``BUILT_IN`` and those added with ``register_effect``."""


def register_effect(effect: Effect) -> Effect:
    """Add an effect of your own to the quadrotor's catalog (a new name: the built-in ones are reserved)."""
    return CATALOG.register(effect)


def unregister_effect(name: str) -> None:
    """Remove an effect ``register_effect`` added (a built-in one cannot be removed)."""
    CATALOG.unregister(name)

