"""A case study from a package of its own: installed in a temporary environment, it adds ``python -m reachsafe
my-case`` through the ``reachsafe.cases`` entry point, without any change to reachsafe; a broken entry point is
one sentence."""

import json
import os
import subprocess
import sys

import pytest

from reachsafe import plugins
from reachsafe.errors import ReachsafeError

CASE_MODULE = '''"""A case of my own: a drifting integrator that must stay above 0."""

import jax.numpy as jnp

import reachsafe as rs
from reachsafe.plugins import CaseEntry


def build(args):
    model = rs.LinearSystem(jnp.eye(1), jnp.array([[0.1]]), 0.1)
    spec = rs.Spec.make(10, avoid=rs.sets.Box(jnp.array([-jnp.inf]), jnp.array([0.0])))
    problem = rs.Problem(model, rs.UniformInitialStates(jnp.array([0.2]), jnp.array([1.0]), spec),
                         rs.OpenLoopUniform(lo=-jnp.ones(1), hi=jnp.ones(1), horizon=10), horizon=10)
    real = rs.LinearSystem(jnp.eye(1), jnp.array([[0.13]]), 0.1)
    return rs.Study("my-case", problem, real, metrics=("d_a", "d_b"), safe_sets_at=(), guarantee_check=False)


CASE = CaseEntry("my-case", "a case of my own", build)
'''

PYPROJECT = '''[build-system]
requires = ["setuptools>=68"]
build-backend = "setuptools.build_meta"

[project]
name = "my-case"
version = "0.1"

[tool.setuptools]
packages = ["my_case"]

[project.entry-points."reachsafe.cases"]
my-case = "my_case:CASE"
'''


def test_a_case_from_a_package_of_its_own_runs_through_the_command_line(tmp_path):
    package = tmp_path / "my-case"
    (package / "my_case").mkdir(parents=True)
    (package / "pyproject.toml").write_text(PYPROJECT)
    (package / "my_case" / "__init__.py").write_text(CASE_MODULE)
    site = tmp_path / "site"  # a temporary environment: the package installed there, on the path of the runs
    installed = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                                "--no-index", "--target", str(site), str(package)], capture_output=True, text=True)
    assert installed.returncode == 0, installed.stderr[-2000:]
    env = {**os.environ, "PYTHONPATH": str(site)}
    done = subprocess.run([sys.executable, "-m", "reachsafe", "my-case", "--samples", "40"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    results = json.loads((tmp_path / "results" / "my-case" / "results.json").read_text())  # its own folder name
    assert results["study"] == "my-case" and results["n_samples"] == 40 and results["d_b"] > 0
    assert results["provenance"]["command"] == "python -m reachsafe my-case --samples 40"
    listed = subprocess.run([sys.executable, "-m", "reachsafe", "--help"], env=env, capture_output=True,
                            text=True).stdout
    assert "my-case" in listed and "my-case" not in plugins.cases()  # this environment does not have it


class Point:
    """An entry point as ``importlib.metadata`` gives one."""

    def __init__(self, name, value, loaded):
        self.name, self.value, self._loaded = name, value, loaded

    def load(self):
        if isinstance(self._loaded, Exception):
            raise self._loaded
        return self._loaded


def test_a_broken_entry_point_is_one_sentence():
    from reachsafe.plugins import CaseEntry
    broken = Point("broken", "nowhere:CASE", ModuleNotFoundError("No module named 'nowhere'"))
    with pytest.raises(ReachsafeError, match=r"entry point 'broken' \(nowhere:CASE\) cannot be loaded: "
                                             "ModuleNotFoundError"):
        plugins.entries(plugins.CASES, CaseEntry, [broken])
    misnamed = Point("other", "my_case:CASE", CaseEntry("my-case", "a case", lambda args: None))
    with pytest.raises(ReachsafeError, match="must name a CaseEntry called 'other'"):
        plugins.entries(plugins.CASES, CaseEntry, [misnamed])
