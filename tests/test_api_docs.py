"""Every public name of ``reachsafe`` is documented in numpydoc form, and its examples run as written."""

import doctest
import inspect
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import reachsafe as rs

PUBLIC = sorted(rs.__all__)


def sections(doc: str) -> set:
    """The numpydoc section titles of ``doc`` (a title line underlined by dashes)."""
    return set(re.findall(r"^\s*([A-Z][a-z]+)\n\s*-{3,}\s*$", doc, re.M))


def takes_arguments(obj) -> bool:
    try:
        signature = inspect.signature(obj)
    except (TypeError, ValueError):
        return False
    return any(p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) for p in signature.parameters.values())


def own_source(obj) -> str:
    try:
        return inspect.getsource(obj)
    except (OSError, TypeError):
        return ""


@pytest.mark.parametrize("name", PUBLIC)
def test_a_public_name_has_a_numpydoc_docstring(name):
    obj = getattr(rs, name)
    doc = inspect.getdoc(obj) or ""
    found = sections(doc)
    described = "Parameters" in found or (inspect.isclass(obj) and "Attributes" in found)  # a result's fields
    missing = [s for s, needed in (
        ("Parameters", takes_arguments(obj) and not described),
        ("Returns", inspect.isfunction(obj) and inspect.signature(obj).return_annotation not in (None, "None")),
        ("Raises", re.search(r"^\s+raise\s", own_source(obj), re.M) is not None),
        ("Examples", True)) if needed and s not in found]
    assert not missing, f"{name}: its docstring lacks {missing}"
    assert ">>>" in doc, f"{name}: its Examples section has no example"
    assert not re.search(r"\\label|\\ref|eq:", doc), f"{name}: a LaTeX label instead of the paper's number"


def example_problem() -> dict:
    """The names ``Problem``'s, ``Resolver``'s and ``Study``'s examples define, which the other examples use (run
    from their docstrings)."""
    namespace = {**vars(rs), "jax": jax, "jnp": jnp, "np": np}
    for obj in (rs.Problem, rs.Resolver, rs.Study):
        (test,) = doctest.DocTestFinder(recurse=False).find(obj, obj.__name__, globs=namespace)
        for example in test.examples:
            exec(compile(example.source, obj.__name__, "exec"), namespace)
    return namespace


def test_the_public_examples_run_as_written():
    """The examples of every public name, in a namespace with reachsafe's names and the problem of ``Problem``'s
    example (an expensive example is marked ``+SKIP``)."""
    rs.configure()
    finder, runner = doctest.DocTestFinder(recurse=False), doctest.DocTestRunner(
        optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    ran, namespace = 0, example_problem()
    for name in PUBLIC:
        obj = getattr(rs, name)
        for test in finder.find(obj, name, globs=dict(namespace)):
            runner.run(test)
            ran += sum(1 for e in test.examples if not e.options.get(doctest.SKIP))
    failed, attempted = runner.summarize(verbose=False)
    assert failed == 0, f"{failed} of {attempted} public examples failed (output above)"
    assert ran >= len(PUBLIC)  # most names have an example that really runs
