"""The identification report: one typed schema for ``report.json``, the printed sentence (``summary``),
``report.html`` and Jupyter.

``IdentificationReport.to_json()`` is what ``report.json`` holds and ``from_json`` reads it back.
"""

import dataclasses
from collections.abc import Mapping

from reachsafe.errors import ReachsafeError


@dataclasses.dataclass(frozen=True)
class IdentificationReport:
    """What ``reachsafe identify`` found in a log.

    Attributes
    ----------
    model : str
        The grey-box model's name; ``base`` its parameters (``GreyBoxModel.describe``, at the top level of the
        JSON).
    output, dt
        The index of the spec's output among the states; the log's median step [s].
    flights, windows
        Fit and held-out flights; fit windows and their length [s] (multiple shooting).
    state_range
        Per measured state, the 1st and 99th percentiles of the fit windows' samples: where the fit rests on data.
    reading
        How the log was read: rows, rows used, rows outside the row condition, gaps, segments, rate, jitter.
    noise_std, notes, glitches
        The noise level of each state, notes on it (quantisation floors, short logs), the glitch rows excluded.
    effects
        The named effects, most important first: name, form (where the effect has several), other_forms,
        form_resolved, coefficients, ci95, evidence (BIC rise and residual rise when removed), units, description;
        for an effect with a curve (``Effect.curve``) the ``curve`` over the range flown (points, values, 95 %
        band) and the coefficients that ``trade_off``; where the law is not resolved, ``law_resolved`` false and
        the ``law``'s reason.
    whiteness
        The normalised residuals' lag-1 autocorrelation and their power against the noise power.
    rejected, shape_only, unresolved, confounded, not_converged, diverged
        The candidates not named, and why (``reachsafe.identification.selection``).
    fits_only
        Effects the fitted flights asked for that make flights the fit did not use worse (groups of whole fit
        flights left out in turn: the pooled held-out RMSE with and without each, ``evaluation.carry_over``): not
        a property of the vehicle, not named and not in the extended model. A named effect has the same check
        under ``carry_over``.
    detection_limits
        Per candidate not named: the smallest size of it these data would name.
    unexplained
        Structure remains that no catalog effect explains.
    baseline, extended, gain
        Held-out errors of the base and the extended model, and their relative reduction.
    fits_tried, bic_threshold, min_reduction, settings
        Fits made; the thresholds; every ``SelectionSettings`` field.
    certificate
        The extended model's data-driven d from the fitted flights checked on the held-out ones: the fraction of
        held-out windows whose sup error exceeds it, its 95 % Clopper-Pearson interval and the verdict at the
        rate eps (``reachsafe.identification.evaluation.certificate``).
    safe_set_area
        E_spec(d) of both models at their held-out SSM distance d, where the model's entry solves them.
    signals
        Where the log names signals for effects to read (``FlightLog.signal_names``): per signal its reference
        (median), the range logged, the named effects that read it and how the extended model's safe sets take
        it (a disturbance over the range logged, or fixed at a value given).
    rotors
        Where the log names the model's rotor-speed signal (``GreyBoxModel.rotor_signal``): the lag from the
        command to the logged rotor speed, fitted to it directly (``reachsafe.identification.rotors.rotor_lag``:
        form, tau, the settled speed's scale, intervals, RMSE with and without the lag), which the sentence sets
        beside the ``actuator_lag`` the fit of the states names.
    leads
        Where ``unexplained``: the logged signals (in a log without other columns, functions of the model's own
        states and time) the remaining residual follows most (``reachsafe.identification.evaluation.leads``).
    seconds
        Wall time of the identification.

    Examples
    --------
    >>> import dataclasses
    >>> from reachsafe.identification.report import IdentificationReport
    >>> required = [f.name for f in dataclasses.fields(IdentificationReport)[2:] if f.default is dataclasses.MISSING]
    >>> data = {**{name: {} for name in required}, "model": "quadrotor-vertical", "k": 12.0, "effects": []}
    >>> report = IdentificationReport.from_json(data)
    >>> report.model, report.base, report.to_json() == data
    ('quadrotor-vertical', {'k': 12.0}, True)
    """

    model: str
    base: dict
    output: int
    dt: float
    flights: dict
    windows: dict
    state_range: dict
    reading: dict
    noise_std: dict
    notes: list
    glitches: list
    effects: list
    whiteness: dict
    rejected: list
    shape_only: list
    unresolved: list
    confounded: list
    not_converged: list
    diverged: list
    detection_limits: dict
    unexplained: bool
    baseline: dict
    extended: dict
    gain: dict
    fits_tried: int
    bic_threshold: float
    min_reduction: float
    settings: dict
    fits_only: list | None = None
    certificate: dict | None = None
    safe_set_area: dict | None = None
    signals: dict | None = None
    rotors: dict | None = None
    leads: list | None = None
    seconds: float | None = None

    def to_json(self) -> dict:
        """The JSON of ``report.json``: the fields in order, ``base`` spread after ``model``, the optional ones
        where set."""
        data = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out = {"model": data.pop("model"), **data.pop("base")}
        out.update({k: v for k, v in data.items() if v is not None or k not in (*_OPTIONAL, "leads")})
        return out

    @classmethod
    def from_json(cls, data: Mapping) -> "IdentificationReport":
        """The report of ``report.json``'s content (extra keys, such as the run's ``provenance``, are left out;
        keys that are no field are the base model's parameters)."""
        if isinstance(data, cls):
            return data
        names = {f.name for f in dataclasses.fields(cls)} - {"base"}
        required = {f.name for f in dataclasses.fields(cls) if f.default is dataclasses.MISSING} - {"base"}
        missing = sorted(required - set(data))
        if missing:
            raise ReachsafeError(f"an identification report needs {missing}; this one has {sorted(data)[:8]}...")
        base = {k: v for k, v in data.items() if k not in names and k not in ("provenance",)}
        return cls(base=base, **{k: v for k, v in data.items() if k in names})

    def replace(self, **changes) -> "IdentificationReport":
        return dataclasses.replace(self, **changes)

    def __repr__(self) -> str:
        return summary(self)

    def _repr_html_(self) -> str:
        from reachsafe.html import captioned_table
        effects = {e["name"] + (f" [{e['form']}]" if "form" in e else ""): ", ".join(
            f"{p} = {v:.4g} [{e['ci95'][p][0]:.4g}, {e['ci95'][p][1]:.4g}]" for p, v in e["coefficients"].items())
            for e in self.effects}
        return captioned_table(f"identify {self.model}: {summary(self)}", {
            **(effects or {"named effects": "none"}),
            "held-out multi-step RMSE gain": f"{self.gain['multi_step_rmse']:.1%}",
            "held-out SSM distance gain": f"{self.gain['ssm_distance']:.1%}", "unexplained": self.unexplained})


