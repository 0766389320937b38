"""``EffectSelector``: a log in, the report out -- the fit and held-out flights, selection on the fit windows,
the held-out errors of the base and the extended model, the certificate, and the report (the package's
docstring says what each module does)."""


import dataclasses
import time
from collections.abc import Callable

import numpy as np

from reachsafe.errors import ReachsafeError, check_finite
from reachsafe.identification.curves import curve_of
from reachsafe.identification.evaluation import (carry_over, certificate, leads, one_step_errors,
                                                 prediction_errors, samples, whiteness)
from reachsafe.identification.greybox import Effect, GreyBoxModel
from reachsafe.identification.identify import Fit, Identifier, TrajectoryData, at_once
from reachsafe.identification.logs import FlightLog
from reachsafe.identification.quality import find_glitches, noise_levels, refuse
from reachsafe.identification.report import IdentificationReport
from reachsafe.identification.rotors import rotor_lag
from reachsafe.identification.selection import bootstrap, correlations, detection_limits, select
from reachsafe.identification.settings import SelectionSettings


FIT_WINDOW = 3.0
"""Seconds per multiple-shooting window of a fit (``FlightLog.windows``): long enough for drags and lags to
show, short enough that an open-loop rollout of a double integrator stays well posed."""


MIN_FIT_WINDOWS = 6
"""Fit windows a log should give at least: a short log is cut into shorter windows (down to the held-out
horizon), so that the cluster-robust intervals rest on enough windows (with one, every pair of estimates
looks perfectly correlated)."""


def fit_window(log: FlightLog, window: float, held_out: float, horizon: float) -> float:
    """The window length for ``log``: ``window``, or shorter (not below ``horizon``) where the log's flights
    would otherwise give fewer than ``MIN_FIT_WINDOWS`` fit windows after ``held_out`` of them are held out."""
    total = sum(float(t[-1] - t[0]) for t in log.t)
    wanted = MIN_FIT_WINDOWS / (1.0 - held_out)
    return window if total / window >= wanted else max(min(window, horizon), total / wanted)


MIN_HELD_OUT_FLIGHTS = 4
"""Fewest flights for which whole flights are held out (with fewer, a quarter of them would be too much of the
data, or none)."""


def in_canonical_order(log: FlightLog) -> FlightLog:
    """The log's trajectories in the order of their flights' names (numbers before names, each in its own
    order), a flight's segments by time: the held-out split, the fit windows and the screen's sample of them
    depend on which flights a log holds, not on the order they came in (files, or rows of one file)."""
    def key(i):
        flight = log.flights[i]
        return isinstance(flight, str), flight, float(log.t[i][0])
    return log.subset(sorted(range(len(log)), key=key))


def split_held_out(log: FlightLog, held_out: float, rng, window: float) -> tuple[FlightLog, FlightLog]:
    """(fit, held-out) data: whole flights held out at random, or, for fewer than ``MIN_HELD_OUT_FLIGHTS``
    flights, windows of them."""
    flights = list(dict.fromkeys(log.flights))
    if len(flights) < MIN_HELD_OUT_FLIGHTS:
        log = log.windows(window)
        log = dataclasses.replace(log, flights=log.ids)
        flights = list(log.ids)
    order = rng.permutation(len(flights))
    n_test = max(1, int(round(held_out * len(flights))))
    if n_test >= len(flights):
        raise ReachsafeError(f"{len(flights)} flight(s) cannot be split into fit and held-out data")
    return (log.of_flights([flights[i] for i in order[n_test:]]), log.of_flights([flights[i] for i in order[:n_test]]))


