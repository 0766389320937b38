"""The near-hover quadrotor's horizontal axes from flight logs: hidden effects named in synthetic logs, a report
on the shared NanoBench flights, and the extended axis as a part of the 6-D decomposed safe sets."""

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import reachsafe as rs
from reachsafe import cli
from reachsafe.cases.quadrotor import HorizontalFlight, VerticalQuadrotor, synthesize_horizontal_flights
from reachsafe.cases.quadrotor.near_hover import ROOM, HorizontalAxis
from reachsafe.decomposition import DecomposedSafeSets, ProductSystem
from reachsafe.identification import EffectSelector
from reachsafe.identification.dynamics import to_dynamics

NANOBENCH = Path(__file__).parent / "data" / "nanobench"


def selected(log):
    selector = EffectSelector(HorizontalFlight())
    selector.fit(log)
    report = selector.report_
    return selector, report, {e["name"]: e for e in report.effects}


@pytest.mark.parametrize("truth, named", [
    ({"linear_drag": 0.4, "lag_tau": 0.08}, {"linear_drag": ("c", 0.4), "attitude_lag": ("tau", 0.08)}),
    ({"attitude_gain": -0.15, "quadratic_drag": 0.5, "seed": 4},
     {"attitude_gain": ("delta", -0.15), "quadratic_drag": ("c", 0.5)}),
], ids=["drag-and-lag", "gain-and-quadratic-drag"])
def test_hidden_horizontal_effects_are_named_with_their_values(truth, named):
    """Closed-loop logs of one axis with two hidden effects: exactly those are named, each 95 % interval holds
    the true value, and the extended model predicts the held-out flights better."""
    log = synthesize_horizontal_flights(n_flights=24, **{"seed": 2, **truth})
    _, report, effects = selected(log)
    assert set(effects) == set(named), list(effects)
    for name, (param, value) in named.items():
        lo, hi = effects[name]["ci95"][param]
        assert lo <= value <= hi, (name, lo, hi)
    assert not report.unexplained and report.gain["multi_step_rmse"] > 0.5


def test_an_axis_as_modelled_names_nothing():
    log = synthesize_horizontal_flights(n_flights=24, seed=3)
    _, report, effects = selected(log)
    assert effects == {} and not report.unexplained


def test_the_shared_nanobench_flights_give_a_horizontal_report(tmp_path, capsys):
    """The x axis of two NanoBench helices, the measured pitch as the tilt: a report that names physical
    effects (drag with a positive coefficient), predicts the held-out flight better, and says whether the
    held-out flight respects d."""
    out = tmp_path / "x"
    files = [str(NANOBENCH / f"B5_helix_slow_rep{r}.csv") for r in (1, 2)]
    assert cli.main(["identify", *files, "--model", "quadrotor-horizontal", "--column", "p=px", "--column", "v=vx",
                     "--control", "w = tan(pitch)", "--keep", "pz > 0.25", "--safe-sets", "off",
                     "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["model"] == "quadrotor-horizontal"
    effects = {e["name"]: e for e in report["effects"]}
    assert "linear_drag" in effects and effects["linear_drag"]["ci95"]["c"][0] > 0
    assert report["gain"]["multi_step_rmse"] > 0.3
    assert report["certificate"]["verdict"] in ("respected", "exceeded", "undecided")
    assert "certificate: d = " in capsys.readouterr().out


def test_the_extended_axis_is_a_part_of_the_6d_safe_sets():
    """An identified horizontal drag, as level-set dynamics, replaces the base x and y axes of the near-hover
    quadrotor: the decomposed 6-D kernel grows (drag helps braking before a wall), and the filter on the
    extended model keeps a rollout in the room."""
    log = synthesize_horizontal_flights(n_flights=24, seed=2, linear_drag=0.8)
    selector, _, effects = selected(log)
    assert set(effects) == {"linear_drag"}
    dynamics = to_dynamics(selector.identifier_, selector.fit_)
    extended = rs.DiscretizedSystem(dynamics, 0.01, output_dims=(0,), substeps=2)
    axis = rs.GridSpec(lo=(-0.5, -5.0), hi=(4.5, 5.0), shape=(31, 31))
    region = ((0.6, -3.0) * 3, (3.4, 3.0) * 3)
    sets = {}
    for name, part in (("base", HorizontalAxis(9.81, np.pi / 4)), ("extended", extended)):
        system = ProductSystem((part, part, VerticalQuadrotor(k=12.0, g=-9.81)), (2, 2, 2))
        sets[name] = DecomposedSafeSets(system, [axis] * 3, ROOM, 100, region)
    assert sets["extended"].area(0.0) > sets["base"].area(0.0)
    safety_filter = sets["extended"].safety_filter()
    x = jnp.array([1.2, -2.0, 2.0, 0.0, 2.0, 0.0])
    assert bool(safety_filter.safe_at_start(x))
    xs, _ = rs.systems.rollout(sets["extended"].system, lambda x, t: safety_filter(x, t, jnp.array([-1.0, 0.0, 0.8])),
                               x, 100)
    ys = np.asarray(xs)[:, [0, 2, 4]]
    assert np.all((ys >= np.array(ROOM[0])) & (ys <= np.array(ROOM[1])))
