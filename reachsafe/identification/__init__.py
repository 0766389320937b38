"""From measured data to a better model, for any grey-box model: what the model gets wrong, which named effect
causes it, the extended model, and the gain.

Modules: ``logs`` (reading and validating logs), ``greybox`` (models and their effect catalogs),
``identify`` (output-error fits), ``lsq`` (the least-squares solver), ``selection`` (BIC selection,
bootstrap), ``evaluation`` (held-out prediction, whiteness), ``dynamics`` (the extended model as level-set
dynamics, ``to_dynamics``). A case package registers its models with
``register_model`` so that ``reachsafe identify --model NAME`` finds them.

Remaining structure is reported as ``unexplained`` when the lag-1 autocorrelation of the normalised output
residuals exceeds ``whiteness_limit`` (white measurement noise gives about 0; a smooth unmodelled drift gives
nearly 1), when their power exceeds ``residual_limit`` times the noise power, when either cannot be
computed, or when an effect the evidence asked for was rejected as physically implausible (``rejected``: its
fitted coefficients are outside the range its physics allows or at a bound of the search). Glitch rows
(``quality``) are excluded from fits and evaluation and listed in the report.
"""

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from reachsafe.errors import ReachsafeError, check_finite
from reachsafe.identification.evaluation import (PREFIX, WINDOW, one_step_errors, prediction_errors, samples,
                                                 whiteness)
from reachsafe.identification.greybox import Effect, EffectValues, GreyBoxModel
from reachsafe.identification.identify import Fit, Identifier, SelectionSettings, TrajectoryData, at_once
from reachsafe.identification.logs import FlightLog, from_columns, read_log, read_logs
from reachsafe.identification.quality import find_glitches, noise_levels, refuse
from reachsafe.registry import Registry
from reachsafe.runtime import make_room_for_programs
from reachsafe.identification.selection import bootstrap, detection_limits, select


__all__ = ["PREFIX", "WINDOW", "Effect", "EffectSelector", "EffectValues", "Fit", "FlightLog", "GreyBoxModel",
           "Identifier", "ModelEntry", "MODELS", "SelectionSettings", "TrajectoryData", "from_columns",
           "identify_log", "noise_levels", "read_log", "read_logs", "register_model", "summary"]


@dataclasses.dataclass(frozen=True)
class ModelEntry:
    """A grey-box model offered to ``reachsafe identify``.

    Attributes:
        name: ``--model NAME``.
        make: ``fn(**params) -> GreyBoxModel`` (``--param NAME=VALUE`` gives the params).
        safe_sets: optional ``fn(identifier, fit, d_base, d_extended, points) -> dict``: E_spec(d) areas of the
            base and the extended model for the case's spec.
        figure: ``fn(report, details) -> Figure``.
    """

    name: str
    make: Callable
    safe_sets: Callable | None = None
    figure: Callable | None = None


