"""Which effects the data need: stepwise BIC selection with backward checks, and bootstrap intervals.

Each named effect needs a BIC drop of at least ``BIC_THRESHOLD`` and a residual reduction of at least
``MIN_REDUCTION``, and every fit that names effects must be physically plausible (``Effect.implausible``: no
coefficient outside the range its physics allows, none at a bound of its search range). A candidate that
would pass the evidence tests but not plausibility is not named: it is *rejected*, evidence of structure the
catalog's forms do not have (the report then calls the data unexplained). When the best candidate of a step
is implausible and clearly better (by ``BIC_THRESHOLD``) than the best plausible one, selection stops there:
a plausible runner-up would only stand in for structure it does not have.
"""

import numpy as np

from reachsafe.identification.identify import Fit, Identifier, TrajectoryData

BIC_THRESHOLD = 10.0
"""Minimum BIC drop to name an effect ("very strong" evidence on the Kass-Raftery scale)."""
MIN_REDUCTION = 0.02
"""Minimum relative drop of the residual sum of squares to name an effect. With tens of thousands of residuals
BIC alone names effects of negligible size that absorb the shape mismatch of an effect already named (a
catalog form never matches the true physics exactly); this floor keeps the report to effects that matter."""


def needed(richer: Fit, poorer: Fit) -> bool:
    """True iff the richer model is worth its extra effect: BIC and effect-size criteria both met."""
    return (poorer.bic - richer.bic >= BIC_THRESHOLD) and (1.0 - richer.rss / poorer.rss >= MIN_REDUCTION)


def implausible(identifier: Identifier, fit: Fit) -> str | None:
    """Why ``fit`` names an effect that cannot be what the data show (see ``Effect.implausible``), or None."""
    for name in fit.active:
        effect = identifier.effects[identifier.index(name)]
        reason = effect.implausible(list(identifier.coefficients(fit, name).values()))
        if reason is not None:
            return f"{name}: {reason}"
    return None


def select(identifier: Identifier, data: TrajectoryData, sigma):
    """Stepwise BIC selection among plausible fits. Returns (final fit, evidence per named effect, fits tried,
    rejected candidates: name -> {reason, coefficients, bic_drop, residual_reduction})."""
    current = identifier.fit(data, sigma)
    tried, extensions = 1, (None, {})
    while True:
        options = [e.name for e in identifier.effects if e.name not in current.active]
        if not options:
            break
        fits = [identifier.fit(data, sigma, current.active + (name,), warm=current) for name in options]
        tried += len(fits)
        extensions = (current, dict(zip(options, fits)))
        plausible = [f for f in fits if implausible(identifier, f) is None]
        best = min(plausible, key=lambda f: f.bic) if plausible else None
        if best is None or not needed(best, current):
            break
        if min(f.bic for f in fits) < best.bic - BIC_THRESHOLD:
            break  # the best explanation is implausible: the runner-up would only stand in for it
        current = best
        for name in current.active[:-1]:
            without = identifier.fit(data, sigma, tuple(a for a in current.active if a != name), warm=current)
            tried += 1
            if not needed(current, without) and implausible(identifier, without) is None:
                current = without
    while True:  # the evidence of every named effect, from refits without it; an effect that fails is dropped
        evidence, weakest = {}, None
        for name in current.active:
            without = identifier.fit(data, sigma, tuple(a for a in current.active if a != name), warm=current)
            tried += 1
            evidence[name] = {"bic_drop": without.bic - current.bic,
                              "residual_reduction": 1.0 - current.rss / without.rss}
            if not needed(current, without) and implausible(identifier, without) is None and (
                    weakest is None or evidence[name]["bic_drop"] < weakest[1]):
                weakest = (without, evidence[name]["bic_drop"])
        if weakest is None:
            break
        current = weakest[0]
    # what the data still ask for beyond the named effects, but only in an implausible form
    rejected = {}
    for e in identifier.effects:
        if e.name in current.active:
            continue
        f = extensions[1].get(e.name) if extensions[0] is current else None
        if f is None:
            f = identifier.fit(data, sigma, current.active + (e.name,), warm=current)
            tried += 1
        reason = implausible(identifier, f)
        if reason is not None and needed(f, current):
            rejected[e.name] = {"reason": reason, "coefficients": identifier.coefficients(f, e.name),
                                "bic_drop": current.bic - f.bic, "residual_reduction": 1.0 - f.rss / current.rss}
    return current, evidence, tried, rejected


def bootstrap(identifier: Identifier, data: TrajectoryData, sigma, fit: Fit, n_boot: int, seed: int) -> dict:
    """95 % intervals of the named coefficients by resampling trajectories (percentile bootstrap)."""
    rng = np.random.default_rng(seed)
    draws = {name: [] for name in fit.active}
    for _ in range(n_boot):
        pick = rng.integers(0, len(data.u), len(data.u))
        warm = Fit(fit.active, fit.theta, fit.x0[pick], fit.rss, fit.n, fit.n_params)
        refit = identifier.fit(data.pick(pick), sigma, fit.active, warm=warm)
        for name in fit.active:
            draws[name].append(list(identifier.coefficients(refit, name).values()))
    params = {e.name: e.params for e in identifier.effects}
    return {name: {p: [float(np.percentile(np.array(v)[:, j], 2.5)), float(np.percentile(np.array(v)[:, j], 97.5))]
                   for j, p in enumerate(params[name])} for name, v in draws.items()}
