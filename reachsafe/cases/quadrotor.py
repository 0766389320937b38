"""The quadrotor case study (paper, Section 7.1; Figures 2 and 3).

Vertical flight z' = v_z, v_z' = k u + g, u in [0, 1], T = 0.01 s, H = 100 steps. Environments are initial
states x0 ~ Uniform(X0), X0 = [0.5, 2.5] x [-3, 4]; the failure set is z < 0.5 or z > 2.5. The system has
k_S = 12; the abstraction k_M = 0.9 k_S (conservative) or 1.1 k_S (optimistic). Pi is the whole control
space (SSM samples i.i.d. uniform sequences); U_phi(e) is sampled by filtering an i.i.d. uniform nominal
signal through the model's least-restrictive safety filter, run in feedback on each system's own state.
"""

import dataclasses
import math
import time

import jax.numpy as jnp
import numpy as np
import tqdm

from reachsafe.controllers import FilteredNominal, OpenLoopUniform
from reachsafe.errors import ReachsafeError
from reachsafe.grids import GridSpec
from reachsafe.levelset import area_fraction, contained
from reachsafe.metric import estimate_spec, estimate_spec_informative, estimate_ssm, exceedance, scenario_size
from reachsafe.resolve import Resolver, solve_concurrently
from reachsafe.safety_filter import SafetyFilter
from reachsafe.sampling import Problem, UniformInitialStates
from reachsafe.spec import Box, Complement, Spec
from reachsafe.systems import VerticalQuadrotor

X0_LO, X0_HI = (0.5, -3.0), (2.5, 4.0)
SAFE_Z = (0.5, 2.5)
HORIZON = 100
K_SYSTEM = 12.0
CASES = {"conservative": 0.9, "optimistic": 1.1}
FILTER_MARGIN = 0.01
DEFAULT_GRID = GridSpec(lo=(0.0, -5.0), hi=(3.0, 6.0), shape=(201, 201), names=("z", "v_z"))
DEFAULT_SEED = 2020


def quadrotor_spec(horizon: int = HORIZON) -> Spec:
    """Avoid z < 0.5 or z > 2.5 at every step: A = complement of the box [0.5, 2.5] in the output z."""
    return Spec.make(horizon, avoid=Complement(Box(jnp.array([SAFE_Z[0]]), jnp.array([SAFE_Z[1]]))))


def quadrotor_problem(model: VerticalQuadrotor, resolver: Resolver, feedback: bool = True,
                      margin: float = FILTER_MARGIN) -> Problem:
    """The sampling problem: x0 ~ U(X0), Pi = i.i.d. uniform u in [0, 1], U_phi(e) by the safety filter on
    the model's tube ``resolver.tube(0)``."""
    nominal = OpenLoopUniform(lo=jnp.zeros(1), hi=jnp.ones(1), horizon=resolver.horizon)
    safety_filter = SafetyFilter(tube=resolver.tube(0.0), model=model, margin=margin)
    return Problem(model=model,
                   environments=UniformInitialStates(jnp.array(X0_LO), jnp.array(X0_HI), resolver.spec),
                   scheme=nominal, feasible_scheme=FilteredNominal(safety_filter, nominal),
                   horizon=resolver.horizon, feedback=feedback)


def closed_form_safe_mask(grid_spec: GridSpec, k: float, g: float = -9.8, duration: float = 1.0):
    """Independent reference for the safe set of the double integrator over ``duration`` seconds: falling,
    brake with full thrust (a = k + g) and then hover; rising, coast (a = g) and then hover. Safe iff the
    extreme altitude stays in [0.5, 2.5]. Returns a mask over the grid nodes."""
    if not g < 0 < k + g:
        raise ReachsafeError(f"the closed form needs g < 0 < k + g, got k={k}, g={g}")
    z, v = np.meshgrid(*grid_spec.axes(), indexing="ij")

    def extreme(a):  # extreme altitude while decelerating with a (opposite sign to v) for at most `duration`
        t_stop = np.minimum(-v / a, duration)
        return z + v * t_stop + 0.5 * a * t_stop ** 2

    lowest = np.where(v < 0, extreme(k + g), z)
    highest = np.where(v > 0, extreme(g), z)
    return (lowest >= SAFE_Z[0]) & (highest <= SAFE_Z[1])