MODELS = Registry("grey-box model")
register_model = MODELS.register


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
    **settings
        Any field of ``SelectionSettings`` (``bic_threshold``, ``min_reduction``, ``form_evidence``,
        ``screened``, ``threads``, ``whiteness_limit``, ...), overriding its default.

    Attributes
    ----------
    report_ : Report
        The JSON-ready report (``fit`` documents its keys).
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
    >>> from reachsafe.cases.quadrotor import VerticalFlight, synthesize_flights
    >>> log = synthesize_flights(n_flights=12, seed=3, lag_tau=0.05)
    >>> selector = EffectSelector(VerticalFlight(k=12.0), bic_threshold=10.0).fit(log)  # doctest: +SKIP
    >>> selector.effects_  # doctest: +SKIP
    ('actuator_lag',)
    """

    def __init__(self, model: GreyBoxModel, candidates=None, *, held_out: float = 0.25, window: float = FIT_WINDOW,
                 horizon: float | None = None, n_boot: int = 0, seed: int = 0, refuse_glitches: bool = False,
                 **settings):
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
        self.settings = SelectionSettings(**settings)
        Identifier(model, candidates)  # an unknown candidate is refused here, before any log is read

    def get_params(self) -> dict:
        """The constructor's arguments (the settings as their own keys)."""
        return {"model": self.model, "candidates": self.candidates, "held_out": self.held_out,
                "window": self.window, "horizon": self.horizon, "n_boot": self.n_boot, "seed": self.seed,
                "refuse_glitches": self.refuse_glitches, **dataclasses.asdict(self.settings)}

    def __repr__(self) -> str:
        changed = {k: v for k, v in self.get_params().items()
                   if k != "model" and v != EffectSelector(self.model).get_params()[k]}
        return f"EffectSelector({self.model.name}{''.join(f', {k}={v!r}' for k, v in changed.items())})"

    def fit(self, log: FlightLog, *, safe_sets: Callable | None = None, grid_points: int = 81,
            source: str = "the log") -> "EffectSelector":
        """Fit and select on the log's fit flights, test on the held-out ones; returns ``self``.

        The JSON-ready ``report_`` has ``effects`` (most important first: name, form where the effect has several,
        coefficients, ci95, evidence = BIC rise when the effect is removed), ``unexplained``, ``rejected`` and
        ``shape_only`` candidates, ``state_range`` (per measured state the 1st and 99th percentiles of the fit
        windows' samples: where the fit rests on data), ``detection_limits`` (per candidate not named: the
        smallest size these data would name, ``selection.detection_limits``), ``baseline`` and ``extended``
        held-out errors and their relative ``gain``, the ``settings``; with ``safe_sets`` (a
        ``ModelEntry.safe_sets``), the E_spec(d) areas of both models, each with d its held-out SSM distance
        (``safe_set_area``, ``grid_points`` nodes per axis). Glitch rows are excluded and listed under
        ``glitches``. ``source`` names the log in errors.

        Fits are made on the fit flights cut into windows, each with its own initial state (hidden states
        included); held-out errors are measured on rollouts of ``horizon`` seconds at whatever rate the log has.

        Raises
        ------
        ReachsafeError
            The log's states are not the model's, glitch rows with ``refuse_glitches``, a log too short to
            split, a base model that cannot simulate the log, ``grid_points`` below 11.
        """
        model, settings = self.model, self.settings
        horizon = model.horizon if self.horizon is None else self.horizon
        if safe_sets and (isinstance(grid_points, bool) or not isinstance(grid_points, int) or grid_points < 11):
            raise ReachsafeError(f"grid points per axis must be an integer >= 11, got {grid_points!r}")
        if tuple(log.state_names) != tuple(model.states):
            raise ReachsafeError(f"the log has states {list(log.state_names)}, the model {model.name} needs "
                                 f"{list(model.states)}")
        start = time.perf_counter()
        make_room_for_programs()  # a process identifying many logs of other shapes keeps every program
        glitches, excluded = find_glitches(log)
        if glitches and self.refuse_glitches:
            refuse(glitches, source)
        log = dataclasses.replace(log, excluded=excluded)
        rng = np.random.default_rng(self.seed)
        asked, window = self.window, fit_window(log, self.window, self.held_out, horizon)
        train, test = split_held_out(log, self.held_out, rng, window)
        noise = noise_levels(train, train.excluded)
        if window < asked:
            noise = dataclasses.replace(noise, notes=noise.notes + (
                f"the log holds {sum(float(t[-1] - t[0]) for t in log.t):.1f} s of flight: fitted in {window:.2f}-s "
                f"windows instead of {asked:g}-s ones, so that the intervals rest on several windows",))
        data, sigma = TrajectoryData.of(train.windows(window)), noise.sigma
        horizon_samples = min(samples(horizon, log.dt), min(len(t) for t in test.t))
        identifier = Identifier(model, self.candidates, settings=settings)
        base = identifier.fit(data, sigma)
        if base.status == "diverged":
            raise ReachsafeError(f"the model {model.name} without any effect cannot simulate {source}: its "
                                 "simulation diverges (non-finite states) from every window's start; check the "
                                 "model's parameters and the log's units")
        intervals = (lambda f: bootstrap(identifier, data, sigma, f, self.n_boot, self.seed)) if self.n_boot else None
        chosen, (baseline, base_detail), training_base = at_once(lambda call: call(), [  # the base model's errors
            lambda: select(identifier, data, sigma, base, intervals=intervals),  # while selection runs
            lambda: prediction_errors(identifier, base, test, sigma, horizon_samples),
            lambda: one_step_errors(identifier, base, train)], settings.threads)
        fit, evidence = chosen.fit, chosen.evidence
        named = chosen.named if fit.converged else ()
        catalog = model.catalog

        def forms(name):
            """The fitted form, and how the others compare (a form is resolved when every other is worse by
            ``form_evidence`` BIC units or more: within that, the data cannot tell the forms apart)."""
            if not catalog[name].forms:
                return {}
            others = chosen.forms.get(name, {})
            return {"form": identifier.form(fit, name), "other_forms": others,
                    "form_resolved": all(f["bic_difference"] >= settings.form_evidence for f in others.values())}

        def described(name):
            return {"name": name, **forms(name),
                    "coefficients": identifier.coefficients(fit, name), "ci95": chosen.intervals[name],
                    "evidence": evidence[name], "units": dict(zip(catalog[name].params, catalog[name].units)),
                    "description": catalog[name].description}
        effects = sorted((described(name) for name in named), key=lambda e: -e["evidence"]["bic_drop"])
        def central_range(samples, names):
            """Per column of ``samples`` (k, len(names)), its 1st and 99th percentiles."""
            return {name: [float(np.percentile(samples[:, j], 1)), float(np.percentile(samples[:, j], 99))]
                    for j, name in enumerate(names)}
        controls = central_range(np.concatenate(train.u), model.controls)
        state_range = central_range(data.x[data.mask], log.state_names)  # where the fit rests on data
        confounded = [{**group, "ci95": {name: chosen.intervals[name] for name in group["selected"]},
                       "control_range": controls} for group in chosen.confounded]
        white, (extended, extended_detail), limits = at_once(lambda call: call(), [
            lambda: whiteness(identifier, fit, data, sigma),
            lambda: prediction_errors(identifier, fit, test, sigma, horizon_samples),
            lambda: detection_limits(identifier, data, sigma, fit)], settings.threads)

        def reduction(before, after):
            return 1.0 - after / before if before > 0 else 0.0

        white_enough = (white["lag1_autocorrelation"] <= settings.whiteness_limit
                        and white["residual_to_noise"] <= settings.residual_limit)
        report = Report({
            "model": model.name, **model.describe(), "output": model.output, "dt": log.dt,
            "flights": {"fit": len(set(train.flights)), "held_out": len(set(test.flights))},
            "windows": {"fit": len(data.u), "seconds": window}, "state_range": state_range,
            "reading": dict(log.reading),
            "noise_std": dict(zip(log.state_names, sigma.tolist())), "notes": list(noise.notes),
            "glitches": glitches, "effects": effects, "whiteness": white,
            "rejected": [{"name": name, **r} for name, r in chosen.rejected.items()],
            "shape_only": [{"name": name, **r} for name, r in chosen.shape_only.items()],
            "unresolved": [{"name": name, **r} for name, r in chosen.unresolved.items()],
            "confounded": confounded,
            "not_converged": [] if fit.converged else [{"effects": list(fit.active), "status": fit.status}],
            "diverged": list(chosen.diverged),
            "detection_limits": limits,
            "unexplained": bool(chosen.rejected) or not fit.converged or not white_enough,
            "baseline": baseline, "extended": extended,
            "gain": {"one_step_rmse": {s: reduction(baseline["one_step_rmse"][s], extended["one_step_rmse"][s])
                                       for s in log.state_names},
                     "multi_step_sup_error": reduction(baseline["multi_step_sup_error"],
                                                       extended["multi_step_sup_error"]),
                     "multi_step_rmse": reduction(baseline["multi_step_rmse"], extended["multi_step_rmse"]),
                     "ssm_distance": reduction(baseline["ssm_distance"], extended["ssm_distance"])},
            "fits_tried": chosen.tried, "bic_threshold": settings.bic_threshold,
            "min_reduction": settings.min_reduction, "settings": dataclasses.asdict(settings),
        })
        if safe_sets is not None:
            report["safe_set_area"] = safe_sets(identifier, fit, baseline["ssm_distance"], extended["ssm_distance"],
                                                grid_points)
        report["seconds"] = round(time.perf_counter() - start, 2)
        self.report_, self.fit_, self.identifier_ = report, fit, identifier
        self.effects_ = tuple(e["name"] for e in effects)
        self.rejected_ = tuple(chosen.rejected)
        self.details_ = {"identifier": identifier, "fit": fit, "baseline": base_detail, "extended": extended_detail,
                         "training_baseline": training_base, "dt": log.dt,
                         "states": tuple(model.states), "controls": tuple(model.controls), "output": model.output}
        return self


