"""Traced programs kept across processes.

JAX's persistent compilation cache (``configure``) spares a new process XLA's compilation, not the tracing
that comes before it: running the Python that builds each program and JAX's transformations of it (``vmap``,
``jacfwd``, ``scan``), again for every shape. For an identification's fits that is about a second per shape
and the larger part of a fresh process's time. A ``StoredProgram`` exports each shape's traced program
(``jax.export``: StableHLO) into the compilation cache's folder, and a later process loads it there instead of
tracing it again; XLA then compiles it (or finds it in the compilation cache) as usual. Results do not depend
on it: a stored program is the program the function traces to.

A stored program is keyed by everything it is made from: a description of the function's own code that is
complete (``jaxpr_description``: every operation and constant of a jaxpr), the source of reachsafe (where the
transformations are written), the JAX and jaxlib versions, the platform, the program's name, and the shapes
and dtypes of its arguments. A function whose jaxpr cannot describe it completely (a host callback, a custom
batching rule: code JAX calls that the jaxpr does not show) is never stored, and where the function cannot be
exported, or no compilation cache is set, it is traced as usual.
"""

import hashlib
import os
import threading
from pathlib import Path

import jax
import jax.extend.core as jex
import jaxlib
import numpy as np
from jax import export

from reachsafe.fingerprint import reachsafe_identity

FOLDER = "reachsafe-programs"
"""The stored programs' folder, inside JAX's compilation cache folder."""
FORMAT = "1"
"""The store's format: programs are kept in ``FOLDER/FORMAT`` (a new format starts an empty store; ``reachsafe
cache clear`` removes the old)."""
STORE_BYTES = 500 * 2 ** 20
"""The store's size cap: when it holds more, the programs used longest ago are removed (a program is touched
when it is loaded)."""
OPAQUE = ("callback", "custom_vmap", "custom_batching")
"""Primitives whose behaviour is code the jaxpr does not show (a name containing any of these)."""


def jaxpr_description(closed) -> str | None:
    """A complete description of the ``ClosedJaxpr`` ``closed``: its text with a digest of every constant (of
    the nested jaxprs too), or None where it contains a primitive that runs code it does not show (``OPAQUE``)."""
    digests = []

    def visit(value) -> bool:
        """Record the constants under ``value``; True where it is opaque."""
        if isinstance(value, (tuple, list)):
            return any([visit(v) for v in value])
        if isinstance(value, jex.ClosedJaxpr):
            digests.extend(hashlib.sha256(np.ascontiguousarray(np.asarray(c)).tobytes()).hexdigest()
                           for c in value.consts)
            value = value.jaxpr
        if not isinstance(value, jex.Jaxpr):
            return False
        return any([any(word in eqn.primitive.name for word in OPAQUE) or visit(list(eqn.params.values()))
                    for eqn in value.eqns])
    return None if visit(closed) else f"{closed}\n{digests}"


SETTINGS = {"store": True}
"""Whether traced programs are stored: ``reachsafe.configure(store_programs=...)`` sets it."""


def folder() -> Path | None:
    """Where programs are stored: ``FOLDER/FORMAT`` in JAX's compilation cache folder (None where none is set,
    or where ``configure`` was told not to store them)."""
    cache = jax.config.jax_compilation_cache_dir
    return Path(cache) / FOLDER / FORMAT if cache and SETTINGS["store"] else None


def prune(store: Path, cap: int = STORE_BYTES) -> int:
    """Remove the programs of ``store`` used longest ago until it holds at most ``cap`` bytes; returns how many
    were removed."""
    files = sorted((p for p in store.iterdir() if p.is_file()), key=lambda p: p.stat().st_mtime)
    total, removed = sum(p.stat().st_size for p in files), 0
    for path in files:
        if total <= cap:
            break
        total -= path.stat().st_size
        path.unlink(missing_ok=True)
        removed += 1
    return removed


class StoredProgram:
    """``function`` (jittable, array arguments only), traced once per argument shape for all processes.

    Parameters
    ----------
    function
        the function (a ``jax.jit`` of it, or a plain one).
    name
        what it computes, part of the key (two programs made from one description need two names).
    description
        called at each shape not seen before in this process (cache it): ``jaxpr_description`` of a jaxpr
        that holds all of the code the function is built from outside reachsafe (None: never stored).
    store
        ``fn() -> folder or None``, where programs are kept (default ``folder``: in the compilation cache).
    """

    def __init__(self, function, name: str, description, store=None):
        self.function, self.name, self.description = function, name, description
        self.store = folder if store is None else store
        self._programs = {}

    def __call__(self, *args):
        avals = tuple((np.shape(a), a.dtype, getattr(a, "weak_type", False)) for a in args)
        program = self._programs.get(avals)
        if program is None:
            program = self._programs.setdefault(avals, self._load(avals, args))
        return program(*args)

    def _key(self) -> str | None:
        try:
            description = self.description()
        except Exception:  # noqa: BLE001 -- no description, nothing stored: the function is traced as usual
            description = None
        if description is None:
            return None
        return "\n".join([description, reachsafe_identity(), jax.__version__, jaxlib.__version__,
                          jax.default_backend(), str(jax.config.jax_enable_x64), self.name])

    def _load(self, avals, args):
        """The exported program for arguments shaped ``avals``, loaded or exported and stored; ``function``
        itself where there is no cache folder or the program cannot be stored."""
        store = self.store()
        key = self._key() if store else None
        if key is None:
            return self.function
        shapes = tuple((tuple(shape), str(dtype), bool(weak)) for shape, dtype, weak in avals)
        path = store / hashlib.sha256(f"{key}\n{shapes}".encode()).hexdigest()
        try:
            exported = export.deserialize(bytearray(path.read_bytes()))
            os.utime(path)  # used now: the last the size cap removes
        except Exception:  # noqa: BLE001 -- none stored (or unreadable): export it
            try:
                exported = export.export(jax.jit(self.function))(*args)
                program = exported.serialize()
            except Exception:  # noqa: BLE001 -- not exportable: traced as usual (and a real error raised there)
                return self.function
            partial = path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}")
            try:
                store.mkdir(parents=True, exist_ok=True)
                partial.write_bytes(program)
                partial.replace(path)  # atomic: another process reads the whole program or none
                prune(store)
            except OSError:  # a folder that cannot be written: the program is used, not stored
                partial.unlink(missing_ok=True)
        return jax.jit(exported.call)
