"""Which effects the data need: stepwise BIC selection with backward checks and swap moves, intervals, and
what the data cannot tell apart.

Each named effect needs a BIC drop of at least ``bic_threshold`` and a residual reduction of at least
``min_reduction`` (the identifier's ``SelectionSettings`` hold every hyperparameter named here). Fits are
constrained to each effect's physical range (``Effect.fit_bounds``: a drag cannot go negative to make room for
another effect), and a fit at a bound of its search range inside that range is not named
(``Effect.implausible``). Selection does not depend on its path: forward steps add the best candidate,
backward checks drop what is no longer needed, and swap moves replace a named effect by
another where that fits better; every set of effects is visited once; and when the search ends every named
effect's form is chosen again with the others as named (a form taken early may only have stood in for an
effect named later), and a changed form restarts the search; so does a set of effects, of at most the size
selected, that fits better when every effect of it starts cold in each of its forms (the exhaustive check, for
catalogs of up to ``exhaustive_catalog`` candidates). Once an effect is named, a step at
which the data ask for a new effect with an unphysical sign (fitted over its whole search range it is
outside its physical range and clearly better than the best physical candidate) ends selection: a physical
runner-up would only stand in for it. A candidate that the data ask for only outside its physical range (an
unconstrained fit, after selection) is *rejected*: evidence of structure the catalog's forms do not have
(the report then calls the data unexplained).

No catalog form matches real physics exactly, and the mismatch of one effect's form can look like another
effect (a ground effect of another shape makes a thrust-gain error appear). So every named effect must also
be needed when the other named effects take their flexible ``shape`` (``Effect.shape``, a smooth basis on top
of their form): one that is not only soaks up a shape mismatch, and is reported under ``shape_only``. An
effect whose 95 % interval contains its null value (``Effect.null``) is not resolved by the data and is not
named (``unresolved``). Where replacing a named effect by another changes the BIC by less than
``confounded_bic``, or the estimates of two named effects are correlated by ``confounded_correlation`` or
more and one of them is not fixed by the data for all that (its 95 % interval wider than ``confounded_spread``
of its value: a thrust-gain error and a bias near hover), the data cannot tell them apart: both are reported
together as ``confounded``, with the excitation that would separate them, and neither is named (the extended
model keeps what was selected: its predictions are as good).
"""

import dataclasses
import itertools
import math

import numpy as np

from reachsafe.identification.identify import Fit, Identifier, TrajectoryData, at_once, quantile95
from reachsafe.identification.lsq import MAX_ITERATIONS


def implausible(identifier: Identifier, fit: Fit) -> str | None:
    """Why ``fit`` names an effect that cannot be what the data show (see ``Effect.implausible``), or None."""
    for name in fit.active:
        i = identifier.index(name)
        effect = identifier.effects[i]
        values = fit.theta[identifier.slices[i]]
        reason = effect.implausible(list(values), fit.forms.get(name, 0))
        if reason is not None:
            return f"{name}: {reason}"
    return None


def extensions_of(identifier: Identifier, data: TrajectoryData, sigma, current: Fit, options):
    """Fits of ``current`` with each of ``options`` added: all screened by ``screen_steps`` steps from the
    current fit, the ``screened`` best then fitted to convergence. Returns (full fits by name, fits made,
    screened fits by name)."""
    return _screened(identifier, data, sigma, {name: (current.active + (name,), current) for name in options})


def _screened(identifier: Identifier, data: TrajectoryData, sigma, moves: dict, made=None):
    """Fits of ``moves`` (key -> (active effects, warm fit)): all screened, the ``screened`` best converged.
    ``made``: (screened, converged) fits by key that were already made for some of the moves (the same effects
    from the same warm fit: the same fits), not made again. Returns (converged fits by key, fits made, screened
    fits by key)."""
    settings = identifier.settings
    rows = settings.screen_rows(len(data.x))
    sample = data.pick(rows)
    known, converged = made or ({}, {})

    def screen(key):
        active, warm = moves[key]
        return identifier.fit(sample, sigma, active, warm=dataclasses.replace(warm, x0=warm.x0[rows]),
                              iterations=settings.screen_steps)
    new = [key for key in moves if key not in known]
    screened = dict(zip(new, at_once(screen, new, settings.threads)))
    screened = {key: known[key] if key in known else screened[key] for key in moves}
    best = sorted(screened, key=lambda key: screened[key].bic)[:settings.screened]
    new_best = [key for key in best if key not in converged]
    fits = dict(zip(new_best, at_once(lambda key: identifier.fit(
        data, sigma, moves[key][0], warm=moves[key][1], screen=settings.screen_steps), new_best, settings.threads)))
    return {key: converged[key] if key in converged else fits[key] for key in best}, len(new) + len(new_best), screened


