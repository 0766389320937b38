"""Docstring examples (``pytest --doctest-modules reachsafe``, in the test command's run) run as a user pastes
them into a fresh session: each starts from an empty namespace and imports and builds what it uses (the small
problems of ``reachsafe.cases.examples``). Only JAX's 64-bit mode is set first, as ``reachsafe.configure()``
does in a user's session. The tests' own fixtures are in tests/conftest.py."""

import pytest

import reachsafe as rs

rs.configure()  # 64-bit mode, before any example makes an array


@pytest.fixture(autouse=True)
def _empty_namespace(request):
    """A docstring example sees none of its module's names: only what it imports."""
    if request.node.__class__.__name__ == "DoctestItem":
        globs = request.node.dtest.globs
        globs.clear()
        globs["__name__"] = "__main__"
