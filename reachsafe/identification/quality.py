"""Data quality before any fit: measurement noise per channel, its floor for quantised sensors, and glitches.

Noise is estimated per state from second differences (median absolute deviation: robust to a few bad rows).
Second differences are taken over about ``NOISE_SPACING`` seconds, whatever the rate. A quantised sensor (z to
1 cm) can make that estimate zero; the noise is then floored at the quantisation step / sqrt(12) (the noise
of rounding), or at ``RELATIVE_FLOOR`` times the channel's range for noise-free data, and the report says so.
A glitch is a row whose value lies outside the range of its neighbours by more than ``GLITCH_SIGMAS`` times
the channel's typical local motion (a single corrupted row, a dropped sign, 1e300; not a logger's staircase
or a quantisation step); glitch rows are excluded from fitting and evaluation and listed in the report,
never dropped silently.
"""

import dataclasses
import math

import numpy as np

from reachsafe.errors import ReachsafeError

RELATIVE_FLOOR = 1e-6
"""Noise floor relative to a channel's range: below it a channel counts as noise-free."""
GLITCH_SIGMAS = 8.0
"""Multiples of a channel's typical local motion beyond which a row is a glitch."""


def _mad_sigma(values: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(values - np.median(values))))


def quantum(values: np.ndarray) -> float:
    """The smallest positive step between distinct values of a channel (its quantisation, if any), or 0."""
    steps = np.diff(np.unique(values[np.isfinite(values)]))
    steps = steps[steps > 0]
    return float(steps.min()) if steps.size else 0.0


NOISE_SPACING = 0.01
"""Seconds between the samples of the second differences that estimate the noise (at least one sample): at
high rates a logger's estimate is often held over several samples, and neighbouring samples then differ by
nothing but quantisation."""


def second_differences(log, excluded=None) -> np.ndarray:
    """x[k+s] - 2 x[k] + x[k-s] of every state with s samples ~ ``NOISE_SPACING`` s, pooled over trajectories
    (differences touching excluded rows left out)."""
    s = _span(log.dt, NOISE_SPACING)
    pieces = []
    with np.errstate(over="ignore", invalid="ignore"):
        for i, x in enumerate(log.x):
            if len(x) <= 2 * s:
                continue
            d2 = x[2 * s:] - 2 * x[s:-s] + x[:-2 * s]
            if excluded is not None:
                bad = excluded[i]
                d2 = d2[~(bad[:-2 * s] | bad[s:-s] | bad[2 * s:])]
            pieces.append(d2)
    return np.concatenate(pieces) if pieces else np.zeros((0, len(log.state_names)))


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


SPIKE_SPAN = 0.012
"""Seconds of neighbours on each side whose median a row is compared with (at least one sample): a glitch of a
few rows at a high rate stays visible, and a logger's staircase (an estimate held over several samples) does
not look like one."""


LOCAL_SPAN = 0.1
"""Seconds each side over which a flight's local motion is measured: a row is a glitch only if it is far from
what the flight does there (a take-off moves faster than a hover)."""


def _windowed(values: np.ndarray, before: int, after: int) -> np.ndarray:
    """(n, before + after + 1, n_x): the rows from k - before to k + after around each row k, NaN beyond the
    ends."""
    padded = np.concatenate([np.full((before,) + values.shape[1:], np.nan), values,
                             np.full((after,) + values.shape[1:], np.nan)])
    return np.moveaxis(np.lib.stride_tricks.sliding_window_view(padded, before + after + 1, axis=0), -1, 1)