_OPTIONAL = ("fits_only", "certificate", "safe_set_area", "signals", "rotors", "seconds")


def summary(report) -> str:
    """One human sentence: what is wrong, the cause, the gain (``report``: an ``IdentificationReport`` or its
    JSON)."""
    report = IdentificationReport.from_json(report)
    parts = [_cause(report), _gain(report), *_not_named(report), *_rotors(report), *_reading(report),
             *_notes(report)]
    return "; ".join(parts)


def _cause(report: IdentificationReport) -> str:
    if not report.effects:
        return "no catalog effect needed"
    return "cause: " + "; ".join(_effect(report, e) for e in report.effects)


def _effect(report: IdentificationReport, e: dict) -> str:
    """A named effect with its coefficients, its form and whether the data resolve the form; for an effect whose
    coefficients trade off, its curve over the range flown; for one whose law is not resolved, why."""
    settings = report.settings
    tie = settings["form_evidence"]
    coefficients = ", ".join(f"{p} = {v:.4g} [{e['ci95'][p][0]:.4g}, {e['ci95'][p][1]:.4g}] {e['units'][p]}"
                             for p, v in e["coefficients"].items())
    form = f" [{e['form']}]" if "form" in e else ""
    if not e.get("form_resolved", True):
        ties = "; ".join(
            f"the data fit {f} {v['bic_difference']:+.1f} BIC units about as well" if v["bic_difference"] > -tie else
            f"{f} fits {-v['bic_difference']:.0f} BIC units better, but " + _unresolved_form(v, settings,
                                                                                          e["coefficients"])
            for f, v in e["other_forms"].items() if v["bic_difference"] < tie)
        form = f" [{e['form']}; form not resolved: {ties}]"
    if e.get("trade_off"):
        c = e["curve"]
        traded = ", ".join(" and ".join(t["coefficients"]) + f" {t['correlation']:+.3f}" for t in e["trade_off"])
        coefficients += (f"; the coefficients trade off ({traded}): the finding is the curve, {c['label']} over "
                         f"{c['input']} " + ", ".join(f"{v:.4g} [{lo:.4g}, {hi:.4g}] at {x:.3g}" for x, v, (lo, hi)
                                                      in zip(c["x"], c["value"], c["band"])))
        if not c["determined"]:
            coefficients += (f" (its band, up to +-{c['widest_band']:.2g}, is wider than "
                             f"{settings['confounded_spread']:g} of the most it adds to the model's, "
                             f"{c['largest_added']:.2g}: the curve is known only to its band)")
    if e.get("law"):
        coefficients += f"; its size is resolved, its law is not ({e['law']})"
    return f"{e['name']}{form} ({coefficients})"


