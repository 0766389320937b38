"""No effect is named whose fitted coefficients are unphysical or sit at a bound of their search range: such a
fit is reported as rejected, evidence of structure the catalog's forms do not have."""

import numpy as np
import pytest

from reachsafe.cases.quadrotor import CATALOG, VerticalFlight, synthesize_flights
from reachsafe.errors import ReachsafeError
from reachsafe.identification import identify_log, summary
from reachsafe.identification.greybox import Effect


def test_every_catalog_effect_declares_what_its_physics_allows():
    drag = CATALOG["linear_drag"]
    assert drag.implausible([0.2]) is None
    assert "outside the physical range" in drag.implausible([-0.2])
    assert "at a bound" in CATALOG["actuator_lag"].implausible([0.5])
    assert "outside the physical range" in CATALOG["ground_effect"].implausible([-0.3, 0.1, 2.0])
    assert CATALOG["gravity_bias"].implausible([-0.3]) is None  # either sign is physical
    with pytest.raises(ReachsafeError, match="one \\(lo, hi\\) per parameter"):
        Effect("bad", ("a",), ((0.0,),), ((0, 1),), ("1",), lambda *a: 0.0, "x", physical=((0, 1), (0, 1)))


def test_drag_that_pushes_is_not_named_but_reported():
    """Hidden: an acceleration +0.4 v_z (a 'drag' that pushes, which no passive air flow gives). Linear drag
    would fit it with c = -0.4; it is rejected with its reason and the data are called unexplained."""
    log = synthesize_flights(n_flights=24, seed=8, extra_acceleration=lambda z, v, t: 0.4 * v)
    report, _ = identify_log(log, VerticalFlight(k=12.0), n_boot=2)
    assert "linear_drag" not in [e["name"] for e in report.effects]
    rejected = {r["name"]: r for r in report.rejected}
    assert "linear_drag" in rejected and rejected["linear_drag"]["coefficients"]["c"] < 0
    assert "outside the physical range" in rejected["linear_drag"]["reason"]
    assert report.unexplained and "not named: linear_drag" in summary(report)
    for effect in report.effects:
        assert CATALOG[effect["name"]].implausible(list(effect["coefficients"].values())) is None


def test_a_physical_effect_is_still_named():
    log = synthesize_flights(n_flights=24, seed=9, extra_acceleration=lambda z, v, t: -0.4 * v)
    report, _ = identify_log(log, VerticalFlight(k=12.0), n_boot=2)
    assert [e["name"] for e in report.effects] == ["linear_drag"] and report.rejected == []
    assert report.effects[0]["coefficients"]["c"] == pytest.approx(0.4, rel=0.1)
    assert np.isfinite(report.effects[0]["evidence"]["bic_drop"])
