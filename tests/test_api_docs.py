"""Every public name of ``reachsafe`` and of its namespaces is documented in numpydoc form with an example (the
examples themselves run under ``pytest --doctest-modules reachsafe``, part of the test command), and the top level
stays small: every other name lives in a namespace."""

import inspect
import re

import pytest

import reachsafe as rs

NAMESPACES = ("sets", "metrics", "plot")
PUBLIC = sorted([n for n in rs.__all__ if n not in NAMESPACES] +
                [f"{ns}.{n}" for ns in NAMESPACES for n in getattr(rs, ns).__all__])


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
    obj = rs
    for part in name.split("."):
        obj = getattr(obj, part)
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


def test_the_top_level_is_small_and_holds_only_its_public_names():
    assert len(rs.__all__) <= 30
    public = {name for name in vars(rs) if not name.startswith("_")}
    modules = {name for name in public if type(getattr(rs, name)).__name__ == "module"}
    assert public - modules == set(rs.__all__) - {"metrics", "plot", "sets"}
    for name in ("Box", "SpecDistance", "Resolver"):  # names that live in namespaces
        with pytest.raises(AttributeError):
            getattr(rs, name)