class EffectSelector:
    """Identification as an estimator: what the model gets wrong, which named effect causes it, the extended
    model and the gain, from a measured log (the hyperparameters in the constructor, the learned values as
    attributes with a trailing underscore after ``fit``, as in scikit-learn).

    Parameters
    ----------
    model : GreyBoxModel
        The base model and its effect catalog.
    candidates : sequence of str, optional
        The catalog effects that may be named (default: all of them).
    held_out : float
        Fraction of the flights (or, for fewer than ``MIN_HELD_OUT_FLIGHTS``, of their windows) held out for
        the prediction errors, in (0, 1).
    window : float
        Seconds per multiple-shooting fit window (shorter for a short log: ``fit_window``).
    horizon : float, optional
        Seconds of the held-out rollouts (default: the model's ``horizon``, the spec's).
    n_boot : int
        0 for cluster-robust sandwich intervals, else the number of percentile-bootstrap resamples.
    seed : int
        Seed of the held-out split (and the bootstrap).
    refuse_glitches : bool
        Make glitch rows an error instead of excluding and listing them.
    optimiser : callable, optional
        The bounded least-squares solver of every fit (``Identifier``'s; default Levenberg-Marquardt).
    **settings
        Any field of ``SelectionSettings`` (``bic_threshold``, ``min_reduction``, ``form_evidence``,
        ``screened``, ``threads``, ``whiteness_limit``, ...), overriding its default.

    Attributes
    ----------
    report_ : IdentificationReport
        The report (``report_.to_json()`` is ``report.json``).
    effects_ : tuple of str
        The effects named, most important first.
    rejected_ : tuple of str
        The candidates the data ask for only outside their physical range.
    fit_ : Fit
        The selected fit (every effect selected, confounded ones included: what the extended model uses).
    identifier_ : Identifier
        The fitter, for ``fit_`` (``to_dynamics`` and the figures need both).
    details_ : dict
        The arrays behind the figures, with ``identifier`` and ``fit``.

    Raises
    ------
    ReachsafeError
        ``held_out`` outside (0, 1), a negative or non-integer ``n_boot``, a non-positive ``window`` or
        ``horizon``, an unknown candidate or setting, or a setting of the wrong type.

    Examples
    --------
    >>> from reachsafe.identification import EffectSelector
    >>> from reachsafe.cases.quadrotor import VerticalFlight, synthesize_flights
    >>> log = synthesize_flights(n_flights=12, seed=3, lag_tau=0.05)
    >>> selector = EffectSelector(VerticalFlight(k=12.0), bic_threshold=10.0).fit(log)
    >>> selector.effects_
    ('actuator_lag',)
    """

    def __init__(self, model: GreyBoxModel, candidates=None, *, held_out: float = 0.25, window: float = FIT_WINDOW,
                 horizon: float | None = None, n_boot: int = 0, seed: int = 0, refuse_glitches: bool = False,
                 optimiser=None, **settings):
        if not isinstance(held_out, (int, float)) or isinstance(held_out, bool) or not 0 < held_out < 1:
            raise ReachsafeError(f"held_out must lie in (0, 1), got {held_out!r}")
        if isinstance(n_boot, bool) or not isinstance(n_boot, int) or n_boot < 0:
            raise ReachsafeError(f"the number of bootstrap resamples must be an integer >= 0, got {n_boot!r}")
        for name, value in (("window", window), ("horizon", model.horizon if horizon is None else horizon)):
            if not check_finite(name, value) > 0:
                raise ReachsafeError(f"the {name} must be positive seconds, got {value!r}")
        known = {f.name for f in dataclasses.fields(SelectionSettings)}
        unknown = sorted(set(settings) - known)
        if unknown:
            raise ReachsafeError(f"unknown selection setting(s) {unknown} (SelectionSettings: bic_threshold, "
                                 "min_reduction, form_evidence, ...)")
        self.model, self.candidates, self.held_out, self.window = model, candidates, held_out, window
        self.horizon, self.n_boot, self.seed, self.refuse_glitches = horizon, n_boot, seed, refuse_glitches
        self.optimiser = optimiser
        self.settings = SelectionSettings(**settings)
        read = sorted({s for c in candidates or () if c in model.catalog for s in model.catalog[c].signals})
        Identifier(model, candidates, signals=read)  # an unknown candidate is refused here, before any log is read

    def get_params(self) -> dict:
        """The constructor's arguments (the settings as their own keys)."""
        return {"model": self.model, "candidates": self.candidates, "held_out": self.held_out,
                "window": self.window, "horizon": self.horizon, "n_boot": self.n_boot, "seed": self.seed,
                "refuse_glitches": self.refuse_glitches, "optimiser": self.optimiser,
                **dataclasses.asdict(self.settings)}

    def __repr__(self) -> str:
        changed = {k: v for k, v in self.get_params().items()
                   if k != "model" and v != EffectSelector(self.model).get_params()[k]}
        return f"EffectSelector({self.model.name}{''.join(f', {k}={v!r}' for k, v in changed.items())})"

    def fit(self, log: FlightLog, *, safe_sets: Callable | None = None, grid_points: int = 81,
            source: str = "the log", signals_at: dict | None = None) -> "EffectSelector":
        """Fit and select on the log's fit flights, test on the held-out ones; returns ``self``.

        The ``report_`` (an ``IdentificationReport``) has ``effects`` (most important first: name, form where the
        effect has several, coefficients, ci95, evidence = BIC rise when the effect is removed), ``unexplained``,
        ``rejected`` and
        ``shape_only`` candidates, ``state_range`` (per measured state the 1st and 99th percentiles of the fit
        windows' samples: where the fit rests on data), ``detection_limits`` (per candidate not named: the
        smallest size these data would name, ``selection.detection_limits``), ``baseline`` and ``extended``
        held-out errors and their relative ``gain``, the ``settings``; with ``safe_sets`` (a
        ``ModelEntry.safe_sets``), the E_spec(d) areas of both models, each with d its held-out SSM distance
        (``safe_set_area``, ``grid_points`` nodes per axis; a logged signal a named effect reads is a disturbance
        over the range logged there, or fixed at its value in ``signals_at``, name -> value). Glitch rows are
        excluded and listed under ``glitches``. ``source`` names the log in errors.

        Fits are made on the fit flights cut into windows, each with its own initial state (hidden states
        included); held-out errors are measured on rollouts of ``horizon`` seconds at whatever rate the log has.

        Raises
        ------
        ReachsafeError
            The log's states are not the model's, glitch rows with ``refuse_glitches``, a log too short to
            split, a base model that cannot simulate the log, ``grid_points`` below 11, a value in
            ``signals_at`` for a signal the log does not name or that is not finite.
        """
        model = self.model
        horizon = model.horizon if self.horizon is None else self.horizon
        if safe_sets and (isinstance(grid_points, bool) or not isinstance(grid_points, int) or grid_points < 11):
            raise ReachsafeError(f"grid points per axis must be an integer >= 11, got {grid_points!r}")
        if tuple(log.state_names) != tuple(model.states):
            raise ReachsafeError(f"the log has states {list(log.state_names)}, the model {model.name} needs "
                                 f"{list(model.states)}")
        held = signal_values(log, signals_at)
        start = time.perf_counter()
        split = self._split(log, horizon, source)
        identifier = Identifier.of_log(model, log, self.candidates, settings=self.settings, optimiser=self.optimiser)
        chosen, base_errors = self._select(identifier, split, source)
        fit = chosen.fit
        white, (extended, extended_detail), (fitted, _), limits = at_once(lambda call: call(), [
            lambda: whiteness(identifier, fit, split.data, split.sigma),
            lambda: prediction_errors(identifier, fit, split.test, split.sigma, split.horizon_samples),
            lambda: prediction_errors(identifier, fit, split.train, split.sigma,
                                      min(split.horizon_samples, max(len(t) for t in split.train.t))),
            lambda: detection_limits(identifier, split.data, split.sigma, fit)], self.settings.threads)
        baseline = base_errors[0][0]
        report = self._report(identifier, split, chosen, white, baseline, extended, limits).replace(
            certificate=certificate(fitted, extended_detail["window_sup_error"]))
        signals = signal_table(identifier, fit, log, held)
        if safe_sets is not None:
            read = {name: held.get(name, row["range"]) for name, row in (signals or {}).items() if row["read_by"]}
            roles = {"signals": read} if read else {}
            report = report.replace(safe_set_area=safe_sets(identifier, fit, baseline["ssm_distance"],
                                                            extended["ssm_distance"], grid_points, **roles))
        report = report.replace(signals=signals, rotors=rotor_lag(
            split.log, model.rotor_signal, form_evidence=self.settings.form_evidence)
            if model.rotor_signal in log.signal_names else None)
        self.report_ = report.replace(seconds=round(time.perf_counter() - start, 2))
        self.fit_, self.identifier_ = fit, identifier
        self.effects_ = tuple(e["name"] for e in report.effects)
        self.rejected_ = tuple(chosen.rejected)
        self.details_ = {"identifier": identifier, "fit": fit, "baseline": base_errors[0][1],
                         "extended": extended_detail, "training_baseline": base_errors[1], "dt": log.dt,
                         "states": tuple(model.states), "controls": tuple(model.controls), "output": model.output,
                         "signals": tuple(log.signal_names)}
        return self

    def _split(self, log: FlightLog, horizon: float, source: str) -> "Split":
        """Glitches excluded (or refused), the fit and held-out flights, the fit windows and the noise levels."""
        log = in_canonical_order(log)
        glitches, excluded = find_glitches(log)
        if glitches and self.refuse_glitches:
            refuse(glitches, source)
        log = dataclasses.replace(log, excluded=excluded)
        asked, window = self.window, fit_window(log, self.window, self.held_out, horizon)
        train, test = split_held_out(log, self.held_out, np.random.default_rng(self.seed), window)
        noise = noise_levels(train, train.excluded)
        if window < asked:
            noise = dataclasses.replace(noise, notes=noise.notes + (
                f"the log holds {sum(float(t[-1] - t[0]) for t in log.t):.1f} s of flight: fitted in {window:.2f}-s "
                f"windows instead of {asked:g}-s ones, so that the intervals rest on several windows",))
        return Split(log, train, test, TrajectoryData.of(train.windows(window)), noise.sigma, tuple(noise.notes),
                     window, min(samples(horizon, log.dt), min(len(t) for t in test.t)), glitches)

    def _select(self, identifier: Identifier, split: "Split", source: str) -> tuple:
        """Selection, with the base model's held-out and one-step errors computed while it runs. Returns (the
        ``Selection``, ((held-out errors, their details), one-step errors))."""
        data, sigma = split.data, split.sigma
        base = identifier.fit(data, sigma)
        if base.status == "diverged":
            raise ReachsafeError(f"the model {self.model.name} without any effect cannot simulate {source}: its "
                                 "simulation diverges (non-finite states) from every window's start; check the "
                                 "model's parameters and the log's units")
        intervals = (lambda f: bootstrap(identifier, data, sigma, f, self.n_boot, self.seed)) if self.n_boot else None
        def carried(fit):
            return carry_over(identifier, fit, split.train, split.window, sigma, split.horizon_samples)
        chosen, baseline, training_base = at_once(lambda call: call(), [
            lambda: select(identifier, data, sigma, base, intervals=intervals, carry_over=carried),
            lambda: prediction_errors(identifier, base, split.test, sigma, split.horizon_samples),
            lambda: one_step_errors(identifier, base, split.train)], self.settings.threads)
        return chosen, (baseline, training_base)

    def _described(self, identifier: Identifier, split: "Split", chosen, name: str) -> dict:
        """A named effect as the report has it: its form (and how the others compare: a form is resolved when
        every other is worse by ``form_evidence`` BIC units or more), coefficients, intervals and evidence; for an
        effect with a curve, the curve over the range flown and which of its coefficients trade off; for one
        whose law (its parameters without a null value) is not resolved, why (``unresolved_law``)."""
        effect, fit = self.model.catalog[name], chosen.fit
        forms = {}
        if effect.forms:
            others = chosen.forms.get(name, {})
            forms = {"form": identifier.form(fit, name), "other_forms": others, "form_resolved": all(
                f["bic_difference"] >= self.settings.form_evidence for f in others.values())}
        curve = curve_of(identifier, split.data, split.sigma, fit, name)
        shape = {}
        if curve is not None:
            pairs = correlations(identifier, split.data, split.sigma, fit).items()
            shape = {"curve": curve.to_json(self.settings.confounded_spread), "trade_off": [
                {"coefficients": [a.split(".")[1], b.split(".")[1]], "correlation": rho} for (a, b), rho in pairs
                if a.split(".")[0] == b.split(".")[0] == name and abs(rho) >= self.settings.confounded_correlation]}
        coefficients = identifier.coefficients(fit, name)
        why = unresolved_law(effect, coefficients, chosen.intervals[name], identifier.constrained)
        return {"name": name, **forms, "coefficients": coefficients, "ci95": chosen.intervals[name],
                "evidence": chosen.evidence[name], **shape,
                **({"carry_over": chosen.carried[name]} if name in chosen.carried else {}),
                **({"law_resolved": why is None, "law": why} if why is not None else {}),
                "units": dict(zip(effect.params, effect.units)), "description": effect.description}

    def _joint_curve(self, identifier: Identifier, split: "Split", fit: Fit, group: dict) -> dict:
        """The curve two confounded effects draw together, where both have one over the same input and both are
        in the fit (a thrust-gain error and a bias near hover: the data fix the line, not each coefficient), and
        whether the data determine it."""
        if not all(name in fit.active for name in group["effects"]):
            return {}
        curve = curve_of(identifier, split.data, split.sigma, fit, tuple(group["effects"]))
        return {} if curve is None else {"curve": curve.to_json(self.settings.confounded_spread)}

    def _report(self, identifier, split, chosen, white, baseline, extended, limits) -> IdentificationReport:
        model, settings, fit, log = self.model, self.settings, chosen.fit, split.log
        named = chosen.named if fit.converged else ()
        effects = sorted((self._described(identifier, split, chosen, name) for name in named),
                         key=lambda e: -e["evidence"]["bic_drop"])
        controls = central_range(np.concatenate(split.train.u), model.controls)
        white_enough = (white["lag1_autocorrelation"] <= settings.whiteness_limit
                        and white["residual_to_noise"] <= settings.residual_limit)
        unexplained = bool(chosen.rejected) or not fit.converged or not white_enough
        return IdentificationReport(
            model=model.name, base=model.describe(), output=model.output, dt=log.dt,
            flights={"fit": len(set(split.train.flights)), "held_out": len(set(split.test.flights))},
            windows={"fit": len(split.data.u), "seconds": split.window},
            state_range=central_range(split.data.x[split.data.mask], log.state_names),
            reading=dict(log.reading), noise_std=dict(zip(log.state_names, split.sigma.tolist())),
            notes=list(split.notes), glitches=split.glitches, effects=effects, whiteness=white,
            rejected=[{"name": name, **r} for name, r in chosen.rejected.items()],
            shape_only=[{"name": name, **r} for name, r in chosen.shape_only.items()],
            fits_only=[{"name": name, **r} for name, r in chosen.fits_only.items()],
            unresolved=[{"name": name, **r} for name, r in chosen.unresolved.items()],
            confounded=[{**group, "ci95": {name: chosen.intervals[name] for name in group["selected"]},
                         "control_range": controls, **self._joint_curve(identifier, split, fit, group)}
                        for group in chosen.confounded],
            not_converged=[] if fit.converged else [{"effects": list(fit.active), "status": fit.status}],
            diverged=list(chosen.diverged), detection_limits=limits,
            unexplained=unexplained,
            baseline=baseline, extended=extended, gain=gain(baseline, extended, log.state_names),
            fits_tried=chosen.tried, bic_threshold=settings.bic_threshold, min_reduction=settings.min_reduction,
            settings=dataclasses.asdict(settings),
            leads=leads(identifier, fit, split.train, split.sigma) if unexplained else None)