def _gain(report: IdentificationReport) -> str:
    g, states = report.gain, list(report.noise_std)
    worse = (" (the extended model predicts the held-out flights worse than the base model: what it adds fits "
             "the fitted flights, not these)" if g["multi_step_rmse"] < 0 else "")
    return (f"held-out {report.baseline['window_s']:.3g}-s prediction RMSE of {states[report.output]} "
            f"{report.baseline['multi_step_rmse']:.4g} -> {report.extended['multi_step_rmse']:.4g} "
            f"({-100 * g['multi_step_rmse']:+.0f} %){worse}, one-step {states[-1]} RMSE "
            f"{-100 * g['one_step_rmse'][states[-1]]:+.1f} %")


def _not_named(report: IdentificationReport) -> list:
    """What was not named, and why."""
    parts = [f"not named: {r['name']} (only absorbs the shape mismatch of {', '.join(r['shapes'])})"
             for r in report.shape_only]
    for group in report.confounded:
        a, b = group["effects"]
        span = ", ".join(f"{c} {lo:.3g} to {hi:.3g}" for c, (lo, hi) in group["control_range"].items())
        separate = group["separate_by"] or "other excitation"
        parts.append(f"{a} and {b} are confounded, neither named ({group['reason']}; the extended model keeps "
                     f"{' and '.join(group['selected'])}; to separate them: {separate}; the controls here span {span})"
                     + (_joint(group) if "curve" in group else ""))
    parts += [f"not named: the fit of {', '.join(r['effects'])} did not converge ({r['status']}), so no effect is "
              "named from it" for r in report.not_converged]
    parts += [f"not named: {name} (every start of its fit diverged: the data could not test it)"
              for name in report.diverged]
    parts += [f"not resolved: {r['name']} ({r['reason']})" for r in report.unresolved]
    parts += [f"fits these flights only: {r['name']} (with each of {r['folds']} groups of the fit flights, or of "
              f"their windows where a log has fewer than 4 flights, left out in turn, those left out are predicted "
              f"{r['without']:.4g} without it against {r['with']:.4g} with it: it does not carry over to data the "
              "fit did not use, so it is not named)"
              for r in report.fits_only or ()]
    parts += [f"not named: {r['reason']} (the data have structure its form does not)" for r in report.rejected]
    if report.unexplained:
        parts.append("residual structure remains that no catalog effect explains (unexplained)" + (
            "; it follows most (partial correlation with a state's residual, a lead, not a cause): " + ", ".join(
                f"{lead['signal']} ({lead['state']}, {lead['partial_correlation']:+.2f})" for lead in report.leads)
            if report.leads else ""))
    if not report.effects and report.detection_limits:
        parts.append("the smallest sizes these data would name: " + ", ".join(
            f"{name} {v['param']} {v['smallest']:.3g} {v['unit']}" for name, v in report.detection_limits.items()))
    return parts


