"""Benchmarks, measured side by side in one run on this machine.

    python experiments/benchmark.py [--sections 1 2 3 4 5 6] [--sizes 101 201 401] [--out results/benchmark]

Every measurement goes into OUT/results.json with the run's provenance (the documentation's benchmark page is
rendered from it). The size options (``--samples``, ``--flights``, ``--repeats``, ``--executor-samples``,
``--lane-samples``, ``--axis-points``, and ``--candidates``: a smaller catalog for section 4's searches) exist so
that the test suite can run the script small; the reported run uses the defaults.

1. HJ solve time per grid size, compile time separated (first call minus a second, warm call).
2. A re-solve at a new d: its time, and that it compiles nothing.
3. SPEC estimation (optimistic quadrotor, N = 2964, H = 100): vectorised (vmap + lax.scan) against a
   straightforward per-sample Python loop (one draw, one NumPy simulation calling the filter each step, one
   distance per sample); both must give the same d^b. Beside them the floor: the model's and the system's
   rollouts alone under the same drawn controllers, one jit(vmap(lax.scan)) call (``rollout_floor``).
4. Identification from flight logs: 100 flights x 300 samples (closed loop, hidden quadratic drag and lag),
   selection + sandwich intervals + held-out evaluation, without the safe sets; and the identify command, with
   its default (coarse) safe-set stage, on 40 flights, on 10 flights x 60 s at 250 Hz (150,000 samples) and on
   the five real Crazyflie logs of tests/data and on 10 flights x 15 s at 500 Hz with +-10 % clock jitter (75,000
   samples, written with a logger's names and a clock in microseconds); each in a fresh process, with an empty
   and with a warm compilation cache. Then, side by side with the compilation cache warm, identify_log on the 100
   flights in fresh processes that load their traced programs (``reachsafe.programs``) and that trace them (as
   before the stored programs), alternately, three of each, after one unmeasured tracing process (it compiles the
   programs tracing makes, which the compilation cache does not hold yet); and the same against fresh processes
   whose XLA runs every loop as one kernel per operation and step (XLA:CPU's default, which ``configure``
   changes: ``reachsafe.runtime.SMALL_LOOP_BYTES``), and against fresh processes that run one fit at a time
   (``threads=1``: no fits, starts or evaluations at once; the same report).
5. Executors: a CPU-bound pure-Python black box (the quadrotor plus about 50 ms of GIL-holding work per
   sample), SPEC with N = 64, on 1 and 2 threads and on a Dask LocalCluster of 1 and 2 single-threaded worker
   processes (clusters started and warmed up before timing); all give the same d^b.
6. Lane keeping in pybullet (``--sections 6``): one scenario's cost by stage (physics, rendering, perception,
   controller) for each perception, the lateral trajectory's sensitivity to the physics step, and SPEC with
   N = 40 on a Dask LocalCluster of 1 and 2 workers (same d_i), extrapolated to N = 2964.
7. Decomposed level sets: the 6-D near-hover quadrotor in a box room from its three 2-D solves
   (``reachsafe.decomposition``), against the direct 4-D solve of two of its axes (x, z) on the product of the
   same per-axis grids: time (first call and a re-solve at a new d), the memory of the value tubes (values and
   gradients) and how many nodes of X0 the two kernels class differently. A direct 6-D solve is not run; its
   tubes' size is the product grid's, counted.
"""

import argparse
import dataclasses
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

import reachsafe as rs
from reachsafe.cases import quadrotor as q
from reachsafe.files import prepare_folder, write_json
from reachsafe.provenance import Run


def spec_loop(problem, simulate, n, seed):
    """Algorithm 1 one sample at a time, the way one would write it without vectorisation."""
    d_max = 0.0
    for i in range(n):
        draws = rs.sampling.draw(problem, seed, np.array([i]))
        if not bool(draws.accepted[0]):
            continue
        policy = rs.oracles.Policy(problem.candidates, jax_tree_first(draws.params), 0.0)
        y_system = simulate(np.asarray(draws.envs.x0[0]), policy, problem.horizon)
        spec = jax_tree_first(draws.envs.spec)
        d_max = max(d_max, float(rs.spec.spec_distance(spec, draws.model_outputs[0], y_system)))
    return d_max


