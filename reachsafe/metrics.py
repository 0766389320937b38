"""What ``reachsafe.estimate`` is made of: how a sample is scored (distances), how samples are drawn
(samplers), how many are drawn (sizes), and the usual settings as functions.

- distances: ``SpecDistance`` (SPEC, eqs. (9)-(10)), ``SsmDistance`` (SSM, eq. (7)), or a ``Distance`` of your own;
- samplers: ``IidSampler`` (Algorithm 1) and ``RunningMaxSampler`` (its running-max variant);
- sizes: ``Scenario(eps, beta)``, ``sample_count`` (eq. (13)) and ``eps_for``;
- ``estimate_spec``, ``estimate_ssm``, ``estimate_spec_informative``: ``estimate`` with those settings;
  ``exceedance``: the fresh-sample check of Proposition 3; ``replay``: a witness run again.

Examples
--------
>>> from reachsafe import metrics
>>> metrics.sample_count(0.01, 1e-6), metrics.SsmDistance(feasible_only=True).name
(2964, 'ssm_feasible')
"""

from reachsafe.distances import Distance, SpecDistance, SsmDistance
from reachsafe.metric import (Estimate, IidSampler, RunningMaxSampler, Witness, estimate_spec,
                              estimate_spec_informative, estimate_ssm, exceedance, replay)
from reachsafe.scenario import Scenario, eps_for, sample_count

__all__ = ["Distance", "Estimate", "IidSampler", "RunningMaxSampler", "Scenario", "SpecDistance", "SsmDistance",
           "Witness", "eps_for", "estimate_spec", "estimate_spec_informative", "estimate_ssm", "exceedance",
           "replay", "sample_count"]
