"""What logged rotor speeds say about a multirotor's actuator: the lag from the thrust command to the measured
rotor speed, and the rotor speed a settled command gives.

A model whose thrust command u is normalised so that thrust ~ omega^2 (``GreyBoxModel.rotor_signal``: the
quadrotor's ``omega``) commands the rotor speed omega_c = c sqrt(u), as a fraction of full speed; c = 1 where
the command's scale is the rotor speed's. Where a log names that signal (the mean over the motors of each
one's speed over its maximum, ``reachsafe identify --signal "omega = (m1 + m2 + m3 + m4) / 4 / 2500"``), the
lag is fitted to it directly, in each of the catalog's ``actuator_lag`` forms:

- ``command``: the thrust state w = omega^2 follows c^2 u, w' = (c^2 u - w) / tau;
- ``rotor_speed``: the rotor speed follows omega_c, omega' = (omega_c - omega) / tau (a motor's first-order
  speed loop);
- ``asymmetric``: the command form, with its own tau_down where c^2 u < w (an ESC that spins down passively).

Each block of ``block`` seconds of a flight is simulated from its own fitted initial rotor speed under the
commands as logged (held over each step: the solution is exact for any step, jitter included) and compared with
the measured speeds by least squares (multiple shooting, as the fit of the states: a block that starts
mid-manoeuvre, or on a first sample the logger wrote before the rotors settled, costs nothing). Intervals are
cluster-robust over the blocks (the residuals of one block are correlated over tau, those of different blocks
are not), with Student's t quantile (``statistics.quantile95``).
The default form is ``command``, as in the catalog; another is chosen where its BIC is lower by
``form_evidence`` or more. This is the actuator seen on its own: the report sets it beside the ``actuator_lag``
the fit of the states names, or does not.
"""

import numpy as np
from scipy import optimize, sparse

from reachsafe.errors import ReachsafeError
from reachsafe.identification.logs import FlightLog
from reachsafe.identification.statistics import quantile95

FORMS = ("command", "rotor_speed", "asymmetric")
BLOCK = 1.0
"""Seconds per block: many times any rotor's time constant, so the blocks' residuals are independent."""
MIN_BLOCK_SAMPLES = 10


def rotor_lag(log: FlightLog, signal: str, control: int = 0, block: float = BLOCK,
              form_evidence: float = 6.0) -> dict:
    """The lag from ``log``'s command (its control ``control``, normalised so that thrust ~ omega^2) to its
    logged rotor speed ``signal`` (module docstring).

    Returns {"signal", "samples", "blocks", "form", "form_resolved", "tau" [s], "scale" (c), "tau_down" (the
    asymmetric form), "ci95" (per coefficient), "rmse" (of the rotor speed, as a fraction of full speed),
    "instant_rmse" (with no lag: omega = c sqrt(u) at once), "other_forms" (per form not chosen its BIC
    difference from the chosen one and its coefficients)}.

    Raises
    ------
    ReachsafeError
        The log does not name ``signal``, the rotor speed is not finite or not a fraction of full speed (its 99th
        percentile above 1.5), or fewer than two blocks of ``MIN_BLOCK_SAMPLES`` samples are left.
    """
    blocks = _Blocks.of(log, signal, control, block)
    fits = {form: _fit(blocks, form) for form in FORMS}
    others = {form: f for form, f in fits.items() if form != FORMS[0] and np.isfinite(f["bic"])}
    chosen = FORMS[0]
    best = min(others, key=lambda form: others[form]["bic"], default=None)
    if best is not None and fits[chosen]["bic"] - others[best]["bic"] > form_evidence:
        chosen = best
    fit = fits[chosen]
    other_forms = {form: {"bic_difference": f["bic"] - fit["bic"], "coefficients": f["coefficients"]}
                   for form, f in fits.items() if form != chosen}
    return {"signal": signal, "samples": blocks.n, "blocks": blocks.count, "form": chosen,
            "form_resolved": all(v["bic_difference"] >= form_evidence for v in other_forms.values()),
            **fit["coefficients"], "ci95": fit["ci95"], "rmse": fit["rmse"], "instant_rmse": blocks.instant_rmse(),
            "other_forms": other_forms}


