"""Which effects the data need: the search over sets of effects (``Search``: forward steps, backward checks,
swaps, form revisits and an exhaustive check, so that the answer does not depend on the path it took), the
evidence a named effect must show (a BIC and residual drop, need beyond the other effects' flexible shapes, an
interval clear of its null value, help on flights the fit did not use), and what the data cannot tell apart
(``confounded``) or ask for only outside a physical range (``rejected``).

The method step by step is the Selection section of the documentation's identification page
(``docs/identification.md``); every hyperparameter named here is a field of ``SelectionSettings``.
"""

import dataclasses
import itertools
import math

import numpy as np

from reachsafe.identification.curves import POINTS, curve_of, logged_points
from reachsafe.identification.identify import Fit, Identifier, TrajectoryData, at_once
from reachsafe.identification.lsq import MAX_ITERATIONS
from reachsafe.identification.statistics import quantile95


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
    form's BIC difference and coefficients with the rest of the fit as it is; ``fits_only``: effects dropped
    because they make flights the fit did not use worse, and ``carried``: the same check of each named effect
    (name -> the pooled out-of-fold RMSE with and without it, ``evaluation.carry_over``); ``named``: the effects
    the report names (the fit's active ones less the confounded)."""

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
    fits_only: dict = dataclasses.field(default_factory=dict)
    carried: dict = dataclasses.field(default_factory=dict)

    @property
    def named(self) -> tuple:
        hidden = {name for group in self.confounded for name in group["effects"]}
        return tuple(name for name in self.fit.active if name not in hidden)


def select(identifier: Identifier, data: TrajectoryData, sigma, base: Fit | None = None,
           intervals=None, carry_over=None) -> Selection:
    """Select the effects the data need (module docstring): ``Search(...).run()``. ``base``: the fit without
    effects, if already made; ``intervals(fit) -> {name: {param: [lo, hi]}}``: 95 % intervals (default:
    ``sandwich``); ``carry_over(fit) -> {name: {"with": e, "without": e}}``: each effect's out-of-fold error
    on flights its fit did not use (default: not checked)."""
    return Search(identifier, data, sigma, base, intervals, carry_over).run()


def effect_set(fit: Fit, names=None) -> frozenset:
    """The set of effects of ``fit`` (or its ``names``) with the form each is in: what a fit is made for."""
    return frozenset((n, fit.forms.get(n, 0)) for n in (fit.active if names is None else names))


@dataclasses.dataclass(frozen=True)
class Evidence:
    """What the evidence phase leaves (``Search.evidence``): the fit whose every effect is needed, the BIC and
    residual rise of removing each (``evidence``), the effects dropped because the others' flexible shapes
    take them (``shape_only``) or because their interval contains their null value (``unresolved``), and
    ``lost``: effects dropped as shape-only while a correlated effect stands in (name -> (partner, the fit with
    both))."""

    fit: Fit
    evidence: dict
    shape_only: dict
    unresolved: dict
    lost: dict
    fits_only: dict = dataclasses.field(default_factory=dict)


class Search:
    """The selection of the effects the data need, as phases over one log (module docstring).

    ``run`` is the whole search: ``settle`` (forward steps, backward checks and swaps, ``forward``; then form
    revisits, ``revisit``, and the exhaustive check, ``exhaustive``, each of which may search again), then
    ``evidence`` (every named effect's evidence, shape, null and carry-over checks, dropping what fails),
    ``confounding`` (what the data cannot tell apart), ``rejected`` (what the data ask for only outside a
    physical range) and ``selection`` (the report's ``Selection``). Every fit is made once per set of effects in
    their forms (``without``, ``extend``, ``swaps``, ``in_each_form``); ``tried`` counts the fits made.

    Parameters
    ----------
    identifier : Identifier
        The fitter (its model, candidates and ``SelectionSettings``).
    data : TrajectoryData
        The fit windows.
    sigma : array
        The noise level of each measured state.
    base : Fit, optional
        The fit without effects, if already made.
    intervals : callable, optional
        ``intervals(fit) -> {name: {param: [lo, hi]}}``, 95 % intervals (default: ``sandwich``).
    carry_over : callable, optional
        ``carry_over(fit) -> {name: {"with": e, "without": e}}``: the error on flights the fit did not use with
        and without each effect (``evaluation.carry_over``); an effect without which those flights are predicted
        as well or better is dropped in the evidence phase (``fits_only``). Default: not checked.
    """

    def __init__(self, identifier: Identifier, data: TrajectoryData, sigma, base: Fit | None = None,
                 intervals=None, carry_over=None):
        self.identifier, self.data, self.sigma = identifier, data, sigma
        self.settings = identifier.settings
        self.sandwiched = intervals is None
        self._interval_of = intervals or (lambda fit: sandwich(identifier, data, sigma, fit))
        self.empty = identifier.fit(data, sigma) if base is None else base
        self._carry_over, self._carried = carry_over, {}
        self.tried, self.visited, self.dropped = 1, {frozenset()}, set()
        self._intervals, self._refits, self._extended, self._swaps, self._exhaustive, self._forms = \
            {}, {}, {}, {}, {}, {}
        self._cold = ({}, {})  # sets of effects screened, and converged, from the fit without effects

    # -- fits, each made once ------------------------------------------------------------------------
    def intervals(self, fit: Fit) -> dict:
        key = (frozenset(fit.active), fit.rss)
        if key not in self._intervals:
            self._intervals[key] = self._interval_of(fit)
        return self._intervals[key]

    def without(self, fit: Fit, name: str) -> Fit:
        """``fit`` refitted without ``name``."""
        return self.each_without(fit, (name,))[name]

    def each_without(self, fit: Fit, names) -> dict:
        """``fit`` refitted without each of ``names`` (name -> fit; the fits not made yet run at once)."""
        others = {name: tuple(a for a in fit.active if a != name) for name in names}
        keys = {name: effect_set(fit, active) for name, active in others.items()}
        new = [name for name in others if keys[name] not in self._refits]
        refits = at_once(lambda name: self.identifier.fit(self.data, self.sigma, others[name], warm=fit), new,
                         self.settings.threads)
        self._refits.update({keys[name]: refit for name, refit in zip(new, refits)})
        self.tried += len(new)
        return {name: self._refits[keys[name]] for name in names}

    def extend(self, fit: Fit, complete: bool = False) -> tuple[dict, dict]:
        """``extensions_of`` ``fit`` by every candidate it lacks: (converged fits by name, screened fits by
        name). ``complete``: every candidate converged, not only the screen's best (the screen ranks the
        candidates; it never decides that none is needed)."""
        k = effect_set(fit)
        if k not in self._extended:
            options = [name for name in self.identifier.candidates if name not in fit.active]
            self._extended[k] = extensions_of(self.identifier, self.data, self.sigma, fit, options) if options \
                else ({}, 0, {})
            self.tried += self._extended[k][1]
        converged, made, screened = self._extended[k]
        rest = [name for name in screened if name not in converged]
        if complete and rest:
            fits = at_once(lambda name: self.identifier.fit(self.data, self.sigma, fit.active + (name,), warm=fit,
                                                            screen=self.settings.screen_steps),
                           rest, self.settings.threads)
            converged = {**converged, **dict(zip(rest, fits))}
            self._extended[k] = converged, made + len(rest), screened
            self.tried += len(rest)
        return converged, screened

    def swaps(self, fit: Fit) -> dict:
        """Fits with one named effect replaced by one candidate not named: (out, in) -> fit (a set whose
        extensions were already made, e.g. on the forward path, gives them without new fits)."""
        k = effect_set(fit)
        if k not in self._swaps:
            moves, found = {}, {}
            for out, poorer in self.each_without(fit, fit.active).items():
                if effect_set(poorer) in self._extended:
                    found.update({(out, name): f for name, f in self._extended[effect_set(poorer)][0].items()
                                  if name not in fit.active})
                    continue
                for name in self.identifier.candidates:
                    if name not in fit.active:
                        moves[(out, name)] = (poorer.active + (name,), poorer)
            fits, made, _ = _screened(self.identifier, self.data, self.sigma, moves) if moves else ({}, 0, {})
            self._swaps[k] = {**found, **fits}
            self.tried += made
        return self._swaps[k]

    def in_each_form(self, fit: Fit, name: str) -> list:
        """``forms_of`` ``fit`` and ``name``."""
        k = (effect_set(fit), fit.rss, name)
        if k not in self._forms:
            self._forms[k] = forms_of(self.identifier, self.data, self.sigma, fit, name)
            self.tried += len(self._forms[k])
        return self._forms[k]

    def better(self, fits) -> Fit | None:
        """The best plausible fit of ``fits`` whose set of effects was not visited yet, with no effect the evidence
        phase dropped."""
        plausible = [f for f in fits if implausible(self.identifier, f) is None and effect_set(f) not in self.visited
                     and self.dropped.isdisjoint(f.active)]
        return min(plausible, key=lambda f: f.bic) if plausible else None

    # -- the search -----------------------------------------------------------------------------------
    def forward(self, current: Fit) -> Fit:
        """Forward steps, backward checks and swaps from ``current`` until none is needed."""
        needed = self.settings.needed
        while True:
            options = [name for name in self.identifier.candidates if name not in current.active and
                       name not in self.dropped]
            by_name, screened = self.extend(current)
            best = self.better(by_name.values())
            if best is None or not needed(best, current):  # no step on the screen's best: before the search
                by_name, screened = self.extend(current, complete=True)  # stops, every candidate converged
                best = self.better(by_name.values())
            pinned = [name for name in options if _pinned(self.identifier, screened[name], name)]
            if best is not None and needed(best, current):
                if current.active and _wants_unphysical(self.identifier, self.data, self.sigma, current, pinned,
                                                        best):
                    return current  # the data ask for a new effect with an unphysical sign: a plausible one
                    # would only stand in for it
                current = self.step(best)
                continue
            swap = self.better(self.swaps(current).values()) if current.active else None
            if swap is not None and swap.bic < current.bic:
                current = swap
                self.visited.add(effect_set(current))
                continue
            return current

    def step(self, best: Fit) -> Fit:
        """``best`` taken as the current fit, then each of its earlier effects dropped where no longer needed."""
        current = best
        self.visited.add(effect_set(current))
        for name in current.active[:-1]:
            poorer = self.without(current, name)
            if not self.settings.needed(current, poorer) and implausible(self.identifier, poorer) is None:
                current = poorer
        return current

    def revisit(self, fit: Fit) -> Fit:
        """Every named effect's form chosen again, the others as fitted, by the rule that chose it when the effect
        entered (``choose_form``): a form taken early, before the effects it stood in for were named, is not kept
        for that reason alone. A form refused only because its added parameter trades off with another named
        effect is tried without that effect as well (``freed``)."""
        for name in fit.active:
            if name in fit.active and len(self.identifier.effects[self.identifier.index(name)].forms) > 1:
                fits = self.in_each_form(fit, name)
                fit = self.freed(choose_form(self.identifier, self.data, self.sigma, fits), name, fits)
        return fit

    def freed(self, chosen: Fit, name: str, fits: list) -> Fit:
        """``chosen``, or the best form of ``fits`` (effect ``name`` in each form) that fits better than it by
        ``form_evidence`` and was refused, refitted without the named effect it trades off with (correlated by
        ``confounded_correlation`` or more), where that fit wins against ``chosen`` by the form rules
        (``form_wins``, its added parameters ``resolved``): a curve first named in part as another effect (a
        thrust offset as a bias) leaves that effect redundant, and the form is the finding."""
        settings, form = self.settings, chosen.forms.get(name, 0)
        better = [f for j, f in enumerate(fits) if j != form and math.isfinite(f.rss) and
                  chosen.bic - f.bic > settings.form_evidence]
        if not better:
            return chosen
        other = min(better, key=lambda f: f.bic)
        partner = _confounded_with(self.identifier, self.data, self.sigma, other, name)
        if partner is None:
            return chosen
        alone = self.without(other, partner)
        args = (self.identifier, self.data, self.sigma, chosen, alone)
        if implausible(self.identifier, alone) is None and settings.form_wins(*args) and settings.resolved(*args):
            return alone
        return chosen

    def exhaustive(self, fit: Fit) -> Fit:
        """Every set of at most as many effects as ``fit`` has, each started cold (every effect from all its
        starting rows and forms, so no form taken on the path carries over), screened, the best converged; the
        best if it beats ``fit``, else ``fit``."""
        size = len(fit.active)
        if len(self.identifier.candidates) > self.settings.exhaustive_catalog or not size:
            return fit
        if size not in self._exhaustive:
            moves = {names: (names, self.empty) for k in range(1, size + 1)
                     for names in itertools.combinations(self.identifier.candidates, k)}
            known = self._cold  # the sets a smaller check screened and converged: the same fits
            first = self._extended.get(effect_set(self.empty))  # the first step's single effects: the same fits
            if first:
                known = tuple({**{(name,): f for name, f in fits.items()}, **made} for fits, made in
                              zip((first[2], first[0]), known))
            fits, made, screened = _screened(self.identifier, self.data, self.sigma, moves, known)
            self.tried += made
            self._exhaustive[size] = fits
            self._cold = ({**known[0], **screened}, {**known[1], **fits})
        best = self.better(self._exhaustive[size].values())
        return best if best is not None and best.bic < fit.bic else fit

    def settle(self, start: Fit) -> Fit:
        """The search from ``start``, then rounds of form revisits and the exhaustive check until the forms stand
        and no unseen set does better (either searches again)."""
        current = self.forward(start)
        for _ in range(self.settings.revisits):
            moved = self.revisit(current)
            if effect_set(moved) == effect_set(current):
                moved = self.exhaustive(current)
            if effect_set(moved) == effect_set(current):
                break
            self.visited.add(effect_set(moved))
            current = self.forward(moved)
        return current

    # -- what the named effects must show ------------------------------------------------------------
    def evidence(self, current: Fit) -> Evidence:
        """Every named effect's evidence (the BIC and residual rise without it), its need beyond the others'
        flexible shapes and its interval against its null value; the weakest effect that fails is dropped and
        the rest checked again, until every one stands."""
        shape_only, unresolved, lost, fits_only = {}, {}, {}, {}
        while True:
            current = self.continued(current)
            evidence, weakest = self.weakest(current, shape_only)
            if weakest is None:
                weakest = self.unresolved(current, evidence, unresolved)
            if weakest is None:
                weakest = self.not_carried(current, fits_only)
            if weakest is None:
                break
            dropped = [name for name in current.active if name not in weakest.active][0]
            partner = self.stand_in(current, dropped, shape_only)
            if partner is not None:  # needed, but dropped as shape-only while a correlated effect stands in
                lost[dropped] = (partner, current)
            current = weakest
        return Evidence(current, evidence, {name: v for name, v in shape_only.items() if name not in current.active},
                        {name: v for name, v in unresolved.items() if name not in current.active}, lost,
                        {name: v for name, v in fits_only.items() if name not in current.active})

    def carried(self, fit: Fit) -> dict:
        """``carry_over`` of ``fit`` (made once per set of effects), or {} where it is not checked."""
        if self._carry_over is None or not fit.active:
            return {}
        k = effect_set(fit)
        if k not in self._carried:
            self._carried[k] = self._carry_over(fit)
            self.tried += len(fit.active) * 2 * max((v["folds"] for v in self._carried[k].values()), default=0)
        return self._carried[k]

    def not_carried(self, current: Fit, fits_only: dict) -> Fit | None:
        """The refit without the named effect that helps flights the fit did not use least (recorded in
        ``fits_only``), where those flights are predicted as well or better without it; or None."""
        found = self.carried(current)
        worst = max((name for name in found if found[name]["with"] >= found[name]["without"]),
                    key=lambda name: found[name]["with"] - found[name]["without"], default=None)
        if worst is None:
            return None
        fits_only[worst] = {**found[worst], "coefficients": self.identifier.coefficients(current, worst)}
        return self.without(current, worst)

    def continued(self, fit: Fit) -> Fit:
        """A fit that ran out of iterations, continued first: evidence and intervals are those of the fit named."""
        if fit.converged:
            return fit
        self.tried += 1
        return self.identifier.fit(self.data, self.sigma, fit.active, warm=fit,
                                   iterations=self.settings.unconverged_retry * MAX_ITERATIONS)

    def weakest(self, current: Fit, shape_only: dict) -> tuple[dict, Fit | None]:
        """Each named effect's evidence, and the refit without the weakest effect that is not needed (by the
        thresholds, or beyond the other effects' flexible shapes: recorded in ``shape_only``), or None."""
        poorer = self.each_without(current, current.active)
        evidence = {name: {"bic_drop": f.bic - current.bic, "residual_reduction": 1.0 - current.rss / f.rss}
                    for name, f in poorer.items()}
        weak = {name: not self.settings.needed(current, f) for name, f in poorer.items()}
        others = {name: tuple(a for a in current.active if a != name) for name in current.active}
        asked = [name for name in current.active if not weak[name] and self.identifier.shapes(others[name])]
        for name, (still, flexible, with_it, made) in zip(asked, at_once(  # still needed when the others take a
                lambda name: needed_beyond_shapes(self.identifier, self.data, self.sigma, others[name], name,
                                                  poorer[name]), asked, self.settings.threads)):  # flexible shape?
            self.tried += made
            if not still:
                weak[name] = True
                shape_only[name] = {"shapes": list(self.identifier.shapes(others[name])),
                                    "bic_drop": flexible.bic - with_it.bic,
                                    "residual_reduction": 1.0 - with_it.rss / flexible.rss}
        candidates = [name for name in current.active if weak[name] and implausible(self.identifier, poorer[name])
                      is None]
        weakest = min(candidates, key=lambda name: evidence[name]["bic_drop"], default=None)
        return evidence, None if weakest is None else poorer[weakest]

    def unresolved(self, current: Fit, evidence: dict, unresolved: dict) -> Fit | None:
        """The refit without the weakest named effect whose 95 % interval contains its null value (recorded in
        ``unresolved``), or None."""
        found = null_intervals(self.identifier, self.data, self.sigma, current) if current.active else {}
        weakest = None
        for name in current.active:
            reason = self.through_null(current, name, found[name])
            if reason is not None and (weakest is None or evidence[name]["bic_drop"] < weakest[1]):
                weakest = (self.without(current, name), evidence[name]["bic_drop"])
                unresolved[name] = {"reason": reason, "coefficients": self.identifier.coefficients(current, name)}
        return None if weakest is None else weakest[0]

    def stand_in(self, current: Fit, dropped: str, shape_only: dict) -> str | None:
        """The named effect that stands in for ``dropped`` (dropped as shape-only, yet resolved in ``current``):
        correlated with it by ``confounded_correlation`` or more, and not by its own shape; or None."""
        if dropped not in shape_only:
            return None
        partner = _confounded_with(self.identifier, self.data, self.sigma, current, dropped)
        shapes = () if partner is None else self.identifier.shapes((partner,))
        if partner is None or (shapes and shapes[0] in shape_only[dropped]["shapes"]):
            return None  # the partner's own shape absorbed it: a shape mismatch of the partner, not a confound
        resolved = self.through_null(current, dropped, null_intervals(self.identifier, self.data, self.sigma,
                                                                      current)[dropped]) is None
        return partner if resolved else None

    def through_null(self, fit: Fit, name: str, interval: dict) -> str | None:
        """Why the size of ``name`` in ``fit`` is not resolved (its 95 % ``interval`` contains its null value,
        ``Effect.through_null``), or None. An effect with a curve, in a form that fits a parameter with no null
        value beside its size (a thrust curve's offset, quadratic term or rotor-speed share), is resolved as well
        where what it adds is clear of its 95 % band at some point of the range flown: its size at 0 is not "no
        effect" in that form (a propeller map with the model's full-thrust gain right has delta_k = 0)."""
        effect = self.identifier.effects[self.identifier.index(name)]
        reason = effect.through_null(interval)
        nulls = effect.null or (None,) * len(effect.params)
        if reason is None or effect.curve is None or all(nulls[i] is not None for i in effect.used(
                fit.forms.get(name, 0))):
            return reason
        curve = curve_of(self.identifier, self.data, self.sigma, fit, name)
        half = 0.5 * (np.array(curve.band)[:, 1] - np.array(curve.band)[:, 0])
        if np.any(np.abs(curve.added) > half):
            return None
        return reason + f", and what it adds over {curve.input} is within its 95 % band everywhere flown"

    # -- what the data cannot tell apart, and what they ask for beyond the catalog ------------------------
    def confounding(self, found: Evidence) -> list:
        """Groups of named effects the data cannot tell apart: strongly correlated with one of them not fixed
        for all that, one dropped while its correlated partner stands in for it, or interchangeable by BIC."""
        current, groups = found.fit, []
        if len(current.active) > 1:
            groups += self.correlated(current, groups)
        groups += self.stood_in(found, groups)
        return groups + self.interchangeable(current, groups)

    def stood_in(self, found: Evidence, groups: list) -> list:
        """Effects dropped as shape-only while a correlated partner, still named, stands in for them, where the
        dropped effect could stand in for the partner too: the fit with it in the partner's place is within
        ``confounded_bic`` BIC units (where it fits clearly worse, the data tell the two apart: the partner is
        needed, the dropped effect only absorbed a part of it)."""
        current, out = found.fit, []
        for name, (partner, joint) in found.lost.items():
            taken = {n for g in groups + out for n in g["effects"]}
            if partner in current.active and name not in current.active and partner not in taken and \
                    name not in taken and not self.apart(current, partner, name):
                rho = _confounded_with(self.identifier, self.data, self.sigma, joint, name, value=True)
                out.append(self.group((partner, name), f"fitted together their estimates are correlated "
                                      f"{rho:+.4f}, and {name} was dropped while {partner} stands in for it",
                                      {partner: self.identifier.coefficients(current, partner),
                                       name: self.identifier.coefficients(joint, name)}, (partner,)))
        return out

    def apart(self, fit: Fit, named: str, dropped: str) -> bool:
        """Do the data tell ``dropped`` from ``named``: does ``fit`` with ``dropped`` in the place of ``named`` (the
        swap's fit where ``swaps`` made it, else fitted from the refit without ``named``) fit worse by
        ``confounded_bic`` or more, or ask for an implausible value?"""
        swap = self._swaps.get(effect_set(fit), {}).get((named, dropped))
        if swap is None:
            poorer = self.without(fit, named)
            self.tried += 1
            swap = self.identifier.fit(self.data, self.sigma, poorer.active + (dropped,), warm=poorer)
        return implausible(self.identifier, swap) is not None or swap.bic - fit.bic >= self.settings.confounded_bic

    def interchangeable(self, current: Fit, groups: list) -> list:
        """Named effects that a candidate not named replaces within ``confounded_bic`` BIC units."""
        out = []
        for (out_name, name), f in sorted(self.swaps(current).items(), key=lambda item: item[1].bic) \
                if current.active else ():
            taken = {n for g in groups + out for n in g["effects"]}
            if out_name in taken or name in taken or implausible(self.identifier, f) is not None:
                continue
            if f.bic - current.bic < self.settings.confounded_bic and \
                    self.settings.needed(f, self.without(current, out_name)) and \
                    not draws_the_same_curve(self.identifier, self.data, current, out_name, f, name):
                out.append(self.group((out_name, name), f"replacing {out_name} by {name} changes the BIC by only "
                                      f"{f.bic - current.bic:.1f}",
                                      {out_name: self.identifier.coefficients(current, out_name),
                                       name: self.identifier.coefficients(f, name)}, (out_name,)))
        return out

    def correlated(self, current: Fit, groups: list) -> list:
        """Named effects whose estimates the data cannot separate: their combination is fixed, not each (one of
        the two has a wide interval)."""
        def spread(coefficient: str) -> float:
            """Half the 95 % interval of "effect.param" relative to its estimate."""
            name, param = coefficient.split(".")
            lo, hi = self.intervals(current)[name][param]
            return 0.5 * (hi - lo) / max(abs(self.identifier.coefficients(current, name)[param]), 1e-300)
        found = []
        for (a, b), rho in correlations(self.identifier, self.data, self.sigma, current).items():
            ea, eb = a.split(".")[0], b.split(".")[0]
            taken = {n for g in groups + found for n in g["effects"]}
            if ea != eb and abs(rho) >= self.settings.confounded_correlation and ea not in taken and \
                    eb not in taken and max(spread(a), spread(b)) > self.settings.confounded_spread:
                found.append(self.group((ea, eb), f"their estimates are correlated {rho:+.4f}: the data fix one "
                                        f"combination of {a} and {b}, not each",
                                        {n: self.identifier.coefficients(current, n) for n in (ea, eb)}, (ea, eb)))
        return found

    def group(self, effects, reason: str, coefficients: dict, selected) -> dict:
        """A confounded group as the report has it."""
        catalog = {e.name: e for e in self.identifier.effects}
        return {"effects": list(effects), "reason": reason, "coefficients": coefficients,
                "separate_by": "; ".join(f"{n}: {catalog[n].excitation}" for n in effects if catalog[n].excitation),
                "selected": list(selected)}

    def rejected(self, current: Fit, shape_only: dict) -> dict:
        """``_rejected``: what the data ask for beyond ``current`` only outside a physical range, of the
        candidates pinned at a bound of their physical range (not those only a shape mismatch asks for)."""
        converged, _ = self.extend(current, complete=True)
        pinned = [name for name, f in converged.items() if _pinned(self.identifier, f, name) and
                  name not in shape_only]
        rejected, made = _rejected(self.identifier, self.data, self.sigma, current, pinned)
        self.tried += made
        return rejected

    # -- the result -----------------------------------------------------------------------------------
    def final_intervals(self, current: Fit) -> dict:
        """The named coefficients' 95 % intervals; with the sandwich, an effect's size conditional on its shape."""
        final = self.intervals(current) if current.active else {}
        if self.sandwiched:
            for name, values in (null_intervals(self.identifier, self.data, self.sigma, current)
                                 if current.active else {}).items():
                final[name] = {**final[name], **values}
        return final

    def diverged(self, current: Fit) -> tuple:
        """Candidates that could not be fitted (every start's simulation diverged)."""
        return tuple(sorted({name for fits, _, screened in self._extended.values() for name, f in
                             (*fits.items(), *screened.items()) if f.status == "diverged"} - set(current.active)))

    def other_forms(self, current: Fit) -> dict:
        """How clearly the data chose each named effect's form: every other form's BIC difference and
        coefficients."""
        forms = {}
        for name in current.active:
            effect = self.identifier.effects[self.identifier.index(name)]
            if len(effect.forms) > 1:
                fits = self.in_each_form(current, name)
                forms[name] = {effect.forms[j]: {"bic_difference": f.bic - current.bic,
                                                 "coefficients": self.identifier.coefficients(f, name),
                                                 **self.form_curve(f, name)}
                               for j, f in enumerate(fits) if j != current.forms.get(name, 0)}
        return forms

    def form_curve(self, fit: Fit, name: str) -> dict:
        """The curve of effect ``name`` in another form, where it has one and the form has coefficients that may
        trade off (what the data say of that form's curve, chosen or not)."""
        if len(self.identifier.coefficients(fit, name)) < 2 or not math.isfinite(fit.rss):
            return {}
        curve = curve_of(self.identifier, self.data, self.sigma, fit, name)
        return {} if curve is None else {"curve": curve.to_json(self.settings.confounded_spread)}

    def searched(self) -> Evidence:
        """``settle`` from the empty model, then ``evidence``; while the evidence phase leaves another set than
        the search settled on (an effect dropped, the others' forms chosen again without it), the search
        settles again from there, for up to ``revisits`` rounds (an effect the evidence phase dropped is not
        named again), and the evidence phase checks what it settles on."""
        settled = self.settle(self.empty)
        found = self.evidence(settled)
        for _ in range(self.settings.revisits):
            if effect_set(found.fit) == effect_set(settled):
                break
            self.dropped |= set(settled.active) - set(found.fit.active)
            settled = self.settle(found.fit)
            if effect_set(settled) == effect_set(found.fit):
                break
            later = self.evidence(settled)
            named = set(later.fit.active)
            found = Evidence(later.fit, later.evidence,
                             *({n: v for n, v in {**before, **after}.items() if n not in named}
                               for before, after in ((found.shape_only, later.shape_only),
                                                     (found.unresolved, later.unresolved), (found.lost, later.lost),
                                                     (found.fits_only, later.fits_only))))
        return found

    def run(self) -> Selection:
        found = self.searched()
        current = found.fit
        confounded = self.confounding(found)
        hidden = {m for g in confounded for m in g["effects"]}
        shape_only = {n: v for n, v in found.shape_only.items() if n not in hidden}
        rejected = self.rejected(current, shape_only)
        return Selection(current, found.evidence, self.final_intervals(current), self.tried, rejected, shape_only,
                         found.unresolved, confounded, self.diverged(current), self.other_forms(current),
                         found.fits_only, self.carried(current))


def draws_the_same_curve(identifier: Identifier, data: TrajectoryData, current: Fit, named: str, fit: Fit,
                         other: str) -> bool:
    """Does effect ``other`` of ``fit``, in its form there, reproduce the curve of the named effect ``named`` of
    ``current`` over the logged range (``Effect.curve``: a thrust curve's offset draws a bias exactly)? Then it is
    not another explanation but the same one with more freedom, and the two are not confounded."""
    curves = [identifier.effects[identifier.index(n)] for n in (named, other)]
    if any(e.curve is None for e in curves) or curves[0].curve_of != curves[1].curve_of:
        return False
    model = identifier.model
    x = logged_points(model, data, curves[0].curve_of, 2 * POINTS)

    def values(effect, f, name, q=None):
        i, form = identifier.index(name), f.forms.get(name, 0)
        p = np.array(f.theta[identifier.slices[i]], float)
        used = list(effect.used(form))
        if q is not None:
            p[used] = q
        return np.array([float(effect.curve(p, xi, model, form)) for xi in x]), p[used]
    target, _ = values(curves[0], current, named)
    start = values(curves[1], fit, other)[1]
    columns = [values(curves[1], fit, other, start + step)[0] - values(curves[1], fit, other, start)[0]
               for step in np.eye(len(start))]  # the curve is linear in its coefficients along these directions
    base = values(curves[1], fit, other, start)[0]
    step, *_ = np.linalg.lstsq(np.column_stack(columns), target - base, rcond=None)
    left = target - values(curves[1], fit, other, start + step)[0]
    return bool(np.max(np.abs(left)) <= 1e-6 * max(np.max(np.abs(target)), 1.0))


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
    form unless another clearly beats it (``SelectionSettings.form_wins``): the best of those that do (a better
    form refused, its added parameter not resolved, does not stand in the way of one that is)."""
    default, others = fits[0], sorted((f for f in fits[1:] if math.isfinite(f.rss)), key=lambda f: f.bic)
    for other in others:
        if not math.isfinite(default.rss) or identifier.settings.form_wins(identifier, data, sigma, default, other):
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
