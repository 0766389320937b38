"""Stable descriptions of what a result depends on, for checkpoints that must never resume stale outputs.

``fingerprint(obj)`` is a digest of ``obj`` by value that is the same in every process and every run: plain
values and arrays by their bytes, functions by their code (nested code included) and by the values their
closures, defaults and the globals they name hold (for an installed package's or reachsafe's functions, its
version stands for the globals), partials by their function and arguments, classes by their code (an
installed package's by its version, a user's class by the code of its methods: an edited method is another
class), other objects by their class and every attribute (a dataclass by its fields with ``compare=True``: a
counter declared compare=False is not part of its value; ``cache_key()`` where an object says by which values
it is equal). An object whose state is hidden (no ``__dict__``, e.g. a C extension's handle) counts by its
class only; give such a system a ``version`` attribute to tell versions apart. reachsafe's own version and the
digest of its source files are part of every checkpoint's identity (``reachsafe_identity``): a code change
never resumes outputs the old code computed.

``describe(obj, local=True)`` is the same walk for keys that live in one process (the level-set solver's
cache): there classes and hidden-state objects count by identity.
"""

import dataclasses
import collections
import functools
import hashlib
import importlib.metadata
import json
import sys
import sysconfig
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


@functools.cache
def _distributions() -> dict:
    return importlib.metadata.packages_distributions()


@functools.lru_cache(maxsize=1024)
def _library(module: str):
    """``"<distribution> <version>"`` for a module installed as a package (its code is that version's),
    ``"reachsafe"`` for reachsafe's own (its source is in ``reachsafe_identity``), ``None`` for a user's code."""
    top = module.split(".")[0]
    if top == "reachsafe":
        return "reachsafe"
    if top in sys.stdlib_module_names or top == "builtins":
        return f"python {sys.version.split()[0]}"
    path = getattr(sys.modules.get(module), "__file__", None)
    installed = [sysconfig.get_paths()[key] for key in ("purelib", "platlib")]
    if path is None or not any(Path(path).resolve().is_relative_to(Path(root).resolve()) for root in installed):
        return None
    dists = _distributions().get(top, [top])
    try:
        return f"{dists[0]} {importlib.metadata.version(dists[0])}"
    except importlib.metadata.PackageNotFoundError:
        return dists[0]


_CLASS_STATE = ("__dict__", "__weakref__", "__doc__", "__module__", "__qualname__", "__annotations__")


_CLASSES: collections.OrderedDict = collections.OrderedDict()
"""Descriptions of the classes met lately, by id (with the class, which keeps the id taken): a class's code does
not change within a process, and many objects share a few classes. At most ``CLASSES_KEPT``, the least recently
used forgotten first."""
CLASSES_KEPT = 256


def _class(cls: type, local: bool):
    """A class by identity (``local``) or by name and by what its code is: an installed package's version, or, for
    a user's class, the code and class attributes of every user class in its MRO (an edited method is another
    class)."""
    if local:
        return ["type", id(cls)]
    kind = ["type", cls.__module__, cls.__qualname__]
    if id(cls) in _CLASSES:
        _CLASSES.move_to_end(id(cls))
        return _CLASSES[id(cls)][1]
    while len(_CLASSES) >= CLASSES_KEPT:
        _CLASSES.popitem(last=False)
    _CLASSES[id(cls)] = (cls, kind)  # a method that names its own class meets this while it is described
    body = []
    for base in cls.__mro__:
        library = _library(base.__module__)
        if library is not None:
            body.append([base.__qualname__, library])
            continue
        members = {name: value for name, value in vars(base).items() if name not in _CLASS_STATE
                   and (not name.startswith("__") or callable(value) or isinstance(value, (property, classmethod,
                                                                                            staticmethod)))}
        body.append([base.__qualname__, describe(members)])
    _CLASSES[id(cls)] = (cls, kind + [body])
    return _CLASSES[id(cls)][1]


def describe(obj, local: bool = False, seen: frozenset = frozenset()):
    """A JSON-ready description of ``obj`` by value (module docstring). ``local``: a key for this process only, in
    which classes and objects whose state is hidden count by identity (two C handles are never equal)."""
    if isinstance(obj, (bool, int, float, complex, str, bytes, type(None))):
        return [type(obj).__name__, repr(obj)]
    if isinstance(obj, (np.ndarray, jax.Array, np.generic)):
        array = np.ascontiguousarray(np.asarray(obj))
        return ["array", list(array.shape), str(array.dtype), hashlib.sha256(array.tobytes()).hexdigest()]
    if isinstance(obj, (tuple, list)):
        return [type(obj).__name__, [describe(v, local, seen) for v in obj]]
    if isinstance(obj, dict):
        return ["dict", sorted([repr(k), describe(v, local, seen)] for k, v in obj.items())]
    if isinstance(obj, type):
        return _class(obj, local)
    if isinstance(obj, types.ModuleType):
        return ["module", obj.__name__]
    if id(obj) in seen:
        return ["cycle", type(obj).__qualname__]
    seen = seen | {id(obj)}
    if isinstance(obj, types.FunctionType):
        closure = [describe(c.cell_contents, local, seen) if c.cell_contents is not obj else "self"
                   for c in obj.__closure__ or ()]
        defaults = [describe(obj.__defaults__, local, seen), describe(obj.__kwdefaults__, local, seen)]
        library = _library(obj.__module__ or "")
        if library is not None:  # the globals it reads are the package's version (or in reachsafe_identity)
            return ["function", obj.__module__, obj.__qualname__, library, _code(obj.__code__), closure, *defaults]
        names = {name: obj.__globals__[name] for name in sorted(_names(obj.__code__)) if name in obj.__globals__}
        return ["function", obj.__module__, obj.__qualname__, _code(obj.__code__), closure, *defaults,
                describe(names, local, seen)]
    if isinstance(obj, types.MethodType):
        return ["method", describe(obj.__func__, local, seen), describe(obj.__self__, local, seen)]
    if isinstance(obj, (staticmethod, classmethod)):
        return [type(obj).__name__, describe(obj.__func__, local, seen)]
    if isinstance(obj, property):
        return ["property", describe([obj.fget, obj.fset, obj.fdel], local, seen)]
    if isinstance(obj, functools.partial):
        return ["partial", describe(obj.func, local, seen), describe(obj.args, local, seen),
                describe(obj.keywords, local, seen)]
    kind = describe(type(obj), local, seen)
    if callable(getattr(obj, "cache_key", None)) and not isinstance(obj, type):
        return kind + ["cache_key", describe(obj.cache_key(), local, seen)]
    if dataclasses.is_dataclass(obj):
        return kind + [[[f.name, describe(getattr(obj, f.name), local, seen)]
                        for f in dataclasses.fields(obj) if f.compare]]
    if hasattr(obj, "__dict__"):
        return kind + [describe(vars(obj), local, seen)]
    wrapped = getattr(obj, "__wrapped__", None)  # a jitted function
    if wrapped is not None:
        return kind + ["wraps", describe(wrapped, local, seen)]
    if local:
        return kind + ["id", id(obj)]
    return kind + ["opaque", describe(getattr(obj, "version", None), local, seen)]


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