def rollout_floor(problem, system, n: int, seed: int, repeats: int = 5) -> float:
    """The least SPEC's N samples can cost: the model's and the system's closed loops under the controllers SPEC
    draws for them (drawn before the clock starts), one ``jit(vmap(lax.scan))`` call, with no rejection, no
    distance and no bookkeeping. The median of ``repeats`` warm calls, in seconds."""
    from reachsafe.systems import rollout

    draws = rs.sampling.draw(problem, seed, np.arange(n))
    scheme, model, horizon = problem.candidates, problem.model, problem.horizon

    @jax.jit
    def both(params, x0s):
        def one(p, x0):
            policy = lambda x, t: scheme.control(p, x, t, 0.0)  # noqa: E731
            return (jax.vmap(model.output)(rollout(model, policy, x0, horizon)[0]),
                    jax.vmap(system.output)(rollout(system, policy, x0, horizon)[0]))
        return jax.vmap(one)(params, x0s)

    jax.block_until_ready(both(draws.params, draws.envs.x0))  # compiles
    return float(np.median([timed(lambda: jax.block_until_ready(both(draws.params, draws.envs.x0)))[1]
                            for _ in range(repeats)]))


def jax_tree_first(tree):
    return jax.tree_util.tree_map(lambda leaf: leaf[0], tree)


IDENTIFY = """
import sys, tempfile, time
from pathlib import Path
import numpy as np
from reachsafe import cli, configure
from reachsafe.cases.quadrotor import VerticalFlight, synthesize_flights
from reachsafe.identification import identify_log
configure()
drag = lambda z, v, t: -0.1 * v * np.abs(v)
flights, candidates = int(sys.argv[2]), sys.argv[3:] or None
named = ["--candidates", *candidates] if candidates else []
log = synthesize_flights(n_flights=flights, duration=3.0, seed=0, lag_tau=0.05, extra_acceleration=drag)
start = time.perf_counter()
report, _ = identify_log(log, VerticalFlight(12.0), candidates=candidates)
seconds = time.perf_counter() - start
folder = Path(tempfile.mkdtemp())
synthesize_flights(n_flights=max(2, flights * 2 // 5), seed=21, lag_tau=0.05,
                   extra_acceleration=drag).write_csv(folder / "flights.csv")
start = time.perf_counter()
cli.main(["identify", str(folder / "flights.csv"), "--saturated", "use", "--out", str(folder / "out"), "--quiet",
          *named])
command = time.perf_counter() - start
synthesize_flights(n_flights=max(2, flights // 10), duration=60.0 * min(1.0, flights / 100), dt=0.004, seed=22,
                   lag_tau=0.05, extra_acceleration=drag).write_csv(folder / "long.csv")
start = time.perf_counter()
cli.main(["identify", str(folder / "long.csv"), "--saturated", "use", "--out", str(folder / "long"), "--quiet", *named])
long = time.perf_counter() - start
real = sorted(Path(sys.argv[1]).glob("log*.csv"))[:max(1, min(5, flights // 20))]  # all five at full size
start = time.perf_counter()
cli.main(["identify", *map(str, real), "--column", "t=t_s", "--column", "z=z_m", "--column", "vz=vz_mps",
          "--control", "u = thrust_cmd_N * R33 / 0.6", "--keep", "airborne == 1 and z_m > 0.047",
          "--param", "k=16.304", "--param", "g=-9.81", "--out", str(folder / "real"), "--quiet", *named])
crazyflie = time.perf_counter() - start
sys.path.insert(0, str(Path(sys.argv[1]).parents[2] / "experiments"))
from logger_500hz import COLUMNS, write_log
samples = write_log(folder / "fast.csv", max(2, flights // 10), 15.0 * min(1.0, flights / 100))
start = time.perf_counter()
cli.main(["identify", str(folder / "fast.csv"), *COLUMNS, "--out", str(folder / "fast"), "--quiet", *named])
jittered = time.perf_counter() - start
print(seconds, report.fits_tried, ",".join(e["name"] for e in report.effects) or "-", command, long, crazyflie,
      jittered, samples)
"""


TRACED_OR_STORED = """
import sys, time
import numpy as np
from reachsafe import configure
from reachsafe.cases.quadrotor import VerticalFlight, synthesize_flights
from reachsafe.identification import identify_log
configure(store_programs=sys.argv[1] != "traced")
drag = lambda z, v, t: -0.1 * v * np.abs(v)
log = synthesize_flights(n_flights=int(sys.argv[2]), duration=3.0, seed=0, lag_tau=0.05, extra_acceleration=drag)
start = time.perf_counter()
report, _ = identify_log(log, VerticalFlight(12.0), candidates=sys.argv[3:] or None,
                         **({"threads": 1} if sys.argv[1] == "one-thread" else {}))
print(time.perf_counter() - start, ",".join(e["name"] for e in report.effects) or "-")
"""
PER_OPERATION = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=0"
"""XLA:CPU's own default: every loop runs one kernel per operation and step (``reachsafe.runtime``)."""
REAL_LOGS = Path(__file__).resolve().parent.parent / "tests" / "data" / "crazyswarm2-tools"


