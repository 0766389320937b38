"""The docstring examples' namespace (``pytest --doctest-modules reachsafe``, in the test command's run): each
docstring runs on its own, in a fresh copy of its module's names with numpy, JAX, reachsafe's top-level names
and the example problem and level sets below. The tests' own fixtures are in tests/conftest.py."""

import pytest

import reachsafe as rs

rs.configure()  # 64-bit mode, before any example makes an array

EXAMPLE_SOURCE = """
import jax.numpy as jnp
from reachsafe.cases.quadrotor import VerticalQuadrotor
system = LinearSystem(jnp.eye(1), jnp.array([[0.13]]), 0.1)          # the example problem: a drifting integrator
problem = Problem(LinearSystem(jnp.eye(1), jnp.array([[0.1]]), 0.1),
                  UniformInitialStates(jnp.array([0.2]), jnp.array([1.0]),
                                       Spec.make(10, avoid=sets.Box(jnp.array([-jnp.inf]), jnp.array([0.0])))),
                  OpenLoopUniform(lo=-jnp.ones(1), hi=jnp.ones(1), horizon=10), horizon=10)
model = VerticalQuadrotor(k=12.0)                                     # the example level sets: a quadrotor
walls = sets.UnionOf((sets.Box(jnp.array([-jnp.inf]), jnp.array([0.5])),
                      sets.Box(jnp.array([3.5]), jnp.array([jnp.inf]))))
grid = GridSpec(lo=(-0.5, -8.0), hi=(4.5, 8.0), shape=(41, 41), names=("z", "vz"))
model_sets = ModelSafeSets(model, grid, Spec.make(10, avoid=walls), 10, region=((0.6, -5.0), (3.4, 5.0)))
nominal = OpenLoopUniform(lo=jnp.zeros(1), hi=jnp.ones(1), horizon=10)
falling = Problem(model, UniformInitialStates(jnp.array([0.6, -5.0]), jnp.array([3.4, 5.0]), model_sets.spec),
                  nominal, 10, feasible_scheme=FilteredNominal(SafetyFilter(model_sets.tube(0.0), model), nominal))
study = Study("weaker", falling, VerticalQuadrotor(k=10.8), metrics=("d_a", "d_b"), model_sets=model_sets,
              safe_sets_at=("d_b",), guarantee_check=False)
"""
"""What every docstring example sees besides its module's own names (``doctest_namespace``): numpy, JAX,
reachsafe's top-level names, and an example problem (``problem``, ``system``: a drifting integrator) and example
level sets (``model_sets``, ``model``, ``study``: a quadrotor)."""


@pytest.fixture(scope="session")
def doctest_examples():
    import tempfile

    import jax
    import numpy as np
    namespace = {name: getattr(rs, name) for name in rs.__all__}
    namespace.update(rs=rs, np=np, jax=jax, tempfile=tempfile)
    exec(EXAMPLE_SOURCE, namespace)
    return namespace


@pytest.fixture(autouse=True)
def _doctest_namespace(request, doctest_namespace):
    """Docstring examples (``pytest --doctest-modules reachsafe``) run each on its own, in a fresh copy of their
    module's names with ``EXAMPLE_SOURCE``'s."""
    if request.node.__class__.__name__ == "DoctestItem":
        doctest_namespace.update(request.getfixturevalue("doctest_examples"))
