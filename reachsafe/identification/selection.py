"""Which effects the data need: stepwise BIC selection with backward checks, and bootstrap intervals.

Each named effect needs a BIC drop of at least ``BIC_THRESHOLD`` and a residual reduction of at least
``MIN_REDUCTION``, and every fit that names effects must be physically plausible (``Effect.implausible``: no
coefficient outside the range its physics allows, none at a bound of its search range). A candidate that
would pass the evidence tests but not plausibility is not named: it is *rejected*, evidence of structure the
catalog's forms do not have (the report then calls the data unexplained). When the best candidate of a step
is implausible and clearly better (by ``BIC_THRESHOLD``) than the best plausible one, selection stops there:
a plausible runner-up would only stand in for structure it does not have.

No catalog form matches real physics exactly, and the mismatch of one effect's form can look like another
effect (a ground effect of another shape makes a thrust-gain error appear). So every named effect must also
be needed when the other named effects take their flexible ``shape`` (``Effect.shape``, a smooth basis on top
of their form): one that is not only soaks up a shape mismatch, and is reported under ``shape_only``.
"""

import concurrent.futures

import numpy as np

from reachsafe.identification.identify import Fit, Identifier, TrajectoryData

BIC_THRESHOLD = 10.0
"""Minimum BIC drop to name an effect ("very strong" evidence on the Kass-Raftery scale)."""
MIN_REDUCTION = 0.02
"""Minimum relative drop of the residual sum of squares to name an effect. With tens of thousands of residuals
BIC alone names effects of negligible size that absorb the shape mismatch of an effect already named (a
catalog form never matches the true physics exactly); this floor keeps the report to effects that matter."""


SCREEN_STEPS = 1
"""Levenberg-Marquardt steps of the screen that ranks the candidates of a selection step."""
THREADS = 2
"""Fits run at once in a selection step (one per core of a small machine; the result does not depend on it)."""
SCREENED = 2
"""Candidates fitted to convergence per step: the best by the screen (the others cannot win: a screen that
starts from the current fit only falls short of the full fit's drop by a small part of it)."""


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


def extensions_of(identifier: Identifier, data: TrajectoryData, sigma, current: Fit, options):
    """Fits of ``current`` with each of ``options`` added: all screened by ``SCREEN_STEPS`` steps from the
    current fit, the ``SCREENED`` best then fitted to convergence. Returns (full fits by name, fits made)."""
    with concurrent.futures.ThreadPoolExecutor(THREADS) as pool:  # XLA runs without the GIL: two fits at once
        screened = dict(zip(options, pool.map(lambda name: identifier.fit(
            data, sigma, current.active + (name,), warm=current, iterations=SCREEN_STEPS), options)))
        best = sorted(screened, key=lambda name: screened[name].bic)[:SCREENED]
        fits = dict(zip(best, pool.map(lambda name: identifier.fit(
            data, sigma, current.active + (name,), warm=current, screen=SCREEN_STEPS), best)))
    return fits, len(screened) + len(fits)


def needed_beyond_shapes(identifier: Identifier, data: TrajectoryData, sigma, active, name: str, warm: Fit,
                         flexible: Fit | None = None):
    """Is ``name`` still needed on top of ``active`` when those take their flexible shapes? ``warm``: a fit of
    ``active``; ``flexible``: the flexible fit of ``active``, if already made. Returns (needed, the flexible fit,
    the flexible fit with ``name``, fits made)."""
    flex, shapes, made = identifier.flexible(), identifier.shapes(active), 1
    if flexible is None:
        flexible, made = flex.fit(data, sigma, tuple(active) + shapes, warm=identifier.widen(warm)), 2
    with_it = flex.fit(data, sigma, tuple(active) + shapes + (name,), warm=flexible)
    return needed(with_it, flexible), flexible, with_it, made


