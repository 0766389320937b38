"""Errors raised for bad user input, and the checks that raise them."""

import math
from numbers import Integral, Real


class ReachsafeError(ValueError):
    """Bad input to reachsafe: one sentence naming the bad value. The CLI turns it into exit code 2.

    Examples
    --------
    >>> from reachsafe import ReachsafeError, Scenario
    >>> try:
    ...     Scenario(eps=2.0)
    ... except ReachsafeError as err:
    ...     print(err)
    eps must lie in the open interval (0, 1), got 2.0
    """


class HarnessError(ReachsafeError):
    """The code around the system failed -- reachsafe's controller, or a simulator wrapper that fails the same
    way on every sample -- not the system: the run stops instead of counting it as the system's violations.

    Examples
    --------
    >>> from reachsafe import ReachsafeError
    >>> from reachsafe.errors import HarnessError
    >>> issubclass(HarnessError, ReachsafeError)
    True
    """


class SystemFailure(Exception):
    """Raise it from a simulator to record a failure of the system itself (a crash of the vehicle, a diverged
    physics step): counted as a violation, never taken for a harness bug.

    Examples
    --------
    >>> from reachsafe import SystemFailure
    >>> def flaky(x0, policy, horizon):
    ...     raise SystemFailure("the vehicle hit the ground")   # recorded for this sample, the run goes on
    """


def shown(value, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters, for messages."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def brief(err: BaseException, limit: int = 160, innermost: bool = True) -> str:
    """``err`` as a short phrase for a one-sentence message: its type and first line, cut at ``limit``
    characters, so that no message carries the repr of a whole object or array; with ``innermost``, of the
    innermost exception of its chain (the cause beneath a wrapper's, such as pickle's beneath Dask's).

    Examples
    --------
    >>> from reachsafe.errors import brief
    >>> try:
    ...     try:
    ...         raise AttributeError("Can't pickle local object 'f.<locals>.g'")
    ...     except AttributeError as inner:
    ...         raise TypeError(("Could not serialize object", "Obj(values=array([[0., 1., ...")) from inner
    ... except TypeError as err:
    ...     print(brief(err))
    AttributeError: Can't pickle local object 'f.<locals>.g'
    """
    while innermost and (err.__cause__ is not None or (err.__context__ is not None and not err.__suppress_context__)):
        err = err.__cause__ if err.__cause__ is not None else err.__context__
    lines = str(err).splitlines()
    text = lines[0] if lines else ""
    if len(text) > limit:
        text = text[:limit - 3] + "..."
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def check_finite(name: str, value) -> float:
    """Return ``value`` as a float, or raise if it is not a finite real number."""
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise ReachsafeError(f"{name} must be a finite number, got {shown(value)}")
    return float(value)


def check_probability(name: str, value) -> float:
    """Return ``value`` as a float, or raise if it is not in the open interval (0, 1)."""
    value = check_finite(name, value)
    if not 0.0 < value < 1.0:
        raise ReachsafeError(f"{name} must lie in the open interval (0, 1), got {shown(value)}")
    return value


def check_positive_int(name: str, value) -> int:
    """Return ``value``, or raise if it is not a positive integer."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ReachsafeError(f"{name} must be a positive integer, got {shown(value)}")
    return value


MAX_SEED = 2 ** 32 - 1


def check_seed(seed) -> int:
    """Return ``seed``, or raise unless it is an integer in 0..2^32 - 1 (what a JAX PRNG key holds)."""
    if isinstance(seed, bool) or not isinstance(seed, Integral) or not 0 <= seed <= MAX_SEED:
        raise ReachsafeError(f"seed must be an integer in 0..{MAX_SEED}, got {shown(seed)}")
    return int(seed)
