"""Case studies, one package each. Each offers its ``CaseEntry`` (and the quadrotor its grey-box model) through
the entry points of reachsafe's ``pyproject.toml`` (``reachsafe.plugins``); a package of your own can add a
case the same way, without editing reachsafe."""