def _rotors(report: IdentificationReport) -> list:
    """What the logged rotor speeds say about the lag, beside the lag the fit of the states names (or not)."""
    r = report.rotors
    if not r:
        return []
    ms = {name: f"{1e3 * r[name]:.1f} ms [{1e3 * r['ci95'][name][0]:.1f}, {1e3 * r['ci95'][name][1]:.1f}]"
          for name in ("tau", "tau_down") if name in r}
    form = {"command": "on the thrust command", "rotor_speed": "on rotor speed",
            "asymmetric": "on the thrust command, spinning down with its own time constant"}[r["form"]]
    text = (f"the logged rotor speeds ({r['signal']}) follow the command through a lag {form}"
            + ("" if r["form_resolved"] else " (form not resolved)") + f", tau = {ms['tau']}"
            + (f", tau_down = {ms['tau_down']}" if "tau_down" in ms else "")
            + f", settling at {r['scale']:.3f} [{r['ci95']['scale'][0]:.3f}, {r['ci95']['scale'][1]:.3f}] sqrt(u) "
            f"of full speed (RMSE {r['rmse']:.3g} of full speed, {r['instant_rmse']:.3g} without a lag)")
    named = [e for e in report.effects if e["name"] == "actuator_lag"]
    if named:
        e = named[0]
        lo, hi = e["ci95"]["tau"]
        overlap = lo <= r["ci95"]["tau"][1] and r["ci95"]["tau"][0] <= hi
        text += (f"; the fit of the states names actuator_lag [{e.get('form', 'command')}] with tau = "
                 f"{1e3 * e['coefficients']['tau']:.1f} ms [{1e3 * lo:.1f}, {1e3 * hi:.1f}]: "
                 + ("the two agree" if overlap else "the two intervals do not overlap, so the lag the states show "
                                                    "is not the rotors' alone"))
    else:
        text += "; the fit of the states names no lag"
    return [text]


def _unresolved_form(other: dict, settings: dict, named: dict) -> str:
    """Why a form that fits better is not chosen (``named``: the coefficients of the form that was)."""
    if set(other["coefficients"]) <= set(named):
        return ("it has no parameter the named form lacks, and the search's form revisits ended before taking it: "
                "the named form is not established")
    c = other.get("curve")
    if c is not None and not c["determined"]:
        return (f"its curve over {c['input']} {c['range'][0]:.3g} to {c['range'][1]:.3g} is not determined (its 95 % "
                f"band, up to +-{c['widest_band']:.2g}, is wider than {settings['confounded_spread']:g} of the most it "
                f"adds to the model's, {c['largest_added']:.2g}: " + ", ".join(
                    f"{v:.4g} [{lo:.4g}, {hi:.4g}] at {x:.3g}" for x, v, (lo, hi) in zip(c["x"], c["value"], c["band"]))
                + ")")
    return (f"the data do not resolve its extra parameter (correlated {settings['confounded_correlation']:g} or more "
            f"with another, or less than {100 * settings['form_min_reduction']:g} % of the residuals)")


def _joint(group: dict) -> str:
    """What the curve two confounded effects draw together says."""
    c = group["curve"]
    if not c["determined"]:
        return f"; the {c['label']} they draw together over {c['input']} is not determined either"
    return (f"; together they draw a determined curve, {c['label']} over {c['input']} " + ", ".join(
        f"{v:.4g} [{lo:.4g}, {hi:.4g}] at {x:.3g}" for x, v, (lo, hi) in zip(c["x"], c["value"], c["band"])))


