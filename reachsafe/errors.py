"""Errors raised for bad user input, and the checks that raise them."""

import math
from numbers import Real


class ReachsafeError(ValueError):
    """Bad input to reachsafe: one sentence naming the bad value. The CLI turns it into exit code 2."""


def check_finite(name: str, value) -> float:
    """Return ``value`` as a float, or raise if it is not a finite real number."""
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise ReachsafeError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def check_probability(name: str, value) -> float:
    """Return ``value`` as a float, or raise if it is not in the open interval (0, 1)."""
    value = check_finite(name, value)
    if not 0.0 < value < 1.0:
        raise ReachsafeError(f"{name} must lie in the open interval (0, 1), got {value!r}")
    return value


def check_positive_int(name: str, value) -> int:
    """Return ``value``, or raise if it is not a positive integer."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ReachsafeError(f"{name} must be a positive integer, got {value!r}")
    return value
