"""Data quality before any fit: measurement noise per channel, its floor for quantised sensors, and glitches.

Noise is estimated per state from second differences (median absolute deviation: robust to a few bad rows).
A quantised sensor (z to 1 cm) can make that estimate zero; the noise is then floored at the quantisation
step / sqrt(12) (the noise of rounding), or at ``RELATIVE_FLOOR`` times the channel's range for noise-free
data, and the report says so. A glitch is a row whose value departs from
its neighbours by more than ``GLITCH_SIGMAS`` robust standard deviations of the second differences (a
single corrupted row, a dropped sign, 1e300); glitch rows are excluded from fitting and evaluation and
listed in the report, never dropped silently.
"""

import dataclasses
import math

import numpy as np

from reachsafe.errors import ReachsafeError

RELATIVE_FLOOR = 1e-6
"""Noise floor relative to a channel's range: below it a channel counts as noise-free."""
GLITCH_SIGMAS = 8.0
"""Robust standard deviations of the second differences beyond which a row is a glitch (white Gaussian noise
exceeds it about once in 10^15 samples)."""


def _mad_sigma(values: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(values - np.median(values))))


def quantum(values: np.ndarray) -> float:
    """The smallest positive step between distinct values of a channel (its quantisation, if any), or 0."""
    steps = np.diff(np.unique(values[np.isfinite(values)]))
    steps = steps[steps > 0]
    return float(steps.min()) if steps.size else 0.0


def second_differences(log, excluded=None) -> np.ndarray:
    """x[k+1] - 2 x[k] + x[k-1] of every state, pooled over trajectories (rows touching excluded rows left out)."""
    pieces = []
    with np.errstate(over="ignore", invalid="ignore"):
        for i, x in enumerate(log.x):
            d2 = np.diff(x, 2, axis=0)
            if excluded is not None:
                bad = excluded[i]
                d2 = d2[~(bad[:-2] | bad[1:-1] | bad[2:])]
            pieces.append(d2)
    return np.concatenate(pieces)


@dataclasses.dataclass(frozen=True)
class Noise:
    """Noise std per state and the notes on channels whose estimate was floored."""

    sigma: np.ndarray
    notes: tuple


def noise_levels(log, excluded=None) -> Noise:
    """Measurement-noise std per state from second differences (MAD / sqrt(6)), floored for quantised or
    noise-free channels."""
    d2 = second_differences(log, excluded)
    sigma, notes = np.empty(d2.shape[1]), []
    for j, name in enumerate(log.state_names):
        estimate = _mad_sigma(d2[:, j]) / math.sqrt(6.0)
        kept = [x[:, j] if excluded is None else x[~excluded[i], j] for i, x in enumerate(log.x)]
        values = np.concatenate(kept)
        step, spread = quantum(values), float(np.ptp(values)) or 1.0
        rounding, resolution = step / math.sqrt(12.0), RELATIVE_FLOOR * spread
        floor = max(rounding, resolution)
        if not estimate >= floor:
            why = f"quantised to {step:.3g}" if rounding >= resolution else "noise-free"
            notes.append(f"the noise on {name} is below its resolution ({why}): floored at {floor:.3g}")
            estimate = floor
        sigma[j] = estimate
    return Noise(sigma, tuple(notes))


def find_glitches(log) -> tuple[list, tuple]:
    """Rows whose value departs from both neighbours (or, at an end, from the next two) by more than
    ``GLITCH_SIGMAS`` robust standard deviations. Returns (glitches: dicts with trajectory, t, channel, value,
    sigmas; excluded: per trajectory a bool array of rows to leave out)."""
    d2 = second_differences(log)
    n_x = d2.shape[1]
    scale = np.empty(n_x)
    for j in range(n_x):
        values = np.concatenate([x[:, j] for x in log.x])
        scale[j] = max(_mad_sigma(d2[:, j]), quantum(values), 1e-12 * max(1.0, float(np.median(np.abs(values)))))
    glitches, excluded = [], []
    with np.errstate(over="ignore", invalid="ignore"):
        for tid, t, x in zip(log.ids, log.t, log.x):
            bad = np.zeros(len(t), bool)
            z = np.abs(np.diff(x, 2, axis=0)) / scale  # z[k - 1] is centred on row k
            z = np.where(np.isnan(z), np.inf, z)
            big = z > GLITCH_SIGMAS
            for j in range(n_x):
                for k in range(len(t)):
                    if k == 0:
                        hit = big[0, j] and not big[1, j]
                    elif k == len(t) - 1:
                        hit = big[-1, j] and not big[-2, j]
                    else:
                        around = z[max(k - 2, 0):k + 1, j]
                        hit = big[k - 1, j] and z[k - 1, j] >= around.max()
                    if hit:
                        bad[k] = True
                        glitches.append({"trajectory": float(tid), "t": float(t[k]),
                                         "channel": log.state_names[j], "value": float(x[k, j]),
                                         "sigmas": float(z[min(max(k - 1, 0), len(t) - 3), j])})
            excluded.append(bad)
    return glitches, tuple(excluded)


def refuse(glitches: list, source: str) -> None:
    """Raise naming the glitch rows (``--refuse-glitches``)."""
    first = ", ".join(f"trajectory {g['trajectory']:g} at t = {g['t']:g} s ({g['channel']} = {g['value']:.4g})"
                      for g in glitches[:3])
    more = f" and {len(glitches) - 3} more" if len(glitches) > 3 else ""
    raise ReachsafeError(f"{source} has {len(glitches)} glitch row(s): {first}{more}")
