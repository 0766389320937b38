"""The process-wide settings reachsafe needs, made by ``configure()`` -- never by ``import reachsafe``.

The command line and the test suite call ``configure()``; a program or a notebook that uses the library calls
it once, before it creates any JAX array:

- 64-bit mode: a safe/unsafe threshold decision must not depend on float32 rounding, and a float64 Python
  simulator must see the same numbers as the vectorised path. The library refuses to compute without it
  (``require_x64``) rather than give float32 answers.
- A persistent compilation cache: the identification's fits and the level-set solvers compile the same
  programs in every run (seconds each on this kind of machine). Results do not depend on it: a cached program
  is the same program. The identification also keeps its traced programs there (``reachsafe.programs``), so
  that a new process neither compiles nor traces them again.
- XLA:CPU compiles a small loop whole (``SMALL_LOOP_BYTES``): a simulation's time steps (the identification's
  fits) run as one kernel per loop instead of one kernel launch per operation and step (an identification in
  0.77x the time side by side, ``experiments/benchmark.py``). Results do not depend on it beyond the last bits
  of a float64 (a kernel may order its floating-point operations differently).
- Optionally a matplotlib backend ("Agg" for writing figures without a display, as the command line does).

``make_room_for_programs()`` keeps a long process alive: XLA maps the code of every compiled program into
memory on its own, and JAX keeps every program it compiled, so a process that compiles for many shapes (a
sweep identifying logs of different lengths and rates: about 1200 memory maps per new shape) reaches the
kernel's limit on memory maps (``vm.max_map_count``, 65530 by default) and dies inside LLVM ("Unable to
allocate section memory") after a few dozen logs. It changes the process (it drops every compiled program,
yours included), so only a program that owns its process calls it, between tasks: the command line before a
run, the protocol sweep between logs; the library never does.
"""

import os
from pathlib import Path

import jax

from reachsafe.errors import ReachsafeError

CACHE_VARIABLE = "REACHSAFE_JAX_CACHE"
DEFAULT_CACHE = Path.home() / ".cache" / "reachsafe" / "jax"
SMALL_LOOP_OPTION = "xla_cpu_small_while_loop_byte_threshold"
SMALL_LOOP_BYTES = 10 ** 8
"""XLA:CPU compiles a while loop that accesses fewer bytes than this into one kernel (its default is far smaller
and leaves every loop of the identification to one kernel launch per operation and time step, where the
launches cost more than the arithmetic). A loop so compiled runs on one thread; the fits run two at a time."""


def configure(*, cache=True, plotting: str | None = None, store_programs: bool = True) -> None:
    """Set up JAX (64-bit mode, the compilation cache) and, if asked, matplotlib for reachsafe: call it once,
    before making JAX arrays (importing reachsafe changes nothing in the process).

    Parameters
    ----------
    cache : bool, str or Path
        Where JAX keeps compiled programs: True for ``$REACHSAFE_JAX_CACHE`` or, where that is unset,
        ``~/.cache/reachsafe/jax`` (an empty ``$REACHSAFE_JAX_CACHE`` switches it off); a folder; or None/False
        for no cache.
    plotting : str, optional
        A matplotlib backend to select (``"Agg"``: figures written to files, no display); None leaves
        matplotlib as it is.
    store_programs : bool
        Keep the identification's traced programs in the cache (``reachsafe.programs``); False traces them in
        every process.

    Examples
    --------
    >>> import jax
    >>> from reachsafe import configure
    >>> configure()
    >>> jax.numpy.zeros(1).dtype
    dtype('float64')
    """
    from reachsafe.programs import SETTINGS
    jax.config.update("jax_enable_x64", True)
    compile_small_loops_whole()
    SETTINGS["store"] = bool(store_programs)
    if cache is True:
        cache = os.environ.get(CACHE_VARIABLE, str(DEFAULT_CACHE))
    if cache:
        jax.config.update("jax_compilation_cache_dir", str(cache))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    if plotting is not None:
        import matplotlib
        matplotlib.use(plotting)