def needed_beyond_shapes(identifier: Identifier, data: TrajectoryData, sigma, active, name: str, warm: Fit,
                         flexible: Fit | None = None):
    """Is ``name`` still needed on top of ``active`` when those take their flexible shapes? ``warm``: a fit of
    ``active``; ``flexible``: the flexible fit of ``active``, if already made. Returns (needed, the flexible fit,
    the flexible fit with ``name``, fits made)."""
    flex, shapes, made = identifier.flexible(), identifier.shapes(active), 1
    if flexible is None:
        flexible, made = flex.fit(data, sigma, tuple(active) + shapes, warm=identifier.widen(warm)), 2
    with_it = flex.fit(data, sigma, tuple(active) + shapes + (name,), warm=flexible)
    if not (math.isfinite(flexible.rss) and math.isfinite(with_it.rss)):
        return True, flexible, with_it, made  # no flexible fit to compare with: the effect stands on its evidence
    return identifier.settings.needed(with_it, flexible), flexible, with_it, made


@dataclasses.dataclass(frozen=True)
class Selection:
    """What selection found: the final ``fit``; per named effect its ``evidence`` (BIC rise and residual rise
    when it is removed) and 95 % ``intervals``; ``tried`` fits; ``rejected`` (name -> reason, coefficients,
    bic_drop, residual_reduction), ``shape_only`` (name -> shapes, bic_drop, residual_reduction) and
    ``unresolved`` (name -> reason, coefficients) candidates; ``confounded`` groups (effects, their fits'
    coefficients, bic_difference, separate_by); ``diverged``: candidates that could not be fitted (every start's
    simulation diverged: they never win a step); ``forms``: per named effect with several forms, each other
    form's BIC difference and coefficients with the rest of the fit as it is; ``named``: the effects the report
    names (the fit's active ones less the confounded)."""

    fit: Fit
    evidence: dict
    intervals: dict
    tried: int
    rejected: dict
    shape_only: dict
    unresolved: dict
    confounded: list
    diverged: tuple = ()
    forms: dict = dataclasses.field(default_factory=dict)

    @property
    def named(self) -> tuple:
        hidden = {name for group in self.confounded for name in group["effects"]}
        return tuple(name for name in self.fit.active if name not in hidden)


