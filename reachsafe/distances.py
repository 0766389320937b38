"""How an estimate scores one sample: the distance d_i between the model's and the system's trajectories.

A distance is a strategy object for ``reachsafe.estimate``: it says which controllers the sample draws (from the
controller class Pi, or from U_phi(e), the model-safe ones), how one pair of trajectories is scored (a JAX
function, vectorised over the samples), and which samples are the estimate's witnesses.

- ``SpecDistance``: SPEC's distance (paper, eq. (10)), for d^b.
- ``SsmDistance``: the sup-norm output distance of the standard simulation metric (eq. (7)), for d^a (or d^a2,
  controllers from U_phi(e)).

A new distance subclasses ``Distance`` and defines ``name``, ``feasible`` and ``__call__``.
"""

import dataclasses

import jax.numpy as jnp
import numpy as np

from reachsafe.spec import Spec, output_distance, spec_distance

SSM_WITNESSES = 10
"""Samples an SSM estimate keeps as witnesses: its largest distances."""


@dataclasses.dataclass(frozen=True)
class Distance:
    """The base of a distance strategy.

    Attributes
    ----------
    name : str
        The estimate's metric label (``Estimate.metric``).
    feasible : bool
        True: each sample's controller is drawn from U_phi(e) (the model-safe controllers, the null controller
        where there is none); False: from the controller class Pi.

    Subclasses are frozen dataclasses (hashable: the scoring is compiled once per distance) and define
    ``__call__(spec, y_model, y_system)``: the scalar distance of one sample, a JAX function of the spec phi(e)
    and both output trajectories, (H+1, n_y) each; a failed execution's outputs are NaN.

    Raises
    ------
    NotImplementedError
        A subclass without ``__call__``.

    Examples
    --------
    SPEC on the final output only (the own-system tutorial's "A metric of your own"):

    >>> import jax.numpy as jnp
    >>> from reachsafe import estimate
    >>> from reachsafe.cases.examples import drifting_integrator
    >>> from reachsafe.metrics import Distance
    >>> problem, system = drifting_integrator()
    >>> import dataclasses
    >>> @dataclasses.dataclass(frozen=True)
    ... class TerminalSpec(Distance):
    ...     name = "terminal_spec"
    ...     def __call__(self, spec, y_model, y_system):
    ...         return jnp.where(spec.margin(y_system[-1], spec.horizon) >= 0, 0.0,
    ...                          spec.margin(y_model[-1], spec.horizon))
    >>> estimate(problem, system, distance=TerminalSpec(), size=200, seed=0).metric
    'terminal_spec'
    """

    name = "distance"
    feasible = True

    def __call__(self, spec: Spec, y_model, y_system):
        raise NotImplementedError(f"{type(self).__name__} must define __call__(spec, y_model, y_system)")

    def witnesses(self, distances: np.ndarray, violating: np.ndarray) -> np.ndarray:
        """Indices of the samples behind the estimate, largest distance first: by default every sample whose
        system run violated phi(e) (or failed)."""
        order = np.argsort(-distances, kind="stable")
        return order[violating[order]]


@dataclasses.dataclass(frozen=True)
class SpecDistance(Distance):
    """SPEC's distance (paper, eq. (10)): the model trajectory's robustness where the system trajectory violates
    phi(e), else 0; with controllers from U_phi(e) (Algorithm 1). A failed execution counts as a violation.

    Examples
    --------
    >>> import reachsafe as rs
    >>> rs.metrics.SpecDistance().name
    'spec'
    """

    name = "spec"
    feasible = True

    def __call__(self, spec, y_model, y_system):
        return spec_distance(spec, y_model, y_system)


@dataclasses.dataclass(frozen=True)
class SsmDistance(Distance):
    """The standard simulation metric's distance (paper, eq. (7)): max_t ||y_S(t) - y_M(t)||_2, with wrapped
    differences on periodic outputs; a failed execution's distance is inf (unknown, not small). Its witnesses
    are the ``SSM_WITNESSES`` largest distances (every sample has one).

    Parameters
    ----------
    feasible_only : bool
        False: controllers from Pi (d^a); True: from U_phi(e), null controllers giving 0 (d^a2).

    Examples
    --------
    >>> import reachsafe as rs
    >>> rs.metrics.SsmDistance(feasible_only=True).name
    'ssm_feasible'
    """

    feasible_only: bool = False

    @property
    def name(self):
        return "ssm_feasible" if self.feasible_only else "ssm"

    @property
    def feasible(self):
        return self.feasible_only

    def __call__(self, spec, y_model, y_system):
        distance = output_distance(y_model, y_system, spec.output_periods)
        return jnp.where(jnp.all(jnp.isfinite(y_system)), distance, jnp.inf)

    def witnesses(self, distances, violating):
        return np.argsort(-distances, kind="stable")[:SSM_WITNESSES]
