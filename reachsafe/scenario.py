"""The scenario size of an estimate and its guarantee (paper, Section 5, eq. (13) and Proposition 3).

With N >= (2/eps)(ln(1/beta) + 1) samples, with confidence 1 - beta the probability of an (e, u) pair whose
distance exceeds the estimate is at most eps. ``Scenario`` holds one such (N, eps, beta) triple, from either
(eps, beta) or N (eps then follows at beta).
"""

import dataclasses
import math

from reachsafe.errors import ReachsafeError, check_positive_int, check_probability

MAX_SAMPLES = 1_000_000
"""Largest N accepted unless asked for explicitly (``allow_large``; ``--allow-large-n``): beyond it a typo in
eps (1e-30 for 1e-3) would ask for days of simulation or more memory than the machine has."""

DEFAULT_EPS, DEFAULT_BETA = 0.01, 1e-6
"""The paper's choice: N = 2964."""


def sample_count(eps, beta) -> int:
    """N(eps, beta) = ceil((2/eps)(ln(1/beta) + 1)) (paper, eq. (13)).

    Parameters
    ----------
    eps, beta : float
        The violation level and the confidence parameter, each in (0, 1).

    Returns
    -------
    int
        The number of samples Proposition 3 needs.

    Raises
    ------
    ReachsafeError
        If eps or beta is outside (0, 1), or N is too large to count.

    Examples
    --------
    >>> from reachsafe.metrics import sample_count
    >>> sample_count(0.01, 1e-6)
    2964
    """
    eps, beta = check_probability("eps", eps), check_probability("beta", beta)
    n = (2.0 / eps) * (-math.log(beta) + 1.0)
    if not math.isfinite(n):
        raise ReachsafeError(f"eps {eps!r} and beta {beta!r} ask for more samples than can be counted")
    return math.ceil(n)


def eps_for(n: int, beta) -> float:
    """The violation level eps that N samples support at confidence 1 - beta (the inverse of ``sample_count``).

    Parameters
    ----------
    n : int
        The number of samples.
    beta : float
        The confidence parameter, in (0, 1).

    Returns
    -------
    float
        eps = 2 (ln(1/beta) + 1) / N; eps >= 1 means the N samples guarantee nothing.

    Raises
    ------
    ReachsafeError
        If n is not a positive integer or beta is outside (0, 1).

    Examples
    --------
    >>> from reachsafe.metrics import eps_for
    >>> round(eps_for(2964, 1e-6), 4)
    0.01
    """
    beta = check_probability("beta", beta)
    return 2.0 * (-math.log(beta) + 1.0) / check_positive_int("number of samples", n)


def scenario_size(n=None, eps=None, beta=None, allow_large: bool = False) -> tuple[int, float, float]:
    """(N, eps, beta) from either N alone (eps follows at beta, default 1e-6) or (eps, beta); N above
    ``MAX_SAMPLES`` is refused unless ``allow_large``."""
    if n is not None and eps is not None:
        raise ReachsafeError("give either the number of samples or eps (with beta), not both")
    beta = DEFAULT_BETA if beta is None else beta
    if n is not None:
        n, eps = check_positive_int("number of samples", n), eps_for(n, beta)
    else:
        eps = DEFAULT_EPS if eps is None else eps
        n = sample_count(eps, beta)
    if n > MAX_SAMPLES and not allow_large:
        count = f"{n}" if n < 10 ** 12 else f"about {float(n):.1e}"
        raise ReachsafeError(f"{count} samples (eps {eps:g}, beta {beta:g}) exceed the limit of {MAX_SAMPLES}; ask "
                             "for them explicitly (allow_large, --allow-large-n) if you mean it")
    return n, float(eps), float(beta)


@dataclasses.dataclass(frozen=True, init=False)
class Scenario:
    """The size of a scenario estimate: N samples and the (eps, beta) of Proposition 3 they give.

    Parameters
    ----------
    eps, beta : float, optional
        The guarantee wanted (defaults 0.01 and 1e-6, the paper's); N = ``sample_count(eps, beta)``.
    n : int, optional
        The number of samples instead of eps; eps then follows at beta (``eps_for``).
    allow_large : bool
        Accept N above ``MAX_SAMPLES``.

    Raises
    ------
    ReachsafeError
        If both n and eps are given, a value is out of range, or N exceeds ``MAX_SAMPLES`` unasked.

    Examples
    --------
    >>> from reachsafe import Scenario
    >>> Scenario(eps=0.01, beta=1e-6).n
    2964
    >>> Scenario(n=500).beta
    1e-06
    """

    n: int
    eps: float
    beta: float

    def __init__(self, eps=None, beta=None, *, n=None, allow_large: bool = False):
        for name, value in zip(("n", "eps", "beta"), scenario_size(n, eps, beta, allow_large)):
            object.__setattr__(self, name, value)

    @classmethod
    def of(cls, size=None) -> "Scenario":
        """``size`` as a Scenario: a Scenario as it is, a plain int N as ``Scenario(n=N)``, None as the default
        ``Scenario()``.

        Raises
        ------
        ReachsafeError
            A size that is neither, or a bad N.

        Examples
        --------
        >>> from reachsafe import Scenario
        >>> Scenario.of(200).n, Scenario.of(Scenario(0.01, 1e-6)).n, Scenario.of().n
        (200, 2964, 2964)
        """
        if size is None:
            return cls()
        if isinstance(size, Scenario):
            return size
        if isinstance(size, bool) or not isinstance(size, int):
            raise ReachsafeError(f"the size must be a Scenario or a number of samples, got {size!r}")
        return cls(n=size)


def guarantee_warnings(n: int, eps: float, beta: float) -> list[str]:
    """Sentences for a void (eps >= 1) or weak (eps > 0.1) guarantee of Proposition 3."""
    if eps >= 1:
        return [f"eps = {eps:.3g} >= 1: with N = {n} samples at beta = {beta:g} Proposition 3 guarantees nothing; "
                f"N >= {sample_count(0.1, beta)} gives eps = 0.1"]
    if eps > 0.1:
        return [f"eps = {eps:.3g}: with N = {n} samples the guarantee is weak (more than 10 % of (e, u) pairs may "
                "exceed the estimate)"]
    return []
