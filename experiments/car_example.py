"""Worked example on a system of your own: a Dubins car (x, y, heading theta, theta periodic) must dodge an
obstacle that crosses its path and be inside a goal box at the end of the horizon; the real car (a black box)
is 15 % faster and steers through a sluggish servo.

    python experiments/car_example.py [--samples N] [--coarse] [--out DIR]

Computes d^a2 and d^b (SPEC) with the real car run sample by sample on two threads, E_spec(0) and
E_spec(d^b) (re-solved: the obstacle inflated and the goal contracted by d), and writes DIR/results.json and
DIR/figure.png (a slice at theta = 0 with the witnesses).
"""

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import hj_reachability as hj
import jax.numpy as jnp
import numpy as np

import reachsafe as rs
from reachsafe.files import prepare_folder, save_figure, write_json
from reachsafe.provenance import Run

H, DT = 40, 0.05
X0 = ((-2.2, -0.5, -np.pi / 4), (-1.4, 0.5, np.pi / 4))
OBSTACLE_START, OBSTACLE_SPEED, OBSTACLE_RADIUS = (-0.6, -1.4), 0.6, 0.4
GOAL = ((-0.6, -0.7), (0.8, 0.7))


class Car(hj.ControlAndDisturbanceAffineDynamics):
    """x' = cos(theta), y' = sin(theta), theta' = 2 u, u in [-1, 1]: the model."""

    def __init__(self):
        super().__init__("max", "min", hj.sets.Box(-jnp.ones(1), jnp.ones(1)), hj.sets.Box(jnp.zeros(1),
                                                                                            jnp.zeros(1)))

    def open_loop_dynamics(self, state, time):
        return jnp.array([jnp.cos(state[2]), jnp.sin(state[2]), 0.0])

    def control_jacobian(self, state, time):
        return jnp.array([[0.0], [0.0], [2.0]])

    def disturbance_jacobian(self, state, time):
        return jnp.zeros((3, 1))


@dataclasses.dataclass(frozen=True)
class ServoCar:
    """The real car: speed 1.15 m/s, steering rate following the command through a first-order servo."""

    speed: float = 1.15
    servo: float = 0.5

    def __call__(self, x0, policy, horizon):
        x, y, theta = (float(v) for v in x0)
        turn, out = 0.0, [(x, y)]
        for t in range(horizon):
            turn += self.servo * (2.0 * float(policy(np.array([x, y, theta]), t)[0]) - turn)
            for _ in range(5):
                x, y = x + DT / 5 * self.speed * np.cos(theta), y + DT / 5 * self.speed * np.sin(theta)
                theta += DT / 5 * turn
            out.append((x, y))
        return np.array(out)


def car_problem(shape):
    model = rs.DiscretizedSystem(Car(), DT, output_dims=(0, 1), substeps=2, periodic=((2, -np.pi, np.pi),))
    obstacle = rs.sets.Moving(rs.sets.Ball(jnp.array(OBSTACLE_START), jnp.asarray(OBSTACLE_RADIUS)),
                         jnp.array([0.0, OBSTACLE_SPEED * DT]))
    goal = rs.sets.Box(jnp.array(GOAL[0]), jnp.array(GOAL[1]))
    spec = rs.Spec.make(H, avoid=obstacle, reach=goal, reach_times=[H])
    grid = rs.GridSpec(lo=(-3.5, -2.5, -np.pi), hi=(3.0, 2.5, np.pi), shape=shape, periodic=(2,),
                       names=("x [m]", "y [m]", "theta [rad]"))
    sets = rs.ModelSafeSets(model, grid, spec, H, X0)
    nominal = rs.OpenLoopUniform(lo=-jnp.ones(1), hi=jnp.ones(1), horizon=H)
    safety_filter = rs.SafetyFilter(tube=sets.tube(0.0), model=model, margin=0.02)
    problem = rs.Problem(model=model, environments=rs.UniformInitialStates(jnp.array(X0[0]), jnp.array(X0[1]), spec),
                         scheme=nominal, feasible_scheme=rs.FilteredNominal(safety_filter, nominal), horizon=H)
    return problem, sets


def main(argv=None) -> int:
    run = Run()
    rs.configure(plotting="Agg")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=2964)
    parser.add_argument("--coarse", action="store_true", help="a coarse grid (for the tests)")
    parser.add_argument("--out", type=Path, default=Path("results") / "car-example")
    args = parser.parse_args(argv)
    out = prepare_folder(args.out)
    start = time.perf_counter()
    problem, sets = car_problem((27, 21, 16) if args.coarse else (53, 41, 32))
    with rs.Workers.threads(2) as workers:
        oracle = rs.oracles.CallableOracle(ServoCar(), executor=workers)
        d_a2 = rs.estimate(problem, oracle, distance=rs.metrics.SsmDistance(feasible_only=True), size=args.samples,
                           seed=0)
        d_b = rs.estimate(problem, oracle, size=args.samples, seed=0)
    areas = {"E_spec_0": sets.area(0.0), "E_spec_d_b": sets.area(d_b.value), "E_spec_d_a2": sets.area(d_a2.value)}
    results = {"n_samples": d_b.n_samples, "eps": d_b.eps, "beta": d_b.beta, "d_a2": d_a2.value, "d_b": d_b.value,
               "area": areas, "system_violations": d_b.system_violations,
               "null_controllers": d_b.null_controllers, "filter_overrides": d_b.filter_overrides,
               "edge_overrides": d_b.edge_overrides, "grid": list(sets.grid_spec.shape),
               "witnesses": d_b.summary(max_witnesses=20)["witnesses"],
               "seconds": round(time.perf_counter() - start, 1), "provenance": run.finish()}
    fig = rs.plot.slice_figure(sets, {"0": 0.0, "d_b": d_b.value}, dims=(0, 1), at=(0.0, 0.0, 0.0),
                          witnesses=[w for w in d_b.witnesses if abs(w.x0[2]) < 0.2],
                          title=f"car: slice at theta = 0; d_b = {d_b.value:.3f}, d_a2 = {d_a2.value:.3f}")
    save_figure(fig, out / "figure.png")
    write_json(out / "results.json", results)
    print(json.dumps({k: results[k] for k in ("n_samples", "d_a2", "d_b", "area", "system_violations",
                                              "seconds")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