@dataclasses.dataclass(frozen=True)
class Split:
    """A log made ready for selection (``EffectSelector._split``): the log with its glitch rows excluded, its fit
    (``train``) and held-out (``test``) flights, the fit windows as ``data``, the noise levels ``sigma`` and their
    ``notes``, the window length, the held-out horizon in samples and the glitches."""

    log: FlightLog
    train: FlightLog
    test: FlightLog
    data: TrajectoryData
    sigma: np.ndarray
    notes: tuple
    window: float
    horizon_samples: int
    glitches: list


def signal_values(log: FlightLog, values: dict | None) -> dict:
    """``values`` (signal name -> a value to hold it at in the safe sets) checked against ``log``'s signals."""
    values = dict(values or {})
    unknown = sorted(set(values) - set(log.signal_names))
    if unknown:
        raise ReachsafeError(f"a value is given for signal(s) {unknown}, which the log does not name (its signals: "
                             f"{list(log.signal_names) or 'none'})")
    return {name: check_finite(f"the value of signal {name!r}", value) for name, value in values.items()}


def signal_table(identifier: Identifier, fit: Fit, log: FlightLog, held: dict) -> dict | None:
    """The report's ``signals``: per named signal its reference, the range logged, the named effects that read
    it, and how the safe sets take it (``to_dynamics``: a disturbance over the range logged, or held at the
    value given)."""
    if not log.signal_names:
        return None
    logged = np.concatenate(log.signals)
    table = {}
    for j, (name, reference) in enumerate(zip(log.signal_names, log.signal_references)):
        lo, hi = float(np.min(logged[:, j])), float(np.max(logged[:, j]))
        read_by = [e for e in fit.active if name in identifier.effects[identifier.index(e)].signals]
        table[name] = {"reference": reference, "range": [lo, hi], "read_by": read_by,
                       "in_safe_sets": {"value": held[name], "source": "given"} if name in held else
                       {"range": [lo, hi], "source": "logged range"}}
    return table