def identification(flights: int, repeats: int, candidates=None) -> dict:
    """Each measurement in a fresh process, first with an empty compilation cache (a first run) and then with
    the cache it left (every later run); ``candidates``: the catalog effects each may name (default all)."""
    print("\n4. identification (hidden quadratic drag and a 50 ms lag, closed-loop logs):")
    result = {"flights": flights, "samples_per_flight": 300, "repeats": repeats, "candidates": candidates}
    named = list(candidates or ())
    with tempfile.TemporaryDirectory() as cache:
        for key, label in (("empty_cache", "empty compilation cache (first run)"),
                           ("warm_cache", "compilation cache warm (later runs)")):
            out = subprocess.run([sys.executable, "-c", IDENTIFY, str(REAL_LOGS), str(flights), *named],
                                 env={**os.environ, "REACHSAFE_JAX_CACHE": cache},
                                 capture_output=True, text=True, check=True).stdout.split()
            seconds, fits, names, command, long, real, fast = float(out[0]), out[1], out[2], *map(float, out[3:7])
            result[key] = {"identify_log": seconds, "fits": int(fits),
                           "named": names.split(",") if names != "-" else [],
                           "command_40_flights": command, "command_150000_samples": long,
                           "command_real_logs": real, "command_500hz_jittered": fast}
            result["samples_500hz"] = int(out[7])
            print(f"   {label}: identify_log on {flights} flights x 300 samples {seconds:.1f} s ({fits} fits, named "
                  f"{names}); `reachsafe identify` (coarse safe sets) on 40 flights {command:.1f} s, on 10 "
                  f"flights x 60 s at 250 Hz {long:.1f} s, on the five real Crazyflie logs {real:.1f} s, on 10 "
                  f"flights x 15 s at 500 Hz with 10 % jitter ({out[7]} samples, the logger's names) {fast:.1f} s")
        modes = {"stored": {}, "traced": {}, "per-operation": {"XLA_FLAGS": PER_OPERATION}, "one-thread": {}}
        times, names = {mode: [] for mode in modes}, set()
        for repeat in range(repeats + 1):  # the first round of the other modes compiles what stored did not
            for mode in modes if repeat else ("traced", "per-operation"):  # one-thread loads what stored does
                out = subprocess.run([sys.executable, "-c", TRACED_OR_STORED, mode, str(flights), *named],
                                     env={**os.environ, "REACHSAFE_JAX_CACHE": cache, **modes[mode]},
                                     capture_output=True, text=True, check=True).stdout.split()
                if repeat:
                    times[mode].append(float(out[0]))
                names.add(out[1])
        median = {mode: float(np.median(t)) for mode, t in times.items()}
        result["side_by_side"] = {"named": sorted(names), "times": times, "median": median}
        runs = {mode: ", ".join(f"{t:.1f}" for t in times[mode]) for mode in modes}
        print(f"   compilation cache warm, identify_log on the {flights} flights, median of {repeats} fresh processes "
              f"each (named {' / '.join(sorted(names))}):\n"
              f"     traced programs loaded {median['stored']:.1f} s ({runs['stored']}), traced again "
              f"{median['traced']:.1f} s ({runs['traced']}): {median['stored'] / median['traced']:.2f}x\n"
              f"     small loops compiled whole {median['stored']:.1f} s, one kernel per operation "
              f"{median['per-operation']:.1f} s ({runs['per-operation']}): "
              f"{median['stored'] / median['per-operation']:.2f}x\n"
              f"     two fits at a time {median['stored']:.1f} s, one at a time {median['one-thread']:.1f} s "
              f"({runs['one-thread']}): {median['stored'] / median['one-thread']:.2f}x")
    return result


@dataclasses.dataclass(frozen=True)
class BusyQuadrotor:
    """The Python quadrotor plus ``loops`` iterations of pure-Python arithmetic per sample (holds the GIL)."""

    loops: int

    def __call__(self, x0, policy, horizon):
        total = 0
        for i in range(self.loops):
            total += i * i % 7
        return q.PythonQuadrotor(12.0)(x0, policy, horizon)