def select(identifier: Identifier, data: TrajectoryData, sigma, base: Fit | None = None,
           intervals=None) -> Selection:
    """Select the effects the data need (module docstring). ``base``: the fit without effects, if already made;
    ``intervals(fit) -> {name: {param: [lo, hi]}}``: 95 % intervals (default: ``sandwich``)."""
    intervals_given = intervals
    settings = identifier.settings
    needed = settings.needed
    interval_of, memo = intervals or (lambda fit: sandwich(identifier, data, sigma, fit)), {}

    def intervals(fit: Fit) -> dict:
        key = (frozenset(fit.active), fit.rss)
        if key not in memo:
            memo[key] = interval_of(fit)
        return memo[key]
    current = identifier.fit(data, sigma) if base is None else base
    tried, refits, visited, by_form, empty = 1, {}, {frozenset()}, {}, current

    def key(fit: Fit, names=None) -> frozenset:
        """The set of effects of ``fit`` (or its ``names``) with the form each is in: what a fit is made for."""
        return frozenset((n, fit.forms.get(n, 0)) for n in (fit.active if names is None else names))

    def without(fit: Fit, name: str) -> Fit:
        """``fit`` refitted without ``name`` (made once per set of effects in their forms)."""
        nonlocal tried
        active = tuple(a for a in fit.active if a != name)
        k = key(fit, active)
        if k not in refits:
            refits[k] = identifier.fit(data, sigma, active, warm=fit)
            tried += 1
        return refits[k]

    def better(fits) -> Fit | None:
        plausible = [f for f in fits if implausible(identifier, f) is None and key(f) not in visited]
        return min(plausible, key=lambda f: f.bic) if plausible else None

    swaps_of, extended = {}, {}

    def extend(fit: Fit):
        """``extensions_of`` ``fit`` by every candidate it lacks (made once per set of effects)."""
        nonlocal tried
        k = key(fit)
        if k not in extended:
            options = [name for name in identifier.candidates if name not in fit.active]
            extended[k] = extensions_of(identifier, data, sigma, fit, options) if options else ({}, 0, {})
            tried += extended[k][1]
        return extended[k][0], extended[k][2]

    def swaps(fit: Fit) -> dict:
        """Fits with one named effect replaced by one candidate not named: (out, in) -> fit (a set whose
        extensions were already made, e.g. on the forward path, gives them without new fits)."""
        nonlocal tried
        k = key(fit)
        if k not in swaps_of:
            moves, found = {}, {}
            for out in fit.active:
                poorer = without(fit, out)
                if key(poorer) in extended:
                    found.update({(out, name): f for name, f in extended[key(poorer)][0].items()
                                  if name not in fit.active})
                    continue
                for name in identifier.candidates:
                    if name not in fit.active:
                        moves[(out, name)] = (poorer.active + (name,), poorer)
            fits, made, _ = _screened(identifier, data, sigma, moves) if moves else ({}, 0, {})
            swaps_of[k] = {**found, **fits}
            tried += made
        return swaps_of[k]

    exhaustive_of = {}

    def exhaustive(fit: Fit) -> Fit:
        """The exhaustive check: every set of at most as many effects as ``fit`` has, each started cold (every
        effect from all its starting rows and forms, so no form taken on the path carries over), screened, the
        best converged; the best if it beats ``fit``, else ``fit``."""
        nonlocal tried
        size = len(fit.active)
        if len(identifier.candidates) > settings.exhaustive_catalog or not size:
            return fit
        if size not in exhaustive_of:
            moves = {names: (names, empty) for k in range(1, size + 1)
                     for names in itertools.combinations(identifier.candidates, k)}
            first = extended.get(key(empty))  # the first step made the single effects' fits from the same start
            known = tuple({(name,): f for name, f in fits.items()} for fits in (first[2], first[0])) if first else None
            fits, made, _ = _screened(identifier, data, sigma, moves, known)
            tried += made
            exhaustive_of[size] = fits
        best = better(exhaustive_of[size].values())
        return best if best is not None and best.bic < fit.bic else fit

    def in_each_form(fit: Fit, name: str) -> list:
        """``forms_of`` (made once per fit and effect)."""
        nonlocal tried
        k = (key(fit), fit.rss, name)
        if k not in by_form:
            by_form[k] = forms_of(identifier, data, sigma, fit, name)
            tried += len(by_form[k])
        return by_form[k]

    def revisit(fit: Fit) -> Fit:
        """Every named effect's form chosen again, the others as fitted, by the rule that chose it when the
        effect entered (``choose_form``): a form taken early, before the effects it stood in for were named, is
        not kept for that reason alone."""
        for name in fit.active:
            if len(identifier.effects[identifier.index(name)].forms) > 1:
                fit = choose_form(identifier, data, sigma, in_each_form(fit, name))
        return fit

    def search(current: Fit) -> Fit:
        """Forward steps, backward checks and swaps from ``current`` until none is needed."""
        while True:
            options = [name for name in identifier.candidates if name not in current.active]
            by_name, screened = extend(current)
            best = better(by_name.values())
            pinned = [name for name in options if _pinned(identifier, screened[name], name)]
            if current.active and best is not None and needed(best, current) and _wants_unphysical(
                    identifier, data, sigma, current, pinned, best):
                return current  # the data ask for a new effect with an unphysical sign: a plausible one would
                # only stand in for it
            if best is not None and needed(best, current):
                current = best
                visited.add(key(current))
                for name in current.active[:-1]:
                    poorer = without(current, name)
                    if not needed(current, poorer) and implausible(identifier, poorer) is None:
                        current = poorer
                continue
            swap = better(swaps(current).values()) if current.active else None
            if swap is not None and swap.bic < current.bic:
                current = swap
                visited.add(key(current))
                continue
            return current

    current = search(current)
    for _ in range(settings.revisits):  # until the forms stand and no unseen set does better (either searches again)
        moved = revisit(current)
        if key(moved) == key(current):
            moved = exhaustive(current)
        if key(moved) == key(current):
            break
        visited.add(key(moved))
        current = search(moved)
    shape_only, unresolved, lost = {}, {}, {}
    while True:  # the evidence of every named effect, from refits without it; an effect that fails is dropped
        if not current.converged:  # continued first: evidence and intervals are those of the fit named
            current = identifier.fit(data, sigma, current.active, warm=current,
                                     iterations=settings.unconverged_retry * MAX_ITERATIONS)
            tried += 1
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
        found = null_intervals(identifier, data, sigma, current) if current.active and weakest is None else {}
        for name in current.active if weakest is None else ():
            reason = identifier.effects[identifier.index(name)].through_null(found[name])
            if reason is not None and (weakest is None or evidence[name]["bic_drop"] < weakest[1]):
                weakest = (without(current, name), evidence[name]["bic_drop"])
                unresolved[name] = {"reason": reason, "coefficients": identifier.coefficients(current, name)}
        if weakest is None:
            break
        dropped = [name for name in current.active if name not in weakest[0].active][0]
        partner = _confounded_with(identifier, data, sigma, current, dropped) if dropped in shape_only else None
        if partner is not None and identifier.shapes((partner,)) and \
                identifier.shapes((partner,))[0] in shape_only[dropped]["shapes"]:
            partner = None  # the partner's own shape absorbed it: a shape mismatch of the partner, not a confound
        resolved = partner is not None and identifier.effects[identifier.index(dropped)].through_null(
            null_intervals(identifier, data, sigma, current)[dropped]) is None
        if resolved:  # needed, but dropped as shape-only while a correlated effect stands in: the data fix their sum
            lost[dropped] = (partner, current)
        current = weakest[0]
    shape_only = {name: v for name, v in shape_only.items() if name not in current.active}
    unresolved = {name: v for name, v in unresolved.items() if name not in current.active}
    confounded, catalog = [], {e.name: e for e in identifier.effects}

    def group(effects, reason, coefficients, selected):
        confounded.append({"effects": list(effects), "reason": reason, "coefficients": coefficients,
                           "separate_by": "; ".join(f"{n}: {catalog[n].excitation}" for n in effects
                                                    if catalog[n].excitation), "selected": list(selected)})
    def spread(coefficient: str) -> float:
        """Half the 95 % interval of "effect.param" relative to its estimate."""
        name, param = coefficient.split(".")
        lo, hi = intervals(current)[name][param]
        return 0.5 * (hi - lo) / max(abs(identifier.coefficients(current, name)[param]), 1e-300)

    if len(current.active) > 1:  # named effects whose estimates the data cannot separate: their combination is
        for (a, b), rho in correlations(identifier, data, sigma, current).items():  # fixed, not each (wide)
            ea, eb = a.split(".")[0], b.split(".")[0]
            taken = {n for g in confounded for n in g["effects"]}
            if ea != eb and abs(rho) >= settings.confounded_correlation and ea not in taken and eb not in taken \
                    and max(spread(a), spread(b)) > settings.confounded_spread:
                group((ea, eb), f"their estimates are correlated {rho:+.4f}: the data fix one combination of "
                      f"{a} and {b}, not each", {n: identifier.coefficients(current, n) for n in (ea, eb)}, (ea, eb))
    for name, (partner, joint) in lost.items():
        taken = {n for g in confounded for n in g["effects"]}
        if partner in current.active and name not in current.active and partner not in taken and name not in taken:
            rho = _confounded_with(identifier, data, sigma, joint, name, value=True)
            group((partner, name), f"fitted together their estimates are correlated {rho:+.4f}, and {name} was "
                  f"dropped while {partner} stands in for it", {partner: identifier.coefficients(current, partner),
                                                               name: identifier.coefficients(joint, name)}, (partner,))
    for (out, name), f in sorted(swaps(current).items(), key=lambda item: item[1].bic) if current.active else ():
        taken = {n for g in confounded for n in g["effects"]}
        if out in taken or name in taken or implausible(identifier, f) is not None:
            continue
        if f.bic - current.bic < settings.confounded_bic and needed(f, without(current, out)):
            group((out, name), f"replacing {out} by {name} changes the BIC by only {f.bic - current.bic:.1f}",
                  {out: identifier.coefficients(current, out), name: identifier.coefficients(f, name)}, (out,))
    shape_only = {n: v for n, v in shape_only.items() if n not in {m for g in confounded for m in g["effects"]}}
    _, screened = extend(current)
    pinned = [name for name, f in screened.items() if _pinned(identifier, f, name) and name not in shape_only]
    rejected, made = _rejected(identifier, data, sigma, current, pinned)
    tried += made
    final = intervals(current) if current.active else {}
    if intervals_given is None:  # sandwich: an effect's size conditional on its shape
        for name, values in (null_intervals(identifier, data, sigma, current) if current.active else {}).items():
            final[name] = {**final[name], **values}
    diverged = tuple(sorted({name for fits, _, screened in extended.values() for name, f in
                             (*fits.items(), *screened.items()) if f.status == "diverged"} - set(current.active)))
    forms = {}
    for name in current.active:  # how clearly the data chose each named effect's form
        effect = identifier.effects[identifier.index(name)]
        if len(effect.forms) > 1:
            fits = in_each_form(current, name)
            forms[name] = {effect.forms[j]: {"bic_difference": f.bic - current.bic,
                                             "coefficients": identifier.coefficients(f, name)}
                           for j, f in enumerate(fits) if j != current.forms.get(name, 0)}
    return Selection(current, evidence, final, tried, rejected, shape_only, unresolved, confounded, diverged, forms)


