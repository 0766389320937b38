"""The answer does not depend on how the search ran: the order of the catalog's candidates, the order the
flights come in and the values the fits start from change neither the effects named, nor their forms, nor
their coefficients; and before the search stops, every candidate has had a fit to convergence (a screen ranks
the candidates, it never ends the search)."""

import dataclasses

import numpy as np
import pytest

from reachsafe.cases.quadrotor import VerticalFlight, synthesize_flights
from reachsafe.cases.quadrotor.greybox import CATALOG
from reachsafe.identification import EffectSelector, Identifier, TrajectoryData, noise_levels
from reachsafe.identification.selection import Search


@dataclasses.dataclass(frozen=True)
class Restarted(VerticalFlight):
    """The quadrotor with its effects' starting values moved (``starts``: name -> rows)."""

    starts: tuple = ()

    @property
    def catalog(self) -> dict:
        catalog = dict(CATALOG)
        for name, rows in self.starts:
            catalog[name] = dataclasses.replace(catalog[name], initial=rows)
        return catalog


def moved_starts(rng) -> tuple:
    """Every effect's starting rows in a random order, each value moved a random part of the way to a random
    point of its search range."""
    starts = []
    for name, effect in CATALOG.items():
        bounds = np.array(effect.fit_bounds(True), float)
        rows = []
        for row in np.array(effect.initial, float)[rng.permutation(len(effect.initial))]:
            target = rng.uniform(bounds[:, 0], np.minimum(bounds[:, 1], bounds[:, 0] + 0.2 * (bounds[:, 1] -
                                                                                                bounds[:, 0])))
            rows.append(tuple(row + rng.uniform(0.0, 0.3, len(row)) * (target - row)))
        starts.append((name, tuple(rows)))
    return tuple(starts)


def answer(selector) -> dict:
    return {e["name"]: (e.get("form"), e["coefficients"]) for e in selector.report_.effects}


@pytest.fixture(scope="module")
def log():
    return synthesize_flights(n_flights=16, seed=9, lag_tau=0.05, extra_acceleration=lambda z, v, t: -0.3 * v)


@pytest.fixture(scope="module")
def reference(log):
    return answer(EffectSelector(VerticalFlight(12.0)).fit(log))


@pytest.mark.parametrize("seed", [1, 2])
def test_the_answer_does_not_depend_on_the_search_order(log, reference, seed):
    rng = np.random.default_rng(seed)
    model = VerticalFlight(12.0)
    candidates = list(Identifier.of_log(model, log).candidates)
    shuffled = log.subset(rng.permutation(len(log)))
    found = answer(EffectSelector(Restarted(12.0, starts=moved_starts(rng)),
                                  candidates=[candidates[i] for i in rng.permutation(len(candidates))]).fit(shuffled))
    assert set(reference) == {"actuator_lag", "linear_drag"}
    assert {name: form for name, (form, _) in found.items()} == {name: form for name, (form, _) in reference.items()}
    for name, (_, coefficients) in reference.items():
        for p, value in coefficients.items():
            assert found[name][1][p] == pytest.approx(value, rel=1e-3, abs=1e-6), (name, p)


def test_every_candidate_is_converged_before_the_search_stops(log):
    model = VerticalFlight(12.0)
    identifier = Identifier.of_log(model, log, settings=dataclasses.replace(EffectSelector(model).settings,
                                                                             screened=1))
    data = TrajectoryData.of(log.windows(3.0))
    search = Search(identifier, data, noise_levels(log, None).sigma)
    final = search.forward(search.empty)
    made = search.tried
    converged, screened = search.extend(final)  # made when the search stopped: no new fit
    assert search.tried == made
    assert set(converged) == set(screened) == set(identifier.candidates) - set(final.active)
    assert all(f.converged and np.isfinite(f.rss) for f in converged.values())
    assert set(final.active) == {"actuator_lag", "linear_drag"}
