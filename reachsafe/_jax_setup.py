"""How reachsafe configures JAX on import (imported first by the package).

64-bit mode: a safe/unsafe threshold decision must not depend on float32 rounding, and a float64 Python
simulator must see the same numbers as the vectorised path.

A persistent compilation cache: the identification's fits and the level-set solvers compile the same
programs in every run (seconds each on this kind of machine); JAX keeps the compiled programs in
``REACHSAFE_JAX_CACHE`` (default ``~/.cache/reachsafe/jax``; set it empty to switch the cache off). Results do
not depend on it: a cached program is the same program.
"""

import os
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

CACHE = os.environ.get("REACHSAFE_JAX_CACHE", str(Path.home() / ".cache" / "reachsafe" / "jax"))
if CACHE:
    jax.config.update("jax_compilation_cache_dir", CACHE)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