def forms_of(identifier: Identifier, data: TrajectoryData, sigma, fit: Fit, name: str) -> list:
    """``fit`` refitted with effect ``name`` in each of its forms (from each of its starting rows; the other
    effects start where ``fit`` has them), one fit per form; ``fit`` stands for its own form where it fits
    better than the refit."""
    others = dataclasses.replace(fit, active=tuple(a for a in fit.active if a != name))
    i = identifier.index(name)
    fits = at_once(lambda j: identifier.fit(data, sigma, fit.active, warm=others, forms={name: j}),
                   range(len(identifier.effects[i].forms)), identifier.settings.threads)
    own = fit.forms.get(name, 0)
    if fit.rss <= fits[own].rss:
        fits[own] = fit
    return fits


def choose_form(identifier: Identifier, data: TrajectoryData, sigma, fits: list) -> Fit:
    """Of one set of effects fitted with one effect in each of its forms (``forms_of``), the fit in the default
    form unless the best other clearly beats it (``Identifier.form_wins``)."""
    default, others = fits[0], [f for f in fits[1:] if math.isfinite(f.rss)]
    other = min(others, key=lambda f: f.bic) if others else None
    if other is not None and (not math.isfinite(default.rss) or identifier.form_wins(data, sigma, default, other)):
        return other
    return default


