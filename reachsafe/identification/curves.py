"""An effect's curve over the range flown: what the data determine when its coefficients trade off.

Over the narrow band of commands a flight uses near hover, a thrust curve's gain and offset (or its linear and
quadratic terms) are correlated 0.99 or more: many pairs draw nearly the same curve there. The coefficients are
then not findings, but the curve is: its values and 95 % band (the delta method on the coefficients'
cluster-robust covariance) at a few points across the logged range of its input. An effect with a ``curve``
(``Effect.curve``) is judged by it: its form is resolved when the band is narrow against what the effect adds
over the range (``Curve.determined``), whatever its coefficients' correlation.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from reachsafe.identification.statistics import quantile95

POINTS = 5
"""Points across the logged range at which a curve is reported."""


@dataclasses.dataclass(frozen=True)
class Curve:
    """An effect's curve over the logged range of its input: ``x`` the points (from the 1st to the 99th
    percentile of the logged ``input``), ``value`` the curve there, ``band`` its 95 % band ([lo, hi] per point),
    ``added`` what the effect adds there (the curve less the model's own) and ``label`` what the value is."""

    input: str
    x: tuple
    value: tuple
    band: tuple
    added: tuple
    label: str

    def widest(self) -> tuple:
        """(the band's largest half-width, the largest magnitude the effect adds over the range)."""
        half = 0.5 * (np.array(self.band)[:, 1] - np.array(self.band)[:, 0])
        return float(np.max(half)), float(np.max(np.abs(self.added)))

    def determined(self, spread: float) -> bool:
        """Is the band's half-width at every point at most ``spread`` of the most the effect adds over the range
        (the ``confounded_spread`` rule of a coefficient, applied to the curve: what the effect adds is then
        known to that fraction, whatever its coefficients' trade-off)?"""
        widest, added = self.widest()
        return bool(np.isfinite(widest) and added > 0 and widest <= spread * added)

    def to_json(self, spread: float) -> dict:
        widest, added = self.widest()
        return {"input": self.input, "range": [self.x[0], self.x[-1]], "x": list(self.x),
                "value": list(self.value), "band": [list(b) for b in self.band], "added": list(self.added),
                "label": self.label,
                "widest_band": widest, "largest_added": added, "determined": self.determined(spread)}


def logged_points(model, data, control: str, points: int = POINTS) -> np.ndarray:
    """``points`` evenly spaced from the 1st to the 99th percentile of the logged ``control`` in ``data``."""
    logged = data.u[..., list(model.controls).index(control)][data.mask]
    return np.linspace(np.percentile(logged, 1), np.percentile(logged, 99), points)


def curve_of(identifier, data, sigma, fit, names, covariance=None) -> Curve | None:
    """The curve of the named effect ``names`` in ``fit`` (or the curve that several effects draw together, a
    tuple of names: the model's own plus what each adds), over the logged range of its input in ``data``; None
    where an effect has no curve or they run over different inputs. ``covariance``: the fit's coefficient
    covariance, if already computed."""
    names = (names,) if isinstance(names, str) else tuple(names)
    model = identifier.model
    effects = [identifier.effects[identifier.index(n)] for n in names]
    if any(e.curve is None for e in effects) or len({e.curve_of for e in effects}) > 1:
        return None
    x = jnp.asarray(logged_points(model, data, effects[0].curve_of))
    order = [(n, q) for n in fit.active for q in identifier.coefficients(fit, n)]
    parts = []  # per effect: its full parameter vector, the indices it fits, its form, its columns in the covariance
    for name, effect in zip(names, effects):
        i, form = identifier.index(name), fit.forms.get(name, 0)
        parts.append((fit.theta[identifier.slices[i]].copy(), list(effect.used(form)), form,
                      [order.index((name, effect.params[j])) for j in effect.used(form)]))

    def added(q):
        total, start = 0.0, 0
        for effect, (values, used, form, _) in zip(effects, parts):
            p = jnp.asarray(values).at[jnp.asarray(used)].set(q[start:start + len(used)])
            zero = jnp.zeros(len(values))
            total = total + jax.vmap(lambda xi: effect.curve(p, xi, model, form) - effect.curve(zero, xi, model,
                                                                                                  form))(x)
            start += len(used)
        return total
    q = jnp.concatenate([jnp.asarray(values[used]) for values, used, _, _ in parts])
    columns = [c for *_, cols in parts for c in cols]
    extra, gradient = np.asarray(added(q)), np.asarray(jax.jacfwd(added)(q))
    base = np.asarray(jax.vmap(lambda xi: effects[0].curve(jnp.zeros(len(parts[0][0])), xi, model, 0))(x))
    cov = identifier.covariance(data, sigma, fit) if covariance is None else covariance
    block = cov[np.ix_(columns, columns)]
    half = quantile95(len(data.x)) * np.sqrt(np.maximum(np.einsum("pi,ij,pj->p", gradient, block, gradient), 0.0))
    value = base + extra
    return Curve(effects[0].curve_of, tuple(float(v) for v in np.asarray(x)), tuple(float(v) for v in value),
                 tuple((float(v - h), float(v + h)) for v, h in zip(value, half)), tuple(float(v) for v in extra),
                 effects[0].curve_label)