def select(identifier: Identifier, data: TrajectoryData, sigma, base: Fit | None = None):
    """Stepwise BIC selection among plausible fits. Returns (final fit, evidence per named effect, fits tried,
    rejected candidates: name -> {reason, coefficients, bic_drop, residual_reduction}, shape-only effects:
    name -> {shapes, bic_drop, residual_reduction} measured against the flexible fit). ``base``: the fit without
    effects, if already made."""
    current = identifier.fit(data, sigma) if base is None else base
    tried, extensions, refits = 1, (None, {}), {}

    def without(fit: Fit, name: str) -> Fit:
        """``fit`` refitted without ``name`` (made once per set of effects: the backward check and the
        evidence ask for the same refits)."""
        nonlocal tried
        active = tuple(a for a in fit.active if a != name)
        key = frozenset(active)
        if key not in refits:
            refits[key] = identifier.fit(data, sigma, active, warm=fit)
            tried += 1
        return refits[key]

    while True:
        options = [name for name in identifier.candidates if name not in current.active]
        if not options:
            break
        by_name, made = extensions_of(identifier, data, sigma, current, options)
        tried += made
        extensions = (current, by_name)
        fits = list(by_name.values())
        plausible = [f for f in fits if implausible(identifier, f) is None]
        best = min(plausible, key=lambda f: f.bic) if plausible else None
        if best is None or not needed(best, current):
            break
        if min(f.bic for f in fits) < best.bic - BIC_THRESHOLD:
            break  # the best explanation is implausible: the runner-up would only stand in for it
        current = best
        for name in current.active[:-1]:
            poorer = without(current, name)
            if not needed(current, poorer) and implausible(identifier, poorer) is None:
                current = poorer
    shape_only = {}
    while True:  # the evidence of every named effect, from refits without it; an effect that fails is dropped
        evidence, weakest = {}, None
        for name in current.active:
            others = tuple(a for a in current.active if a != name)
            poorer = without(current, name)
            evidence[name] = {"bic_drop": poorer.bic - current.bic,
                              "residual_reduction": 1.0 - current.rss / poorer.rss}
            weak = not needed(current, poorer)
            if not weak and identifier.shapes(others):  # still needed when the others take a flexible shape?
                still, flexible, with_it, made = needed_beyond_shapes(identifier, data, sigma, others, name, poorer)
                tried += made
                if not still:
                    weak = True
                    shape_only[name] = {"shapes": list(identifier.shapes(others)),
                                        "bic_drop": flexible.bic - with_it.bic,
                                        "residual_reduction": 1.0 - with_it.rss / flexible.rss}
            if weak and implausible(identifier, poorer) is None and (
                    weakest is None or evidence[name]["bic_drop"] < weakest[1]):
                weakest = (poorer, evidence[name]["bic_drop"])
        if weakest is None:
            break
        current = weakest[0]
    shape_only = {name: v for name, v in shape_only.items() if name not in current.active}
    # what the data still ask for beyond the named effects, but only in an implausible form
    rejected = {}
    remaining = [name for name in identifier.candidates if name not in current.active and name not in shape_only]
    if extensions[0] is current:
        fits = extensions[1]
    else:
        fits, made = extensions_of(identifier, data, sigma, current, remaining) if remaining else ({}, 0)
        tried += made
    flexible = None
    for name, f in fits.items():
        if name not in remaining:
            continue
        reason = implausible(identifier, f)
        if reason is None or not needed(f, current):
            continue
        if identifier.shapes(current.active):  # missing structure only if the flexible shapes leave it
            still, flexible, _, made = needed_beyond_shapes(identifier, data, sigma, current.active, name, current,
                                                            flexible)
            tried += made
            if not still:
                continue
        rejected[name] = {"reason": reason, "coefficients": identifier.coefficients(f, name),
                          "bic_drop": current.bic - f.bic, "residual_reduction": 1.0 - f.rss / current.rss}
    return current, evidence, tried, rejected, shape_only


def sandwich(identifier: Identifier, data: TrajectoryData, sigma, fit: Fit) -> dict:
    """95 % intervals of the named coefficients from the cluster-robust sandwich covariance at the fit, one
    Jacobian: A^-1 (sum_i s_i s_i^T) A^-1 with the trajectories as clusters, each trajectory's initial state
    profiled out (its Schur complement), so correlated residuals within a flight and noise levels that
    differ from the estimate do not make the interval too narrow. Normal quantiles (+-1.96 sigma)."""
    r, jq, jx = identifier.jacobian(data, sigma, fit)
    coupling = np.linalg.pinv(np.einsum("nmi,nmj->nij", jx, jx)) @ np.einsum("nmi,nmj->nij", jx, jq)
    profiled = jq - np.einsum("nmi,nij->nmj", jx, coupling)
    A = np.einsum("nmi,nmj->ij", profiled, profiled)
    scores = np.einsum("nmi,nm->ni", profiled, r)
    n = len(scores)
    A_inv = np.linalg.pinv(A)
    covariance = A_inv @ (scores.T @ scores) @ A_inv * n / max(n - 1, 1)
    half = 1.96 * np.sqrt(np.maximum(np.diag(covariance), 0.0))
    intervals, j = {}, 0
    for name in fit.active:
        intervals[name] = {}
        for p, value in identifier.coefficients(fit, name).items():
            intervals[name][p] = [value - half[j], value + half[j]]
            j += 1
    return intervals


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