def _confounded_with(identifier: Identifier, data: TrajectoryData, sigma, fit: Fit, name: str, value: bool = False):
    """The effect of ``fit`` (other than ``name``) whose estimates are correlated with ``name``'s by
    ``confounded_correlation`` or more, or None (with ``value``: that correlation)."""
    best = (None, 0.0)
    for (a, b), rho in correlations(identifier, data, sigma, fit).items():
        ea, eb = a.split(".")[0], b.split(".")[0]
        strong = abs(rho) >= identifier.settings.confounded_correlation
        if name in (ea, eb) and ea != eb and strong and abs(rho) > abs(best[1]):
            best = (eb if ea == name else ea, rho)
    return best[1] if value else best[0]


def _pinned(identifier: Identifier, fit: Fit, name: str) -> bool:
    """Does effect ``name`` sit at a finite bound of its physical range in ``fit`` (the data push it out)?"""
    i = identifier.index(name)
    effect = identifier.effects[i]
    values = fit.theta[identifier.slices[i]]
    bounds = effect.fit_bounds(identifier.constrained)
    for j in effect.used(fit.forms.get(name, 0)):
        lo, hi = bounds[j]
        physical = effect.physical[j] if effect.physical is not None else (-np.inf, np.inf)
        near = 1e-3 * (hi - lo)
        if (lo == physical[0] and values[j] - lo <= near) or (hi == physical[1] and hi - values[j] <= near):
            return True
    return False


