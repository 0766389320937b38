"""The paper's running example (Sections 4 and 6): a linear system with an LQR control scheme."""

from reachsafe.plugins import CaseEntry

from .study import (A, B_MODEL, B_SYSTEM, GAMMA, HORIZON, Q_RANGE, TARGET_RANGE, LQRScheme, TargetEnvironments,
                    TargetSets, running_example_problem, running_example_study, target_environment,
                    terminal_errors, tracking_lqr)

__all__ = ["A", "B_MODEL", "B_SYSTEM", "GAMMA", "HORIZON", "LQRScheme", "Q_RANGE", "TARGET_RANGE",
           "TargetEnvironments", "TargetSets", "running_example_problem", "running_example_study",
           "target_environment", "terminal_errors", "tracking_lqr"]


def _summary(result) -> str:
    a = result.areas
    return (f"running example (N = {result.n_samples}): d_a = {result['d_a']:.3f}, d_b = {result['d_b']:.3f}, "
            f"max tries {result.estimates['d_b'].max_tries}; targets safe: E_spec(d_a) {a['E_spec_d_a']:.3f}, "
            f"E_spec(d_b) {a['E_spec_d_b']:.3f}, system {a['E_S']:.3f}")


def _build(args):
    return running_example_study()


CASE = CaseEntry(name="running-example", help="the paper's LQR running example (Sections 4 and 6)", build=_build,
                 default_seed=0, summary=_summary)
"""The case study, offered to the command line through the ``reachsafe.cases`` entry point."""