def identify_log(log: FlightLog, model: GreyBoxModel, *, held_out: float = 0.25, n_boot: int = 0,
                 seed: int = 0, safe_sets: Callable | None = None, grid_points: int = 81,
                 refuse_glitches: bool = False, source: str = "the log", window: float = FIT_WINDOW,
                 horizon: float | None = None, **settings) -> tuple[dict, dict]:
    """``EffectSelector(model, ...).fit(log, ...)`` as ``(report_, details_)``: the function form every case
    and the command line use (the arguments are those of ``EffectSelector`` and its ``fit``)."""
    selector = EffectSelector(model, held_out=held_out, window=window, horizon=horizon, n_boot=n_boot, seed=seed,
                              refuse_glitches=refuse_glitches, **settings)
    selector.fit(log, safe_sets=safe_sets, grid_points=grid_points, source=source)
    return selector.report_, selector.details_


class Report(dict):
    """The JSON-ready identification report (a dict), shown as its summary sentence in a terminal and as a table
    of the named effects in Jupyter."""

    def __repr__(self) -> str:
        return summary(self)

    def _repr_html_(self) -> str:
        from reachsafe.html import captioned_table
        effects = {e["name"] + (f" [{e['form']}]" if "form" in e else ""): ", ".join(
            f"{p} = {v:.4g} [{e['ci95'][p][0]:.4g}, {e['ci95'][p][1]:.4g}]" for p, v in e["coefficients"].items())
            for e in self["effects"]}
        gain = self["gain"]
        return captioned_table(f"identify {self['model']}: {summary(self)}", {
            **(effects or {"named effects": "none"}), "held-out multi-step RMSE gain": f"{gain['multi_step_rmse']:.1%}",
            "held-out SSM distance gain": f"{gain['ssm_distance']:.1%}", "unexplained": self["unexplained"]})


