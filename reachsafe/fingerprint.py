"""Stable descriptions of what a result depends on, for checkpoints that must never resume stale outputs.

``fingerprint(obj)`` is a digest of ``obj`` by value that is the same in every process and every run: plain
values and arrays by their bytes, functions by their code (nested code included) and by the values their
closures, defaults and the globals they name hold, partials by their function and arguments, other objects by
their class and every attribute (a dataclass by its fields with ``compare=True``: a counter declared
compare=False is not part of its value). An object whose state is hidden (no ``__dict__``, e.g. a C
extension's handle) counts by its class only; give such a system a ``version`` attribute to tell versions
apart. reachsafe's own version and the digest of its source files are part of every checkpoint's identity
(``reachsafe_identity``): a code change never resumes outputs the old code computed.
"""

import dataclasses
import functools
import hashlib
import importlib.metadata
import json
import types
from pathlib import Path

import jax
import numpy as np


def _code(code: types.CodeType) -> list:
    consts = [_code(c) if isinstance(c, types.CodeType) else repr(c) for c in code.co_consts]
    return [hashlib.sha256(code.co_code).hexdigest(), consts, list(code.co_names), list(code.co_varnames)]


def _names(code: types.CodeType) -> set:
    """The global names ``code`` and the code nested in it may read."""
    return set(code.co_names).union(*(_names(c) for c in code.co_consts if isinstance(c, types.CodeType)))


def describe(obj, seen: frozenset = frozenset()):
    """A JSON-ready description of ``obj`` by value (module docstring)."""
    if isinstance(obj, (bool, int, float, str, type(None))):
        return [type(obj).__name__, repr(obj)]
    if isinstance(obj, (np.ndarray, jax.Array, np.generic)):
        array = np.ascontiguousarray(np.asarray(obj))
        return ["array", list(array.shape), str(array.dtype), hashlib.sha256(array.tobytes()).hexdigest()]
    if isinstance(obj, (tuple, list)):
        return [type(obj).__name__, [describe(v, seen) for v in obj]]
    if isinstance(obj, dict):
        return ["dict", sorted([repr(k), describe(v, seen)] for k, v in obj.items())]
    if isinstance(obj, type):
        return ["type", obj.__module__, obj.__qualname__]
    if isinstance(obj, types.ModuleType):
        return ["module", obj.__name__]
    if id(obj) in seen:
        return ["cycle", type(obj).__qualname__]
    seen = seen | {id(obj)}
    if isinstance(obj, types.FunctionType):
        closure = [describe(c.cell_contents, seen) if c.cell_contents is not obj else "self"
                   for c in obj.__closure__ or ()]
        names = {name: obj.__globals__[name] for name in sorted(_names(obj.__code__)) if name in obj.__globals__}
        return ["function", obj.__module__, obj.__qualname__, _code(obj.__code__), closure,
                describe(obj.__defaults__, seen), describe(obj.__kwdefaults__, seen), describe(names, seen)]
    if isinstance(obj, types.MethodType):
        return ["method", describe(obj.__func__, seen), describe(obj.__self__, seen)]
    if isinstance(obj, functools.partial):
        return ["partial", describe(obj.func, seen), describe(obj.args, seen), describe(obj.keywords, seen)]
    kind = [type(obj).__module__, type(obj).__qualname__]
    if dataclasses.is_dataclass(obj):
        return kind + [[[f.name, describe(getattr(obj, f.name), seen)] for f in dataclasses.fields(obj) if f.compare]]
    if hasattr(obj, "__dict__"):
        return kind + [describe(vars(obj), seen)]
    wrapped = getattr(obj, "__wrapped__", None)  # a jitted function
    if wrapped is not None:
        return kind + ["wraps", describe(wrapped, seen)]
    return kind + ["opaque", describe(getattr(obj, "version", None), seen)]


def fingerprint(obj) -> str:
    """A short digest of ``describe(obj)``."""
    return hashlib.sha256(json.dumps(describe(obj)).encode()).hexdigest()[:16]


@functools.cache
def reachsafe_identity() -> str:
    """reachsafe's version and a digest of its source files."""
    try:
        version = importlib.metadata.version("reachsafe")
    except importlib.metadata.PackageNotFoundError:
        version = "unknown"
    digest = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return f"{version}+{digest.hexdigest()[:12]}"
