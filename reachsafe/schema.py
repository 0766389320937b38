"""The schema of a study's results: the metrics a study estimates (``METRICS``) and the keys of its
``results.json`` (``StudyJson``, ``RESULT_KEYS``), shared by ``reachsafe.study``, which writes them, and
``reachsafe.report``, which reads them."""

import typing

from reachsafe.distances import SpecDistance, SsmDistance
from reachsafe.metrics import IidSampler, RunningMaxSampler

METRICS = {
    "d_a": ("ssm_d_a", SsmDistance(), IidSampler()),
    "d_a2": ("ssm_d_a2", SsmDistance(feasible_only=True), IidSampler()),
    "d_b": ("spec_d_b", SpecDistance(), IidSampler()),
    "d_b_informative": ("spec_d_b_informative", SpecDistance(), RunningMaxSampler()),
}
"""Metric name -> (timing stage, distance, sampler) of ``reachsafe.estimate``: d^a and d^a2 (SSM, eq. (7)), d^b
(SPEC, Algorithm 1) and its running-max variant."""


class StudyJson(typing.TypedDict, total=False):
    """The schema of a study's ``results.json`` (``StudyResult.to_json``, read by ``reachsafe.report``): the
    study's own keys, then one key per metric (``METRICS``: d_a, d_a2, d_b, d_b_informative) and one per stage
    (its output, under the stage's name)."""

    study: str
    settings: dict
    eps: float
    beta: float
    n_samples: int
    seed: int
    d_f: float
    area: dict
    leak: dict
    contained: dict
    guarantee: dict | None
    area_curve: dict
    shift_check: dict
    counts: dict
    witnesses: list
    falsification: dict
    warnings: list
    timings: dict
    summary: str
    provenance: dict


RESULT_KEYS = frozenset(StudyJson.__annotations__)
"""The keys of results.json that ``run_study`` and the command line write (with the metric names): no stage may
take them."""