def _reading(report: IdentificationReport) -> list:
    """How the log was read, where something was left out or the clock jitters."""
    reading, parts = report.reading or {}, []
    if reading.get("outside_condition") or reading.get("gaps") or reading.get("short_segments"):
        parts.append(f"read {reading['rows']} rows of {reading['flights']} flight(s): {reading['outside_condition']} "
                     f"outside the row condition, {reading['gaps']} gap(s) splitting flights, "
                     f"{reading['short_rows']} rows in {reading['short_segments']} segment(s) too short to use")
    if reading.get("jitter", 0.0) >= 5e-4:  # below 0.05 % it is the rounding of the logged times
        parts.append(f"clock jitter up to {100 * reading['jitter']:.1f} % of the step (each sample simulated with its "
                     "own step)")
    if reading.get("at_bounds"):
        parts.append(f"{reading['at_bounds']} rows with a control at its bound (a saturated actuator) "
                     + ("left out" if reading.get("saturated") == "drop" else "used as logged"))
    if reading.get("missing_values"):
        parts.append(f"{reading['missing_values']} rows with no value (an empty cell or NaN) in a column used left out")
    if reading.get("outside_streams"):
        parts.append(f"{reading['outside_streams']} rows outside the times of a stream a column comes from")
    parts += [f"skipped {s['file']}: {s['reason']}" for s in reading.get("skipped", ())]
    parts += list(reading.get("notes", ()))
    if reading.get("columns"):
        parts.append("columns: " + ", ".join(f"{ours} = {theirs}" for ours, theirs in reading["columns"].items()))
    return parts


def _notes(report: IdentificationReport) -> list:
    parts = [f"{len(report.glitches)} glitch row(s) excluded (listed in the report)"] if report.glitches else []
    parts += list(report.notes)
    if report.certificate is not None:
        parts.append(_certificate(report.certificate, list(report.noise_std)[report.output]))
    if report.safe_set_area is not None:
        s = report.safe_set_area
        roles = [f"{name} held at {role['value']:g}" if "value" in role else
                 f"{name} anywhere in [{role['range'][0]:.4g}, {role['range'][1]:.4g}]"
                 for name, role in s.get("signals", {}).items()]
        parts.append(f"safe-set area E_spec(d) {s['base']['E_spec_d']:.3f} (d = {s['base']['d']:.3f}) -> "
                     f"{s['extended']['E_spec_d']:.3f} (d = {s['extended']['d']:.3f})"
                     + (f" (extended: {', '.join(roles)})" if roles else ""))
        empty = [which for which in ("base", "extended") if s[which]["E_spec_d"] == 0.0]
        if empty:
            parts.append(
                f"E_spec(d) of the {' and the '.join(empty)} model is 0: "
                + " and ".join(f"d = {s[w]['d']:.3g}" for w in empty)
                + f" (the largest error of a {report.baseline['window_s']:.3g}-s open-loop rollout on the held-out "
                "flights) leaves no initial state whose rollouts stay d inside the safe set; an open-loop rollout "
                "drifts with the square of its length, so a shorter horizon (--horizon) or a model that drifts "
                "less over it (effects named with the data to resolve them) would help")
    return parts


def _certificate(c: dict, output: str) -> str:
    """Whether the held-out flights respect the extended model's d of the fitted flights."""
    verdict = {"respected": f"the unseen flights respect d at the rate eps = {c['eps']:g}",
               "exceeded": f"the unseen flights exceed d more often than eps = {c['eps']:g}: d is not a "
                           "property of the vehicle these flights carry over",
               "undecided": f"too few held-out windows to tell whether the unseen flights respect d at eps = "
                            f"{c['eps']:g}"}[c["verdict"]]
    return (f"certificate: d = {c['d']:.4g} ({output}, the extended model's largest error on the "
            f"{c['fit_windows']} fitted windows); {c['above']} of {c['held_out_windows']} held-out windows exceed "
            f"it ({100 * c['rate']:.1f} %, 95 % interval {100 * c['ci95'][0]:.1f} to {100 * c['ci95'][1]:.1f} %): "
            + verdict)