def _wants_unphysical(identifier: Identifier, data: TrajectoryData, sigma, current: Fit, options, best: Fit) -> bool:
    """True iff, fitted over its whole search range, some new effect of ``options`` (those whose physical fit is
    pinned at a bound of their physical range) is clearly better (by ``bic_threshold``) than the best physical
    step ``best`` and is itself outside its physical range. (Only the new effect counts:
    a joint fit that would push an effect already named out of its range is what the constraints are for.)"""
    if not options:
        return False
    wide = identifier.unconstrained()
    fits, _, _ = extensions_of(wide, data, sigma, current, options)
    for name, f in fits.items():
        i = wide.index(name)
        effect = wide.effects[i]
        values = f.theta[wide.slices[i]]
        clearly = f.bic < best.bic - identifier.settings.bic_threshold
        if clearly and effect.implausible(list(values), f.forms.get(name, 0)):
            return True
    return False


def _rejected(identifier: Identifier, data: TrajectoryData, sigma, current: Fit, remaining):
    """What the data still ask for beyond the named effects, but only outside its physical range: fits over the
    whole search range of the ``remaining`` candidates (those whose physical fit is pinned at a bound of its
    range: any other has the same optimum inside it). Returns (rejected: name -> reason, coefficients,
    bic_drop, residual_reduction; fits made)."""
    wide = identifier.unconstrained()
    fits, tried, _ = extensions_of(wide, data, sigma, current, remaining) if remaining else ({}, 0, {})
    rejected, flexible = {}, None
    for name, f in fits.items():
        reason = implausible(wide, f)
        if reason is None or not identifier.settings.needed(f, current):
            continue
        if identifier.shapes(current.active):  # missing structure only if the flexible shapes leave it
            still, flexible, _, made = needed_beyond_shapes(identifier, data, sigma, current.active, name, current,
                                                            flexible)
            tried += made
            if not still:
                continue
        rejected[name] = {"reason": reason, "coefficients": wide.coefficients(f, name),
                          "bic_drop": current.bic - f.bic, "residual_reduction": 1.0 - f.rss / current.rss}
    return rejected, tried


def sandwich(identifier: Identifier, data: TrajectoryData, sigma, fit: Fit) -> dict:
    """95 % intervals of the named coefficients from the sandwich ``covariance`` (``quantile95`` of the
    windows)."""
    half = quantile95(len(data.x)) * np.sqrt(np.maximum(np.diag(identifier.covariance(data, sigma, fit)), 0.0))
    intervals, j = {}, 0
    for name in fit.active:
        intervals[name] = {}
        for p, value in identifier.coefficients(fit, name).items():
            intervals[name][p] = [value - half[j], value + half[j]]
            j += 1
    return intervals


def null_intervals(identifier: Identifier, data: TrajectoryData, sigma, fit: Fit) -> dict:
    """95 % sandwich intervals of the parameters that have a null value (``Effect.null``), conditional on the
    shape parameters of their effects (a ground effect's h and p): the question is whether the effect's size is
    resolved at the shape the data chose; a Wald interval over a poorly determined shape is not an answer to
    it. Returns {name: {param: [lo, hi]}} for those parameters."""
    keep, names = [], []
    for name in fit.active:
        effect = identifier.effects[identifier.index(name)]
        for p in identifier.coefficients(fit, name):
            null = dict(zip(effect.params, effect.null or (None,) * len(effect.params)))[p]
            if null is not None or effect.null is None:
                keep.append(len(names))
            names.append((name, p))
    half = quantile95(len(data.x)) * np.sqrt(np.maximum(np.diag(identifier.covariance(data, sigma, fit, keep)),
                                                         0.0))
    out = {name: {} for name in fit.active}
    for h, j in zip(half, keep):
        name, p = names[j]
        value = identifier.coefficients(fit, name)[p]
        out[name][p] = [value - h, value + h]
    return out


