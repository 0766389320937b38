"""Case studies and grey-box models from installed packages, through entry points.

A package offers a case study to the command line (``reachsafe NAME``) by naming a ``CaseEntry`` in the
``reachsafe.cases`` entry-point group, and a grey-box model to ``reachsafe identify --model NAME`` by naming a
``ModelEntry`` in ``reachsafe.models``, in its ``pyproject.toml``:

.. code-block:: toml

    [project.entry-points."reachsafe.cases"]
    my-case = "my_package:CASE"

reachsafe's own cases and model are offered the same way. Nothing is registered by importing a module: the
entries are read from the installed packages' metadata when they are asked for.
"""

import dataclasses
import importlib.metadata
from collections.abc import Callable

from reachsafe.errors import ReachsafeError, brief

CASES = "reachsafe.cases"
MODELS = "reachsafe.models"


@dataclasses.dataclass(frozen=True)
class CaseEntry:
    """A case study as a command: ``reachsafe <name> [its arguments] [the common ones]``, offered by a package
    through the ``reachsafe.cases`` entry point (``reachsafe.plugins``).

    Parameters
    ----------
    name
        The subcommand (the entry point's name).
    help
        One line for ``reachsafe --help``.
    build
        ``fn(args) -> Study`` from the parsed arguments (the common ones included:
        ``args.accuracy``, hj's preset for ``SolverSettings``).
    add_arguments
        ``fn(parser)`` adding the case's own arguments.
    default_seed
        The seed the case's reported numbers use.
    out_name
        ``fn(args) -> str``, the default folder under ``results/`` (default: the name).
    summary
        ``fn(result) -> str``, the lines printed after a run.

    Examples
    --------
    >>> from reachsafe.plugins import CaseEntry
    >>> entry = CaseEntry("my-case", "my own study", build=lambda args: None)   # build: fn(args) -> Study
    >>> entry.default_seed, entry.folder(None)
    (0, 'my-case')
    """

    name: str
    help: str
    build: Callable
    add_arguments: Callable = lambda parser: None
    default_seed: int = 0
    out_name: Callable | None = None
    summary: Callable | None = None

    def folder(self, args) -> str:
        """The default output folder's name for ``args``."""
        return self.name if self.out_name is None else self.out_name(args)


@dataclasses.dataclass(frozen=True)
class ModelEntry:
    """A grey-box model offered to ``reachsafe identify`` (the ``reachsafe.models`` entry point).

    Attributes
    ----------
    name
        ``--model NAME``.
    make
        ``fn(**params) -> GreyBoxModel`` (``--param NAME=VALUE`` gives the params).
    safe_sets
        optional ``fn(identifier, fit, d_base, d_extended, points) -> dict``: E_spec(d) areas of the
        base and the extended model for the case's spec; where a named effect reads logged signals it also
        gets ``signals=`` {name: a value, or a range (lo, hi)} for ``to_dynamics``.
    figure
        ``fn(report, details) -> Figure``.
    """

    name: str
    make: Callable
    safe_sets: Callable | None = None
    figure: Callable | None = None


def entries(group: str, kind: type, points=None) -> dict:
    """The entries of the entry-point ``group`` by name (``points``: the entry points, default the installed
    packages'), each loaded and checked to be a ``kind`` of that name.

    Raises
    ------
    ReachsafeError
        An entry point that cannot be loaded, is not a ``kind`` or whose name differs from its entry's.

    Examples
    --------
    >>> from reachsafe.plugins import CASES, CaseEntry, entries
    >>> sorted(entries(CASES, CaseEntry))[:2]
    ['lane-keeping', 'quadrotor']
    """
    found = {}
    points = importlib.metadata.entry_points(group=group) if points is None else points
    for point in sorted(points, key=lambda p: p.name):
        try:
            entry = point.load()
        except Exception as err:
            raise ReachsafeError(f"the {group} entry point {point.name!r} ({point.value}) cannot be loaded: "
                                 f"{brief(err)}") from None
        if not isinstance(entry, kind) or entry.name != point.name:
            raise ReachsafeError(f"the {group} entry point {point.name!r} ({point.value}) must name a "
                                 f"{kind.__name__} called {point.name!r}, got {type(entry).__name__}")
        found[point.name] = entry
    return found


def cases() -> dict:
    """Every installed case study: name -> ``CaseEntry``."""
    return entries(CASES, CaseEntry)


def models() -> dict:
    """Every installed grey-box model: name -> ``ModelEntry``."""
    return entries(MODELS, ModelEntry)