def executors(problem, seed, n: int) -> dict:
    start, loops = time.perf_counter(), 2_000_000
    BusyQuadrotor(loops)(np.zeros(2), lambda x, t: np.zeros(1), 0)
    loops = int(loops * 0.05 / (time.perf_counter() - start))  # about 50 ms of work
    busy = BusyQuadrotor(loops)
    print(f"\n5. executors: CPU-bound Python oracle (~50 ms per sample + 100 policy calls), SPEC with N = {n}")
    rows, values = [], set()
    for label, make in (("1 thread", lambda: rs.Workers.threads(1)), ("2 threads", lambda: rs.Workers.threads(2)),
                        ("Dask, 1 worker process", lambda: rs.Workers.local_cluster(1)),
                        ("Dask, 2 worker processes", lambda: rs.Workers.local_cluster(2))):
        with make() as workers:
            oracle = rs.oracles.CallableOracle(busy, executor=workers)
            rs.estimate(problem, oracle, size=n, seed=seed + 1)  # warm-up: imports, compilation on every worker
            estimate, seconds = timed(lambda: rs.estimate(problem, oracle, size=n, seed=seed))
        values.add(estimate.value)
        rows.append((label, seconds))
    assert len(values) == 1, values
    for label, seconds in rows:
        print(f"   {label:<26} {seconds:6.2f} s")
    d_b = values.pop()
    print(f"   threads 2/1: {rows[1][1] / rows[0][1]:.2f}x the time; Dask 2/1: {rows[3][1] / rows[2][1]:.2f}x "
          f"(same d_b = {d_b:.4f} on every executor)")
    return {"n": n, "seconds": dict(rows), "d_b": d_b}


def lane_keeping(n: int, seed=72) -> dict:
    from reachsafe.cases import lane_keeping as lk
    from reachsafe.cases.lane_keeping.simulator import STAGES

    problem = lk.lane_problem()
    policy = rs.oracles.Policy(problem.scheme, np.zeros(0), 0.0)
    scenes = max(2, n // 2)
    draws = rs.sampling.draw(problem, seed, np.arange(scenes))
    x0s = np.asarray(draws.envs.x0)
    scenarios = [{k: float(np.asarray(v)[i]) for k, v in draws.envs.params.items()} for i in range(scenes)]
    print(f"\n6. lane keeping, one scenario (H = 200 control steps, 6 s), mean of {scenes}, seconds by stage")
    result = {"scenarios": scenes, "stages": {}}
    print(f"   {'perception':<13}" + "".join(f"{s:>11}" for s in STAGES) + f"{'total':>9}")
    for perception in ("baseline", "fixed", "ground-truth"):
        simulator = lk.LaneSimulator(perception)
        state = simulator.open()
        simulator.trace(state, x0s[0], policy, problem.horizon, **scenarios[0])  # warm-up: compilation
        traces = [simulator.trace(state, x0s[i], policy, problem.horizon, **scenarios[i]) for i in range(scenes)]
        state[0].close()
        means = [float(np.mean([t.seconds[s] for t in traces])) for s in STAGES]
        result["stages"][perception] = dict(zip(STAGES, means))
        print(f"   {perception:<13}" + "".join(f"{m:>11.3f}" for m in means) + f"{sum(means):>9.3f}")
    runs = {}
    for substeps in (3, 4, 8, 16):
        simulator = lk.LaneSimulator("ground-truth", physics_substeps=substeps)
        state = simulator.open()
        runs[substeps] = [simulator.run(state, x0s[i], policy, problem.horizon, **scenarios[i])
                          for i in range(min(5, scenes))]
        state[0].close()
    hz = {k: k / problem.model.dt for k in runs}
    differences = {hz[k]: float(max(np.abs(a[:, 0] - b[:, 0]).max() for a, b in zip(runs[k], runs[16])))
                   for k in (3, 4, 8)}
    print(f"   physics step sensitivity, largest lateral difference to {hz[16]:.0f} Hz over {len(runs[16])} "
          "scenarios: " + ", ".join(f"{h:.0f} Hz {m:.3f} m" for h, m in differences.items()))
    result["physics_step"] = {"reference_hz": hz[16], "largest_lateral_difference": differences}
    rows, values = [], []
    for size in (1, 2):
        with rs.Workers.local_cluster(size) as workers:
            oracle = rs.oracles.CallableOracle(lk.LaneSimulator("baseline"), executor=workers)
            rs.estimate(problem, oracle, size=2 * size, seed=seed + 1)  # warm-up: imports on every worker
            estimate, seconds = timed(lambda: rs.estimate(problem, oracle, size=n, seed=seed))
        values.append(estimate.distances)
        rows.append(seconds)
    assert np.array_equal(values[0], values[1])
    print(f"   SPEC with the camera, N = {n}: Dask 1 worker {rows[0]:.1f} s, 2 workers {rows[1]:.1f} s "
          f"({rows[1] / rows[0]:.2f}x the time, same d_i); N = 2964 at that rate: {rows[1] / n * 2964 / 60:.1f} min "
          "per perception")
    result["spec"] = {"n": n, "seconds": {"1 worker": rows[0], "2 workers": rows[1]}}
    return result


def timed(fn):
    start = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - start


def main(argv=None):
    run = Run()
    rs.configure(plotting="Agg")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[101, 201, 401])
    parser.add_argument("--samples", type=int, default=2964, help="N of section 3")
    parser.add_argument("--sections", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6, 7])
    parser.add_argument("--flights", type=int, default=100, help="flights of 300 samples in section 4")
    parser.add_argument("--repeats", type=int, default=3, help="fresh processes per mode in section 4")
    parser.add_argument("--candidates", nargs="+", metavar="EFFECT",
                        help="the catalog effects section 4's identifications may name (default all)")
    parser.add_argument("--executor-samples", type=int, default=64, help="N of section 5")
    parser.add_argument("--lane-samples", type=int, default=40, help="N of section 6's SPEC")
    parser.add_argument("--axis-points", type=int, default=21, help="nodes per dimension of section 7's grids")
    parser.add_argument("--out", type=Path, default=Path("results") / "benchmark")
    args = parser.parse_args(argv)
    out = prepare_folder(args.out)
    print(f"machine: {platform.processor() or platform.machine()}, {platform.system()}, "
          f"python {platform.python_version()}")
    results = {"sections": sorted(args.sections)}
    if 6 in args.sections:
        results["lane_keeping"] = lane_keeping(args.lane_samples)
    if 4 in args.sections:
        results["identification"] = identification(args.flights, args.repeats, args.candidates)
    if set(args.sections) & {1, 2, 3, 5}:
        results.update(level_sets_and_estimates(args))
    if 7 in args.sections:
        results["decomposition"] = decomposition(args.axis_points)
    write_json(out / "results.json", {**results, "provenance": run.finish()})