def central_range(samples, names) -> dict:
    """Per column of ``samples`` (k, len(names)), its 1st and 99th percentiles."""
    return {name: [float(np.percentile(samples[:, j], 1)), float(np.percentile(samples[:, j], 99))]
            for j, name in enumerate(names)}


def unresolved_law(effect: Effect, coefficients: dict, intervals: dict, constrained: bool = True) -> str | None:
    """Why the law of a named effect is not resolved, or None: a parameter without a null value (a shape, such as
    a ground effect's length scale and exponent, where the effect's size has one) whose 95 % interval reaches
    past its physical range, or that sits at a bound of its search range. The effect's size is then the finding
    and its law is not."""
    if effect.null is None or all(null is None for null in effect.null):
        return None
    reasons = []
    bounds = effect.fit_bounds(constrained)
    for j, (p, null) in enumerate(zip(effect.params, effect.null)):
        if null is not None or p not in coefficients:
            continue
        value, (lo, hi) = coefficients[p], intervals[p]
        physical = effect.physical[j] if effect.physical is not None else (-np.inf, np.inf)
        near = 1e-3 * (bounds[j][1] - bounds[j][0])
        if lo < physical[0] or hi > physical[1]:
            limit = physical[0] if lo < physical[0] else physical[1]
            reasons.append(f"{p} = {value:.4g}, its 95 % interval [{lo:.4g}, {hi:.4g}] reaches past {limit:g}")
        elif value - bounds[j][0] <= near or bounds[j][1] - value <= near:
            reasons.append(f"{p} = {value:.4g} sits at a bound of its range [{bounds[j][0]:g}, {bounds[j][1]:g}]")
    return "; ".join(reasons) or None


