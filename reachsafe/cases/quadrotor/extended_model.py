"""The safe-set area the quadrotor abstraction gains when it is extended by identified effects.

The extended model is the grey-box model's own vector field with the fitted effects
(``reachsafe.identification.dynamics.to_dynamics``): affine in u for every catalog term but the rotor-drag form
without a lag; a command lag is affine in u, a rotor-speed lag in sqrt(u) (the same bang-bang optimum); the
asymmetric lag and the rotor drag without a lag have their Hamiltonian maximised over a grid of commands. An
actuator lag adds the thrust state w and a 3-D grid; thrust decay makes the field time-varying. An effect of a
logged signal (battery voltage, horizontal speed) takes it as a disturbance over the range logged, or fixed at a
value the user gives (``signals``), and the result says which.
"""

import numpy as np

from reachsafe.grids import GridSpec
from reachsafe.identification.dynamics import to_dynamics
from reachsafe.levelset import area_fraction
from reachsafe.safe_sets import ModelSafeSets, solve_concurrently
from reachsafe.systems import DiscretizedSystem

from .dynamics import VerticalQuadrotor
from .study import HORIZON, X0_HI, X0_LO, quadrotor_spec


def safe_set_gain(identifier, fit, d_base: float, d_extended: float, points: int = 81,
                  lag_points: int | None = None, signals: dict | None = None) -> dict:
    """Solve the quadrotor spec of Figures 2-3 (avoid z < 0.5 or z > 2.5 over H = 100 steps) for the base model
    (k, exact ZOH) and the extended one, and report the area of E_spec(0) and E_spec(d) over X0. With a lag the
    extended grid is 3-D (``lag_points`` on the thrust axis [-0.35, 1.35], default about points / 5, at least
    9) and the area is taken on the slice of thrust state nearest the hover command. ``signals``: per logged
    signal a fitted effect reads, a value or a range (lo, hi) (``to_dynamics``)."""
    lag_points = max(9, (points // 5) | 1) if lag_points is None else lag_points
    dt, horizon = 0.01, HORIZON
    spec = quadrotor_spec(horizon)
    grid2 = GridSpec(lo=(0.0, -5.0), hi=(3.0, 6.0), shape=(points, points), names=("z", "v_z"))
    model = identifier.model
    base = ModelSafeSets(VerticalQuadrotor(k=model.k, g=model.g, dt=dt), grid2, spec, horizon, (X0_LO, X0_HI))
    dynamics = to_dynamics(identifier, fit, signals=signals)
    extended_system = DiscretizedSystem(dynamics, dt, output_dims=(0,), substeps=2)
    if dynamics.n > dynamics.n_measured:  # a hidden state (the lag's thrust w)
        grid = GridSpec(lo=(0.0, -5.0, -0.35), hi=(3.0, 6.0, 1.35), shape=(points, points, lag_points),
                        names=("z", "v_z", "w"))
        hover = grid.axes()[2][np.argmin(np.abs(grid.axes()[2] + model.g / model.k))]
        region = ((*X0_LO, hover), (*X0_HI, hover))  # areas are read on this slice
    else:
        grid, region = grid2, (X0_LO, X0_HI)
    extended = ModelSafeSets(extended_system, grid, spec, horizon, region)
    solve_concurrently([(base, 0.0), (base, d_base), (extended, 0.0), (extended, d_extended)])

    def areas(resolver, d):
        masks = {"E_spec_0": resolver.safe_set(0.0), "E_spec_d": resolver.safe_set(d)}
        region_mask = resolver.region
        if resolver.grid_spec.ndim == 3:  # the thrust-state slice nearest hover
            w_axis = resolver.grid_spec.axes()[2]
            j = int(np.argmin(np.abs(w_axis + model.g / model.k)))
            masks = {k: m[:, :, j] for k, m in masks.items()}
            region_mask = region_mask[:, :, j]
        return {"d": d, **{k: area_fraction(m, region_mask) for k, m in masks.items()}}

    read = {name: role for name, role in dynamics.signals.items() if signals and name in signals}
    return {"base": areas(base, d_base), "extended": areas(extended, d_extended),
            "grid": " x ".join(str(s) for s in grid.shape), **({"signals": read} if read else {})}