def decomposition(points: int, horizon: int = 50) -> dict:
    """Section 7: the 6-D near-hover quadrotor's safe sets from three 2-D solves against a direct 4-D solve of
    its (x, z) axes on the product of the same grids."""
    from reachsafe.cases.quadrotor.near_hover import ROOM, near_hover_quadrotor
    from reachsafe.decomposition import DecomposedSafeSets, ProductSystem, direct_sets, keep_in
    from reachsafe.levelset import area_fraction

    def tube_bytes(tubes):
        return int(sum(t.values.nbytes + t.gradients.nbytes for t in tubes))

    axis = rs.GridSpec(lo=(-0.5, -5.0), hi=(4.5, 5.0), shape=(points, points))
    region = ((0.6, -3.0) * 3, (3.4, 3.0) * 3)
    quadrotor = near_hover_quadrotor()
    print(f"\n7. decomposed level sets, {points} nodes per dimension, H = {horizon}")
    six = DecomposedSafeSets(quadrotor, [axis] * 3, ROOM, horizon, region)
    _, first = timed(lambda: six.area(0.0))
    _, warm = timed(lambda: six.area(0.1))
    x_and_z = ProductSystem((quadrotor.parts[0], quadrotor.parts[2]), (2, 2))
    square = ((ROOM[0][0], ROOM[0][2]), (ROOM[1][0], ROOM[1][2]))
    four = DecomposedSafeSets(x_and_z, [axis] * 2, square, horizon, (region[0][:2] + region[0][4:],
                                                                     region[1][:2] + region[1][4:]))
    direct = direct_sets(four, keep_in(*square, horizon))
    _, direct_first = timed(lambda: direct.tube(0.0))
    _, direct_warm = timed(lambda: direct.tube(0.1))
    differs = area_fraction(four.safe_set(0.0) != direct.safe_set(0.0), four.region)
    slices = horizon + 1
    results = {
        "points": points, "horizon": horizon, "area_6d": six.area(0.0),
        "decomposed_6d": {"first": first, "warm": warm, "nodes": 3 * points ** 2,
                          "bytes": tube_bytes(t for piece in six.tubes(0.0) for t in piece)},
        "direct_4d": {"first": direct_first, "warm": direct_warm, "bytes": tube_bytes([direct.tube(0.0)]),
                      "nodes": points ** 4},
        "direct_6d_bytes": points ** 6 * slices * (1 + 6) * 8,
        "membership_differs_4d": differs,
    }
    print(f"   decomposed 6-D: {first:.2f} s first call, {warm:.2f} s re-solve, "
          f"{results['decomposed_6d']['bytes'] / 2 ** 20:.1f} MiB of tubes")
    print(f"   direct 4-D (x, z): {direct_first:.2f} s first call, {direct_warm:.2f} s re-solve, "
          f"{results['direct_4d']['bytes'] / 2 ** 20:.0f} MiB; membership differs on {differs:.2%} of X0")
    print(f"   a direct 6-D tube would hold {results['direct_6d_bytes'] / 2 ** 30:.0f} GiB")
    return results