def _nanmedian(windows: np.ndarray) -> np.ndarray:
    """``np.nanmedian(windows, axis=1)`` by one sort (NaN sorts last), NaN where a window has no finite value;
    numpy's own takes a masked-array path for short windows that is many times slower."""
    ordered = np.sort(windows, axis=1)
    count = np.isfinite(ordered).sum(axis=1, keepdims=True)
    lo = np.take_along_axis(ordered, np.maximum(count - 1, 0) // 2, axis=1)[:, 0]
    hi = np.take_along_axis(ordered, count // 2 - (count == 0), axis=1)[:, 0]
    return np.where(count[:, 0] > 0, 0.5 * (lo + hi), np.nan)


def _local_motion(motion: np.ndarray, m: int) -> np.ndarray:
    """Per row the median of the finite local motions within ``m`` rows (0 where there are none)."""
    out = _nanmedian(_windowed(motion, m, m))
    return np.where(np.isfinite(out), out, 0.0)


def _span(dt: float, seconds: float) -> int:
    return max(1, int(round(seconds / dt)))


def _excess(x: np.ndarray, m: int):
    """Per row, how far each value lies outside the range of the medians of its ``m`` neighbours before and
    after (rows near an end: from the median of the ``2m`` nearest rows on the inner side), and the local
    motion |after - before| per row (NaN near an end)."""
    before = _nanmedian(_windowed(x, m, 0)[:, :m])
    after = _nanmedian(_windowed(x, 0, m)[:, 1:])
    inner_after = _nanmedian(_windowed(x, 0, 2 * m)[:, 1:])
    inner_before = _nanmedian(_windowed(x, 2 * m, 0)[:, :-1])
    low, high = np.minimum(before, after), np.maximum(before, after)
    excess = np.maximum(low - x, 0.0) + np.maximum(x - high, 0.0)
    motion = high - low
    start, end = np.isnan(before), np.isnan(after)
    excess = np.where(start, np.abs(x - inner_after), np.where(end, np.abs(x - inner_before), excess))
    return np.where(np.isnan(excess), 0.0, excess), motion


def find_glitches(log) -> tuple[list, tuple]:
    """Rows whose value lies outside the range of its neighbours (``SPIKE_SPAN`` seconds each side) by more
    than ``GLITCH_SIGMAS`` times the channel's typical motion over that span (robust medians, over the whole
    log and over ``LOCAL_SPAN`` seconds around the row, whichever is larger; at least the channel's
    quantisation step): far from anything the flight's own dynamics do there, at any rate. Returns (glitches:
    dicts with trajectory, t, channel, value, sigmas; excluded: per trajectory a bool array of rows to leave
    out)."""
    n_x = len(log.state_names)
    pieces = []
    with np.errstate(over="ignore", invalid="ignore"):
        for x in log.x:
            finite = np.where(np.isfinite(x), x, 0.0)
            pieces.append(_excess(finite, _span(log.dt, SPIKE_SPAN)))
        motion = np.concatenate([m for _, m in pieces])
        values = np.concatenate(log.x)
        scale = np.empty(n_x)
        for j in range(n_x):
            typical = motion[:, j][np.isfinite(motion[:, j])]
            scale[j] = max(1.4826 * float(np.median(typical)) if typical.size else 0.0, quantum(values[:, j]),
                           1e-12 * max(1.0, float(np.median(np.abs(values[np.isfinite(values[:, j]), j])))))
        glitches, excluded = [], []
        for tid, t, x, (excess, moving) in zip(log.ids, log.t, log.x, pieces):
            local = _local_motion(moving, _span(log.dt, LOCAL_SPAN))
            sigmas = np.where(np.isfinite(x), excess / np.maximum(scale, 1.4826 * local), np.inf)
            bad = sigmas > GLITCH_SIGMAS
            for k, j in zip(*np.nonzero(bad)):
                glitches.append({"trajectory": tid if isinstance(tid, str) else float(tid), "t": float(t[k]),
                                 "channel": log.state_names[j], "value": float(x[k, j]), "sigmas": float(sigmas[k, j])})
            excluded.append(bad.any(axis=1))
    return glitches, tuple(excluded)


def refuse(glitches: list, source: str) -> None:
    """Raise naming the glitch rows (``--refuse-glitches``)."""
    first = ", ".join(f"trajectory {g['trajectory']:g} at t = {g['t']:g} s ({g['channel']} = {g['value']:.4g})"
                      for g in glitches[:3])
    more = f" and {len(glitches) - 3} more" if len(glitches) > 3 else ""
    raise ReachsafeError(f"{source} has {len(glitches)} glitch row(s): {first}{more}")
