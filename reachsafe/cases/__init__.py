"""Case studies, one package each. Importing this package imports every case package in it, and each
registers itself with ``reachsafe.study.register_case``, so a new package here is a new command."""

import importlib
import pkgutil


def load_all() -> None:
    """Import every case package (their registrations fill ``reachsafe.study.CASES``)."""
    for module in pkgutil.iter_modules(__path__):
        if module.ispkg:
            importlib.import_module(f"{__name__}.{module.name}")
