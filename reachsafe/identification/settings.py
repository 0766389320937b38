"""The rules of effect selection: ``SelectionSettings``, every hyperparameter of
``reachsafe.identification.selection``, with the defaults every documented result uses."""

import dataclasses
import math

import numpy as np

from reachsafe.errors import ReachsafeError
from reachsafe.identification.curves import curve_of
from reachsafe.identification.statistics import normalised, quantile95


@dataclasses.dataclass(frozen=True)
class SelectionSettings:
    """The hyperparameters of effect selection (``EffectSelector`` takes them as keyword arguments), with the
    defaults every documented result uses (``report.json`` records them under ``settings``).

    Attributes
    ----------
    bic_threshold
        minimum BIC drop to name an effect ("very strong" evidence on the Kass-Raftery scale).
    min_reduction
        minimum relative drop of the residual sum of squares to name an effect. With tens of
        thousands of residuals BIC alone names effects of negligible size that absorb the shape mismatch
        of an effect already named (a catalog form never matches the true physics exactly); this floor
        keeps the report to effects that matter.
    confounded_bic
        BIC units within which two explanations count as indistinguishable ("strong" evidence
        is needed to prefer one).
    confounded_correlation
        |correlation| of two fitted coefficients at or above which the data may not
        tell them apart
        they fix one combination of the two.
    confounded_spread
        relative half-width of a 95 % interval above which a coefficient so correlated with
        another is not fixed by the data either, and the two are confounded; where both intervals are
        narrower the data fix each (a lag and a rotor drag, both within 0.5 % on a RotorPy log, correlate
        +0.998). The same rule decides whether a form's added parameter is resolved (``form_wins``).
    form_evidence
        BIC units by which an effect's second (or later) form must beat the fits tried before
        it
        forms that the data cannot tell apart keep the first, the catalog's default.
    form_min_reduction
        relative residual drop a form with more parameters than the default needs as
        well
        with tens of thousands of residuals a few BIC units are bought by any extra freedom that
        absorbs another effect's shape mismatch (a two-stage lag fitted as a lag with its own spin-down
        constant, 0.2 % apart).
    screen_steps
        Levenberg-Marquardt steps of the screen that ranks the candidates of a selection step.
    screen_start_steps
        steps every start of a fit gets before only the best of each kind is converged,
        when a fit has more than two starts.
    screen_windows
        windows a screen fits at most (evenly spread over the log, so over its flights): a
        ranking needs far fewer samples than an estimate, and the converged fits use every window.
    screened
        candidates fitted to convergence per step, the best by the screen (the others cannot win: a
        screen that starts from the current fit only falls short of the full fit's drop by a small part).
    threads
        fits run this many at a time, and so do a fit's starts within it and the held-out
        evaluations beside selection (1: everything in turn; XLA runs without the GIL; the result does not
        depend on it).
    exhaustive_catalog
        catalogs of at most this many candidates get the exhaustive check: every set of
        effects up to the size selected is screened from a cold start, so no set, in no form, is missed
        because the path did not pass it.
    revisits
        rounds of choosing every named effect's form again at most (each round that changes a form
        searches again); and rounds of settling again after the evidence phase drops an effect.
    whiteness_limit
        lag-1 autocorrelation of the normalised residuals above which structure is left
        unexplained (white noise gives about 0, a smooth unmodelled drift nearly 1).
    residual_limit
        residual power, in units of the noise power, above which the named effects leave
        structure unexplained (a good model leaves about 1).
    unconverged_retry
        a selected fit that ran out of iterations is continued for up to this many times
        ``MAX_ITERATIONS`` more, before its evidence and intervals are computed; if it still has not
        converged, no effect is named from it.
    """

    bic_threshold: float = 10.0
    min_reduction: float = 0.02
    confounded_bic: float = 6.0
    confounded_correlation: float = 0.99
    confounded_spread: float = 0.1
    form_evidence: float = 6.0
    form_min_reduction: float = 0.02
    screen_steps: int = 2
    screen_start_steps: int = 2
    screen_windows: int = 24
    screened: int = 2
    threads: int = 2
    exhaustive_catalog: int = 10
    revisits: int = 3
    whiteness_limit: float = 0.3
    residual_limit: float = 4.0
    unconverged_retry: int = 10

    def __post_init__(self):
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            integer = field.type == "int" or field.type is int
            if isinstance(value, bool) or not isinstance(value, int if integer else (int, float)) or \
                    not math.isfinite(value) or value < (1 if integer and field.name != "exhaustive_catalog" else 0):
                kind = "an integer >= 1" if integer else "a finite number >= 0"
                raise ReachsafeError(f"selection setting {field.name} must be {kind}, got {value!r}")

    def needed(self, richer, poorer) -> bool:
        """True iff the richer model is worth its extra effect: BIC and effect-size criteria both met."""
        return (poorer.bic - richer.bic >= self.bic_threshold) and (1.0 - richer.rss / poorer.rss >=
                                                                    self.min_reduction)

    def screen_rows(self, n: int) -> np.ndarray:
        """The windows (of ``n``) a screen fits: at most ``screen_windows``, evenly spread."""
        return np.unique(np.linspace(0, n - 1, min(self.screen_windows, n)).round().astype(int))

    def form_wins(self, identifier, data, sigma, default, other) -> bool:
        """Does ``other`` (a ``Fit`` of the ``Identifier`` ``identifier`` to its ``TrajectoryData`` ``data``), a
        fit with a non-default form, clearly beat ``default``, by ``settings.form_evidence`` BIC
        units (its extra parameters counted; one with more parameters also by ``form_min_reduction``), with every
        parameter it adds resolved (``resolved``: no correlation of ``confounded_correlation`` or more with another
        coefficient of another effect, and a trade-off within the effect only where its curve is determined)?
        Only the added parameters' correlations count, and coefficients whose correlations are not correlations at
        all (above 1: an effect whose shape the data leave unresolved makes the covariance singular) are held at
        their fitted values instead (``covariance``'s ``columns``)."""
        if default.bic - other.bic <= self.form_evidence:
            return False
        if other.n_params == default.n_params:
            return True
        if 1.0 - other.rss / default.rss < self.form_min_reduction:
            return False
        return self.resolved(identifier, data, sigma, default, other)

    def resolved(self, identifier, data, sigma, default, other) -> bool:
        """Is every parameter ``other`` adds to ``default`` resolved: not correlated by ``confounded_correlation``
        or more with another coefficient while its 95 % interval or the other's is wider than
        ``confounded_spread`` (``form_wins``)? A trade-off among one effect's own coefficients is resolved where
        the effect's curve is determined over the range flown (``curve_determined``): the curve, not each
        coefficient, is then the finding."""
        names = [(n, q) for n in other.active for q in identifier.coefficients(other, n)]
        added = [j for j, (n, q) in enumerate(names)
                 if n in default.active and q not in identifier.coefficients(default, n)]
        cov = full = identifier.covariance(data, sigma, other)
        rho = normalised(cov)
        valid = [j for j in range(len(names)) if j in added or np.all(np.abs(rho[j]) <= 1.0 + 1e-9)]
        if len(valid) < len(names):  # the others held at their fitted values
            cov, added, names = identifier.covariance(data, sigma, other, valid), [valid.index(j) for j in added], \
                [names[j] for j in valid]
            rho = normalised(cov)
        values = np.array([identifier.coefficients(other, n)[q] for n, q in names])
        spread = quantile95(len(data.x)) * np.sqrt(np.maximum(np.diag(cov), 0.0)) / np.maximum(np.abs(values), 1e-300)
        wide = spread > self.confounded_spread  # as for two effects: correlated and not fixed for all that
        rho = np.abs(rho - np.eye(len(rho))) >= self.confounded_correlation
        tied = {(names[j][0], names[k][0]) for j in added for k in range(len(names))
                if rho[j, k] and (wide[j] or wide[k])}
        return all(a == b and self.curve_determined(identifier, data, sigma, other, a, full) for a, b in tied)

    def curve_determined(self, identifier, data, sigma, fit, name: str, covariance=None) -> bool:
        """Does effect ``name``, whose own coefficients trade off in ``fit``, have a curve that the data
        determine over the range flown (``curves.Curve.determined`` at ``confounded_spread``)? ``covariance``:
        the fit's, if already computed."""
        curve = curve_of(identifier, data, sigma, fit, name, covariance)
        return curve is not None and curve.determined(self.confounded_spread)