def compile_small_loops_whole() -> bool:
    """Ask XLA:CPU to compile every loop that accesses fewer than ``SMALL_LOOP_BYTES`` into one kernel, through
    ``XLA_FLAGS`` (the option has no other way in). XLA reads it when JAX starts its backend, so this only takes
    effect before the first JAX computation; a threshold already in ``XLA_FLAGS`` is the user's and stays.
    Returns whether it set the option."""
    try:  # JAX's own (private) answer; without it the variable is set, and read only if JAX has not started
        from jax._src.xla_bridge import backends_are_initialized as started
    except ImportError:
        def started():
            return False
    flags = os.environ.get("XLA_FLAGS", "")
    if SMALL_LOOP_OPTION in flags or started():
        return False
    option, extra = f"{SMALL_LOOP_OPTION}={SMALL_LOOP_BYTES}", "--xla_backend_extra_options="
    if extra in flags:  # the user's own extra options: ours joins their list
        flags = flags.replace(extra, f"{extra}{option},", 1)
    else:
        flags = f"{flags} {extra}{option}".strip()
    os.environ["XLA_FLAGS"] = flags
    return True


MAP_SHARE = 0.5
"""Share of the kernel's memory-map limit above which ``make_room_for_programs`` drops JAX's compiled programs."""


def make_room_for_programs(limit: int | None = None) -> bool:
    """Drop JAX's in-memory compiled programs (``jax.clear_caches``) when this process holds more than
    ``MAP_SHARE`` of ``limit`` memory maps (default the kernel's ``vm.max_map_count``), so that the programs
    still to come can be mapped; programs are compiled again when next used (from the persistent cache where
    ``configure`` set one). Results do not change. Where the counts cannot be read (not Linux) nothing is done.

    Parameters
    ----------
    limit : int, optional
        The number of memory maps a process may hold; None reads the kernel's.

    Returns
    -------
    bool
        Whether the programs were dropped.

    Examples
    --------
    >>> from reachsafe.runtime import make_room_for_programs
    >>> make_room_for_programs()          # a fresh process is far below the limit
    False
    """
    try:
        if limit is None:
            limit = int(Path("/proc/sys/vm/max_map_count").read_text())
        with open(f"/proc/{os.getpid()}/maps", "rb") as maps:
            held = sum(1 for _ in maps)
    except (OSError, ValueError):
        return False
    if held <= MAP_SHARE * limit:
        return False
    jax.clear_caches()
    return True


def cache_folder() -> Path | None:
    """The compilation cache folder ``configure`` sets (None where none is set)."""
    folder = jax.config.jax_compilation_cache_dir
    return Path(folder) if folder else None


def cache_usage(folder: Path | None = None) -> dict:
    """What the cache ``folder`` (default ``cache_folder()``) holds: its path, and the count and bytes of JAX's
    compiled programs and of reachsafe's stored traced programs (``reachsafe.programs``).

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from reachsafe.runtime import cache_usage
    >>> sorted(cache_usage(Path(tempfile.mkdtemp())))
    ['compiled', 'folder', 'traced']
    """
    from reachsafe.programs import FOLDER
    folder = cache_folder() if folder is None else Path(folder)
    usage = {"folder": None if folder is None else str(folder), "compiled": {"files": 0, "bytes": 0},
             "traced": {"files": 0, "bytes": 0}}
    for path in ([] if folder is None or not folder.is_dir() else folder.rglob("*")):
        if path.is_file():
            kind = "traced" if FOLDER in path.relative_to(folder).parts else "compiled"
            usage[kind]["files"] += 1
            usage[kind]["bytes"] += path.stat().st_size
    return usage


def clear_cache(folder: Path | None = None) -> dict:
    """Remove everything in the cache ``folder`` (default ``cache_folder()``): later runs compile and trace again.
    Returns what it held (``cache_usage``). Programs already compiled in this process stay in memory."""
    import shutil
    usage = cache_usage(folder)
    if usage["folder"] is not None and Path(usage["folder"]).is_dir():
        for path in Path(usage["folder"]).iterdir():
            shutil.rmtree(path) if path.is_dir() else path.unlink()
    return usage


def require_x64(what: str) -> None:
    """Raise unless JAX's 64-bit mode is on (``configure``)."""
    if not jax.config.jax_enable_x64:
        raise ReachsafeError(f"{what} needs JAX's 64-bit mode (a safe/unsafe decision must not depend on float32 "
                             "rounding): call reachsafe.configure() once before creating any JAX array")