def gain(baseline: dict, extended: dict, states) -> dict:
    """The relative reduction of each held-out error from the base to the extended model."""
    def reduction(before, after):
        return 1.0 - after / before if before > 0 else 0.0
    return {"one_step_rmse": {s: reduction(baseline["one_step_rmse"][s], extended["one_step_rmse"][s])
                              for s in states},
            **{key: reduction(baseline[key], extended[key])
               for key in ("multi_step_sup_error", "multi_step_rmse", "ssm_distance")}}


def identify_log(log: FlightLog, model: GreyBoxModel, *, candidates=None, held_out: float = 0.25, n_boot: int = 0,
                 seed: int = 0, safe_sets: Callable | None = None, grid_points: int = 81,
                 refuse_glitches: bool = False, source: str = "the log", window: float = FIT_WINDOW,
                 horizon: float | None = None, optimiser=None, signals_at: dict | None = None,
                 **settings) -> tuple[IdentificationReport, dict]:
    """``EffectSelector(model, ...).fit(log, ...)`` as ``(report_, details_)``: the function form every case
    and the command line use (the arguments are those of ``EffectSelector`` and its ``fit``)."""
    selector = EffectSelector(model, candidates, held_out=held_out, window=window, horizon=horizon, n_boot=n_boot,
                              seed=seed, refuse_glitches=refuse_glitches, optimiser=optimiser, **settings)
    selector.fit(log, safe_sets=safe_sets, grid_points=grid_points, source=source, signals_at=signals_at)
    return selector.report_, selector.details_