def level_sets_and_estimates(args) -> dict:
    """Sections 1, 2, 3 and 5 (they share the level sets)."""
    system, model = q.VerticalQuadrotor(k=12.0), q.VerticalQuadrotor(k=13.2)
    reference = 201 if 201 in args.sizes or max(args.sizes) >= 201 else max(args.sizes)
    print("\n1. HJ solve of the optimistic model, H = 100 slices")
    print(f"   {'grid':>9} {'first call [s]':>15} {'warm [s]':>9} {'compile [s]':>12}")
    resolvers, results = {}, {"hj_solve": []}
    for size in sorted(set(args.sizes) | {reference}):
        grid = rs.GridSpec(lo=(0.0, -5.0), hi=(3.0, 6.0), shape=(size, size))
        resolvers[size] = rs.ModelSafeSets(model, grid, q.quadrotor_spec(), q.HORIZON, (q.X0_LO, q.X0_HI))
        _, first = timed(lambda: resolvers[size].tube(0.0))
        _, second = timed(lambda: resolvers[size].tube(0.05))
        results["hj_solve"].append({"grid": size, "first": first, "warm": second, "compile": first - second})
        print(f"   {size:>4}x{size:<4} {first:>15.2f} {second:>9.2f} {first - second:>12.2f}")

    sets = resolvers[reference]
    before = rs.levelset.solver_compilations()
    _, resolve = timed(lambda: sets.tube(0.123))
    compilations = rs.levelset.solver_compilations() - before
    results["resolve"] = {"grid": reference, "seconds": resolve, "new_compilations": compilations}
    print(f"\n2. re-solve at a new d on {reference}x{reference}: {resolve:.2f} s, new compilations: {compilations}")

    problem = q.quadrotor_problem(model, sets)
    n, seed = args.samples, q.DEFAULT_SEED
    if 3 in args.sections:
        _, cold = timed(lambda: rs.estimate(problem, system, size=n, seed=seed))
        warm_runs = [timed(lambda: rs.estimate(problem, system, size=n, seed=seed)) for _ in range(5)]
        vectorised, warm = warm_runs[0][0], float(np.median([seconds for _, seconds in warm_runs]))
        looped, loop_time = timed(lambda: spec_loop(problem, q.PythonQuadrotor(12.0), n, seed))
        assert looped == vectorised.value, (looped, vectorised.value)
        floor = rollout_floor(problem, system, n, seed)
        results["spec"] = {"n": n, "grid": reference, "d_b": vectorised.value, "vectorised_warm": warm,
                           "vectorised_first": cold, "python_loop": loop_time, "rollout_floor": floor,
                           "vectorised_over_floor": warm / floor}
        print(f"\n3. SPEC, N = {n}, H = {q.HORIZON}, {reference}x{reference} tube: d_b = {vectorised.value:.4f} on "
              "both paths")
        print(f"   vectorised: {warm:.3f} s warm, the median of 5 ({cold:.2f} s first call, with compile)")
        print(f"   per-sample Python loop: {loop_time:.1f} s  ->  {loop_time / warm:.0f}x faster vectorised")
        print(f"   floor, the model's and the system's rollouts alone under the same controllers: {floor:.3f} s  ->  "
              f"SPEC takes {warm / floor:.2f}x the floor")
    if 5 in args.sections:
        results["executors"] = executors(problem, seed, args.executor_samples)
    return results


if __name__ == "__main__":
    main()