def run_case(case: str, grid_spec: GridSpec = DEFAULT_GRID, *, n=None, eps=None, beta=None,
             seed: int = DEFAULT_SEED, feedback: bool = True, progress: bool = False) -> dict:
    """Reproduce Figure 2 (``conservative``) or 3 (``optimistic``): metrics, safe sets, leak and guarantee.

    Returns a dict with the results (JSON-ready, under ``"results"``) and the arrays for the figure."""
    if case not in CASES:
        raise ReachsafeError(f"unknown case {case!r}; choose one of {sorted(CASES)}")
    n, eps, beta = scenario_size(n, eps, beta)
    stages = tqdm.tqdm(total=7, desc=f"quadrotor {case}", disable=not progress, leave=False)
    timings, clock = {}, time.perf_counter()

    def lap(stage):
        nonlocal clock
        now = time.perf_counter()
        timings[stage] = round(now - clock, 3)
        clock = now
        stages.set_postfix_str(stage)
        stages.update()

    system = VerticalQuadrotor(k=K_SYSTEM)
    model = VerticalQuadrotor(k=CASES[case] * K_SYSTEM)
    spec = quadrotor_spec(HORIZON)
    model_sets = Resolver(model, grid_spec, spec, HORIZON, (X0_LO, X0_HI))
    system_sets = Resolver(system, grid_spec, spec, HORIZON, (X0_LO, X0_HI))
    solve_concurrently([(model_sets, 0.0), (system_sets, 0.0)])
    lap("level_sets")

    problem = quadrotor_problem(model, model_sets, feedback)
    d_a = estimate_ssm(problem, system, n=n, seed=seed)
    lap("ssm_d_a")
    d_a2 = estimate_ssm(problem, system, n=n, seed=seed, feasible_only=True)
    lap("ssm_d_a2")
    d_b = estimate_spec(problem, system, n=n, seed=seed)
    lap("spec_d_b")
    d_b_inf = estimate_spec_informative(problem, system, n=n, seed=seed)
    lap("spec_d_b_informative")
    exceed = exceedance(problem, system, d_b.value, n=n, seed=seed + 1)
    lap("guarantee_check")

    distances = {"E_spec_0": 0.0, "E_spec_d_a2": d_a2.value, "E_spec_d_b": d_b.value,
                 "E_spec_d_b_informative": d_b_inf.value}
    for name, d in distances.items():
        if not math.isfinite(d):
            raise ReachsafeError(f"{name}: the distance is not finite ({d}); oracle failures make it unknown")
    solve_concurrently([(model_sets, d) for d in distances.values()])
    masks = {name: model_sets.safe_set(d) for name, d in distances.items()}
    lap("resolve")
    stages.close()
    region = model_sets.region
    masks["E_S"] = system_sets.safe_set(0.0)
    closed_form = closed_form_safe_mask(grid_spec, K_SYSTEM) & region

    def leak(mask):
        return area_fraction(mask & ~masks["E_S"], region)

    results = {
        "case": case, "k_system": K_SYSTEM, "k_model": model.k, "eps": eps, "beta": beta, "n_samples": n,
        "seed": seed, "feedback": feedback, "filter_margin": FILTER_MARGIN, "grid": dataclasses.asdict(grid_spec),
        "d_a": d_a.value, "d_a2": d_a2.value, "d_b": d_b.value, "d_b_informative": d_b_inf.value,
        "area": {name: area_fraction(mask, region) for name, mask in masks.items()},
        "area_E_S_closed_form": area_fraction(closed_form, region),
        "contained": {f"{name}_in_E_S": contained(masks[name], masks["E_S"])
                      for name in ("E_spec_0", "E_spec_d_b", "E_spec_d_a2", "E_spec_d_b_informative")},
        "leak": {name: leak(masks[name]) for name in ("E_spec_0", "E_spec_d_b", "E_spec_d_b_informative")},
        "guarantee": {"fresh_samples": n, "fresh_seed": seed + 1, "exceed_fraction": exceed, "eps": eps},
        "counts": {est.metric: {k: v for k, v in est.summary().items() if k not in ("witnesses", "metric")}
                   for est in (d_a, d_a2, d_b, d_b_inf)},
        "witnesses": d_b.summary(max_witnesses=100)["witnesses"],
        "timings": timings,
    }
    return {"results": results, "grid": grid_spec, "masks": masks,
            "values": {"E_S": np.asarray(system_sets.tube(0.0).values[-1]),
                       **{name: np.asarray(model_sets.tube(d).values[-1]) for name, d in distances.items()}},
            "estimates": {"d_a": d_a, "d_a2": d_a2, "d_b": d_b, "d_b_informative": d_b_inf},
            "problem": problem, "system": system}


def python_simulator(k: float = K_SYSTEM, g: float = -9.8, dt: float = 0.01):
    """The vertical quadrotor as a plain Python/NumPy oracle ``fn(x0, policy, horizon) -> z (H+1, 1)``, the way
    a third-party simulator enters reachsafe (``CallableOracle``); same exact zero-order-hold step."""
    def simulate(x0, policy, horizon):
        z, v = float(x0[0]), float(x0[1])
        out = [z]
        for t in range(horizon):
            a = k * float(policy(np.array([z, v]), t)[0]) + g
            z, v = z + dt * v + 0.5 * dt ** 2 * a, v + dt * a
            out.append(z)
        return np.array(out)[:, None]
    return simulate