class _Blocks:
    """The log's flights cut into blocks, padded to one length: commands ``u`` (B, L), steps ``dt`` (B, L - 1),
    measured rotor speeds ``omega`` (B, L) and the ``mask`` of samples compared (every real one not excluded)."""

    def __init__(self, u, dt, omega, mask):
        self.u, self.dt, self.omega, self.mask = u, dt, omega, mask
        self.count, self.n = len(u), int(mask.sum())

    @classmethod
    def of(cls, log: FlightLog, signal: str, control: int, block: float) -> "_Blocks":
        if signal not in log.signal_names:
            raise ReachsafeError(f"the log names no signal {signal!r} (its signals: {list(log.signal_names)})")
        j = log.signal_names.index(signal)
        pieces = []
        for i, t in enumerate(log.t):
            omega, u = log.signals[i][:, j], log.u[i][:, control]
            keep = np.ones(len(t), bool) if log.excluded is None else ~np.asarray(log.excluded[i], bool)
            if not np.all(np.isfinite(omega)) or np.percentile(omega, 99) > 1.5:
                raise ReachsafeError(f"the rotor speed {signal!r} must be finite and a fraction of full speed (about 0 "
                                     f"to 1: divide by the rotors' full speed); flight {log.flights[i]!r} has values "
                                     f"from {np.nanmin(omega):.4g} to {np.nanmax(omega):.4g}")
            edges = np.searchsorted(t - t[0], np.arange(0.0, t[-1] - t[0] + block, block))
            for a, b in zip(edges[:-1], edges[1:]):
                if b - a >= MIN_BLOCK_SAMPLES:
                    pieces.append((t[a:b], np.clip(u[a:b], 0.0, None), omega[a:b], keep[a:b]))
        if len(pieces) < 2:
            raise ReachsafeError(f"the rotor speed {signal!r} needs at least two {block:g}-s blocks of "
                                 f"{MIN_BLOCK_SAMPLES} samples or more; the log has {len(pieces)}")
        length = max(len(p[0]) for p in pieces)
        u, omega = np.zeros((len(pieces), length)), np.zeros((len(pieces), length))
        dt, mask = np.zeros((len(pieces), length - 1)), np.zeros((len(pieces), length), bool)
        for k, (t, uk, ok, keep) in enumerate(pieces):
            m = len(t)
            u[k, :m], omega[k, :m], dt[k, :m - 1], mask[k, :m] = uk, ok, np.diff(t), keep
        return cls(u, dt, omega, mask)

    def simulate(self, form: str, tau: float, scale: float, tau_down: float, start: np.ndarray) -> np.ndarray:
        """The rotor speeds of each block from its initial one ``start`` (B,) under the held commands."""
        out = np.empty_like(self.omega)
        if form == "rotor_speed":
            state, target = start.copy(), scale * np.sqrt(self.u)
        else:
            state, target = start ** 2, scale ** 2 * self.u
        out[:, 0] = start
        for k in range(self.dt.shape[1]):
            slow = tau_down if form == "asymmetric" else tau
            time_constant = np.where(target[:, k] < state, slow, tau)
            state = target[:, k] + (state - target[:, k]) * np.exp(-self.dt[:, k] / time_constant)
            out[:, k + 1] = state if form == "rotor_speed" else np.sqrt(np.maximum(state, 0.0))
        return out

    def residuals(self, form: str, tau: float, scale: float, tau_down: float, start: np.ndarray) -> np.ndarray:
        return (self.simulate(form, tau, scale, tau_down, start) - self.omega)[self.mask]

    def map_scale(self) -> float:
        """The least-squares c of omega = c sqrt(u) at once."""
        root, measured = np.sqrt(self.u)[self.mask], self.omega[self.mask]
        return float(root @ measured / max(root @ root, 1e-300))

    def instant_rmse(self) -> float:
        """The RMSE of omega = c sqrt(u) at once, c fitted: what the lag explains beyond a map."""
        root, measured = np.sqrt(self.u)[self.mask], self.omega[self.mask]
        return float(np.sqrt(np.mean((self.map_scale() * root - measured) ** 2)))

    def cluster(self) -> np.ndarray:
        """The block of each compared sample."""
        return np.broadcast_to(np.arange(self.count)[:, None], self.mask.shape)[self.mask]


def _fit(blocks: _Blocks, form: str) -> dict:
    """One form fitted: log tau, c (and log tau_down) and each block's initial rotor speed, by least squares from
    tau = 30 ms, the map's c and the measured first speeds (each block's start moves only its own residuals: the
    Jacobian is sparse)."""
    scale0 = blocks.map_scale() or 1.0
    names = ("tau", "scale", "tau_down") if form == "asymmetric" else ("tau", "scale")
    p = len(names)

    def unpack(q):
        return np.exp(q[0]), q[1], np.exp(q[2]) if p > 2 else np.exp(q[0]), q[p:]

    def residuals(q):
        return blocks.residuals(form, *unpack(q))

    start = np.concatenate([[np.log(0.03), scale0], [np.log(0.03)] * (p - 2), blocks.omega[:, 0]])
    lo = np.concatenate([[np.log(1e-4), 0.0], [np.log(1e-4)] * (p - 2), np.zeros(blocks.count)])
    hi = np.concatenate([[np.log(10.0), 10.0], [np.log(10.0)] * (p - 2), np.full(blocks.count, 10.0)])
    cluster, rows = blocks.cluster(), np.arange(blocks.n)
    sparsity = sparse.hstack([np.ones((blocks.n, p)), sparse.csr_matrix(
        (np.ones(blocks.n), (rows, cluster)), shape=(blocks.n, blocks.count))]).tocsr()
    result = optimize.least_squares(residuals, np.clip(start, lo, hi), bounds=(lo, hi), jac_sparsity=sparsity,
                                    x_scale=1.0)
    r, jac = result.fun, sparse.csr_matrix(result.jac)
    n, rss = len(r), float(r @ r)
    bread = np.linalg.pinv((jac.T @ jac).toarray())  # (p + blocks) square: the Jacobian itself stays sparse
    member = sparse.csr_matrix((r, (cluster, rows)), shape=(blocks.count, blocks.n))
    scores = (member @ jac).toarray()  # per block, its residuals times their Jacobian rows
    cov = (bread @ (scores.T @ scores) @ bread)[:p, :p] * blocks.count / max(blocks.count - 1, 1)
    half = quantile95(blocks.count) * np.sqrt(np.maximum(np.diag(cov), 0.0))
    values = dict(zip(names, (float(v) for v in unpack(result.x)[:p])))
    ci95 = {name: [float(result.x[i] - half[i]), float(result.x[i] + half[i])] for i, name in enumerate(names)}
    for name in ("tau", "tau_down"):
        if name in ci95:
            ci95[name] = [float(np.exp(v)) for v in ci95[name]]
    k = p + blocks.count
    bic = n * np.log(max(rss, 1e-300) / n) + k * np.log(n) if np.isfinite(rss) else np.inf
    return {"coefficients": values, "ci95": ci95, "rmse": float(np.sqrt(rss / n)), "bic": float(bic)}
