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

import importlib.metadata

from reachsafe.errors import ReachsafeError, brief

CASES = "reachsafe.cases"
MODELS = "reachsafe.models"


def entries(group: str, kind: type, points=None) -> dict:
    """The entries of the entry-point ``group`` by name (``points``: the entry points, default the installed
    packages'), each loaded and checked to be a ``kind`` of that name.

    Raises
    ------
    ReachsafeError
        An entry point that cannot be loaded, is not a ``kind`` or whose name differs from its entry's.

    Examples
    --------
    >>> from reachsafe.study import CaseEntry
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
    from reachsafe.study import CaseEntry
    return entries(CASES, CaseEntry)


def models() -> dict:
    """Every installed grey-box model: name -> ``ModelEntry``."""
    from reachsafe.identification import ModelEntry
    return entries(MODELS, ModelEntry)