def summary(report: dict) -> str:
    """One human sentence: what is wrong, the cause, the gain."""
    tie = report.get("settings", {}).get("form_evidence", SelectionSettings.form_evidence)
    if not report["effects"]:
        cause = "no catalog effect needed"
    else:
        parts = []
        for e in report["effects"]:
            coefficients = ", ".join(f"{p} = {v:.4g} [{e['ci95'][p][0]:.4g}, {e['ci95'][p][1]:.4g}] {e['units'][p]}"
                                     for p, v in e["coefficients"].items())
            form = f" [{e['form']}]" if "form" in e else ""
            if not e.get("form_resolved", True):
                ties = "; ".join(
                    f"the data fit {f} {v['bic_difference']:+.1f} BIC units about as well"
                    if v["bic_difference"] > -tie else
                    f"{f} fits {-v['bic_difference']:.0f} BIC units better, but the data do not resolve its "
                    "extra parameter (correlated 0.99 or more with another, or less than 2 % of the residuals)"
                    for f, v in e["other_forms"].items() if v["bic_difference"] < tie)
                form = f" [{e['form']}; form not resolved: {ties}]"
            parts.append(f"{e['name']}{form} ({coefficients})")
        cause = "cause: " + "; ".join(parts)
    g, states = report["gain"], list(report["noise_std"])
    window = report["baseline"]["window_s"]
    text = (f"{cause}; held-out {window:.3g}-s prediction RMSE of {states[report['output']]} "
            f"{report['baseline']['multi_step_rmse']:.4g} -> {report['extended']['multi_step_rmse']:.4g} "
            f"({-100 * g['multi_step_rmse']:+.0f} %), one-step {states[-1]} RMSE "
            f"{-100 * g['one_step_rmse'][states[-1]]:+.1f} %")
    for r in report["shape_only"]:
        text += f"; not named: {r['name']} (only absorbs the shape mismatch of {', '.join(r['shapes'])})"
    for group in report.get("confounded", []):
        a, b = group["effects"]
        span = ", ".join(f"{c} {lo:.3g} to {hi:.3g}" for c, (lo, hi) in group["control_range"].items())
        text += (f"; {a} and {b} are confounded, neither named ({group['reason']}; the extended model keeps "
                 f"{' and '.join(group['selected'])}; to separate them: {group['separate_by'] or 'other excitation'};"
                 f" the controls here span {span})")
    for r in report.get("not_converged", []):
        text += (f"; not named: the fit of {', '.join(r['effects'])} did not converge ({r['status']}), so no effect "
                 "is named from it")
    for name in report.get("diverged", []):
        text += f"; not named: {name} (every start of its fit diverged: the data could not test it)"
    for r in report.get("unresolved", []):
        text += f"; not resolved: {r['name']} ({r['reason']})"
    for r in report["rejected"]:
        text += f"; not named: {r['reason']} (the data have structure its form does not)"
    if report["unexplained"]:
        text += "; residual structure remains that no catalog effect explains (unexplained)"
    limits = report.get("detection_limits", {})
    if not report["effects"] and limits:
        text += "; the smallest sizes these data would name: " + ", ".join(
            f"{name} {v['param']} {v['smallest']:.3g} {v['unit']}" for name, v in limits.items())
    reading = report.get("reading") or {}
    if reading.get("outside_condition") or reading.get("gaps") or reading.get("short_segments"):
        text += (f"; read {reading['rows']} rows of {reading['flights']} flight(s): {reading['outside_condition']} "
                 f"outside the row condition, {reading['gaps']} gap(s) splitting flights, "
                 f"{reading['short_rows']} rows in {reading['short_segments']} segment(s) too short to use")
    if reading.get("jitter", 0.0) >= 5e-4:  # below 0.05 % it is the rounding of the logged times
        text += (f"; clock jitter up to {100 * reading['jitter']:.1f} % of the step (each sample simulated with its "
                 "own step)")
    if report["glitches"]:
        text += f"; {len(report['glitches'])} glitch row(s) excluded (listed in the report)"
    for note in report["notes"]:
        text += f"; {note}"
    if "safe_set_area" in report:
        s = report["safe_set_area"]
        text += (f"; safe-set area E_spec(d) {s['base']['E_spec_d']:.3f} (d = {s['base']['d']:.3f}) -> "
                 f"{s['extended']['E_spec_d']:.3f} (d = {s['extended']['d']:.3f})")
    return text