def correlations(identifier: Identifier, data: TrajectoryData, sigma, fit: Fit) -> dict:
    """Correlations of the fitted coefficients from the sandwich covariance: ("effect.param", "effect.param")
    -> rho, for every pair."""
    rho = identifier.correlation(data, sigma, fit)
    names = [f"{name}.{p}" for name in fit.active for p in identifier.coefficients(fit, name)]
    return {(names[i], names[j]): float(rho[i, j]) for i in range(len(names)) for j in range(i + 1, len(names))}


def bootstrap(identifier: Identifier, data: TrajectoryData, sigma, fit: Fit, n_boot: int, seed: int) -> dict:
    """95 % intervals of the named coefficients by resampling trajectories (percentile bootstrap)."""
    rng = np.random.default_rng(seed)
    draws = {name: [] for name in fit.active}
    for _ in range(n_boot):
        pick = rng.integers(0, len(data.u), len(data.u))
        warm = dataclasses.replace(fit, x0=fit.x0[pick])
        refit = identifier.fit(data.pick(pick), sigma, fit.active, warm=warm)
        for name in fit.active:
            draws[name].append(list(identifier.coefficients(refit, name).values()))
    return {name: {p: [float(np.percentile(np.array(v)[:, j], 2.5)), float(np.percentile(np.array(v)[:, j], 97.5))]
                   for j, p in enumerate(identifier.coefficients(fit, name))} for name, v in draws.items()}


def detection_limits(identifier: Identifier, data: TrajectoryData, sigma, fit: Fit) -> dict:
    """The smallest size of each candidate effect that ``fit`` does not have which selection would name from
    these data: the first coefficient of the effect in its default form and starting shape, at which its
    expected (noise-free, linearised) residual reduction, profiled against the fit's coefficients and every
    window's initial state, meets both ``bic_threshold`` and ``min_reduction``. An effect smaller than this is
    one the data cannot resolve, not one they rule out. Only for effects whose size has a null value of 0 and
    that are not hidden (a lag's time constant has no linearisation at 0). Returns {name: {param, smallest,
    unit, excitation}}."""
    settings = identifier.settings
    catalog = {e.name: e for e in identifier.effects}
    names = [name for name in identifier.candidates if name not in fit.active and not catalog[name].hidden
             and catalog[name].null and catalog[name].null[0] == 0.0]
    if not names:
        return {}
    # one Jacobian with every such candidate on at size 0 (their terms add, so each column is what it would be
    # alone), each column profiled against the fit's own coefficients and initial states only
    theta, columns, added = fit.theta.copy(), [], {}
    for name in names:
        i = identifier.index(name)
        block = identifier._initial_theta()[identifier.slices[i]]
        block[0] = 0.0
        theta[identifier.slices[i]] = block
        columns.append(fit.n_params + sum(added.values()))
        added[name] = len(identifier.effects[i].used(0))
    probe = dataclasses.replace(fit, active=fit.active + tuple(names), theta=theta,
                                n_params=fit.n_params + sum(added.values()))
    _, jq, jx = identifier.jacobian(data, sigma, probe)
    gram = np.linalg.pinv(np.einsum("nmi,nmj->nij", jx, jx))

    def off_states(a):
        """``a`` (N, m, k) less its projection on each window's initial-state columns."""
        return a - np.einsum("nmi,nij->nmj", jx, gram @ np.einsum("nmi,nmj->nij", jx, a))
    sizes = off_states(jq[:, :, columns])
    if fit.n_params:
        others = off_states(jq[:, :, :fit.n_params])
        coupling = np.linalg.lstsq(np.einsum("nmi,nmj->ij", others, others),
                                   np.einsum("nmi,nmk->ik", others, sizes), rcond=None)[0]
        sizes = sizes - others @ coupling
    out = {}
    for k, name in enumerate(names):
        effect = identifier.effects[identifier.index(name)]
        information = float(np.sum(sizes[..., k] ** 2))
        wanted = fit.rss * max((settings.bic_threshold + added[name] * math.log(fit.n)) / fit.n,
                               settings.min_reduction)
        out[name] = {"param": effect.params[0], "smallest": math.sqrt(wanted / information) if information > 0
                     else math.inf, "unit": effect.units[0], "excitation": effect.excitation}
    return out
