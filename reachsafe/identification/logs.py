"""Measured logs (flights, runs): reading and validating them.

Long format, one row per sample: ``trajectory`` (id), ``t`` (seconds, increasing with a uniform step within
each trajectory; the step is read from the data), state columns and control columns, named by the grey-box
model (the vertical quadrotor: ``z``, ``vz``, ``u`` with u in [0, 1]). CSV or NPZ with the same column names;
names can be mapped. Bad rows are never dropped silently: every problem raises a ``ReachsafeError`` naming
the row and column.
"""

import csv
import dataclasses
from pathlib import Path

import numpy as np

from reachsafe.errors import ReachsafeError

MIN_SAMPLES = 20
"""Shortest trajectory accepted (samples)."""


@dataclasses.dataclass(frozen=True)
class FlightLog:
    """Trajectories of equal step ``dt``: lists of arrays, one entry per trajectory.

    Attributes:
        ids: trajectory ids.
        t: per trajectory (T_i,) times [s].
        x: per trajectory (T_i, n_x) states, in ``state_names`` order.
        u: per trajectory (T_i, n_u) controls.
        dt: the sample step [s].
    """

    ids: tuple
    t: tuple
    x: tuple
    u: tuple
    dt: float
    state_names: tuple
    control_names: tuple

    def subset(self, indices) -> "FlightLog":
        pick = [int(i) for i in indices]
        return dataclasses.replace(self, ids=tuple(self.ids[i] for i in pick), t=tuple(self.t[i] for i in pick),
                                   x=tuple(self.x[i] for i in pick), u=tuple(self.u[i] for i in pick))

    def __len__(self):
        return len(self.ids)

    def to_columns(self) -> dict:
        columns = {"trajectory": np.concatenate([np.full(len(t), i) for i, t in zip(self.ids, self.t)]),
                   "t": np.concatenate(self.t)}
        for j, name in enumerate(self.state_names):
            columns[name] = np.concatenate([x[:, j] for x in self.x])
        for j, name in enumerate(self.control_names):
            columns[name] = np.concatenate([u[:, j] for u in self.u])
        return columns

    def write_csv(self, path) -> None:
        columns = self.to_columns()
        with open(path, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(columns)
            for row in zip(*columns.values()):
                writer.writerow([repr(float(v)) if k != "trajectory" else int(v) for k, v in zip(columns, row)])


def read_log(path, model, column_map=None) -> FlightLog:
    """Read a CSV or NPZ log with the states and controls of the grey-box ``model``. ``column_map`` maps our
    names (``trajectory``, ``t``, states, controls) to the file's column names."""
    path = Path(path)
    state_names, control_names = tuple(model.states), tuple(model.controls)
    names = {n: (column_map or {}).get(n, n) for n in ("trajectory", "t", *state_names, *control_names)}
    try:
        if path.suffix.lower() == ".npz":
            with np.load(path, allow_pickle=False) as data:
                raw = {k: np.asarray(data[k]) for k in data.files}
        else:
            with open(path, newline="") as f:
                reader = csv.reader(f)
                header = next(reader, None)
                if header is None:
                    raise ReachsafeError(f"flight log {str(path)!r} is empty")
                rows = list(reader)
            raw = {}
            for j, name in enumerate(header):
                column = []
                for r, row in enumerate(rows):
                    try:
                        column.append(float(row[j]))
                    except (ValueError, IndexError):
                        raise ReachsafeError(f"flight log {str(path)!r}, row {r + 2}, column {name!r}: "
                                             f"not a number: {row[j] if j < len(row) else ''!r}") from None
                raw[name.strip()] = np.array(column)
    except OSError as err:
        raise ReachsafeError(f"cannot read flight log {str(path)!r}: {err.strerror}") from None
    except ValueError as err:
        if isinstance(err, ReachsafeError):
            raise
        raise ReachsafeError(f"cannot read flight log {str(path)!r}: {err}") from None
    missing = [file_name for file_name in names.values() if file_name not in raw]
    if missing:
        raise ReachsafeError(f"flight log {str(path)!r} lacks column(s) {missing}; it has {sorted(raw)}")
    columns = {ours: np.asarray(raw[theirs], dtype=float) for ours, theirs in names.items()}
    return from_columns(columns, model, source=str(path))


def from_columns(columns: dict, model, source: str = "flight log") -> FlightLog:
    """Validate long-format columns (the states and controls of the grey-box ``model``) and split them into
    trajectories (rows counted from 1 after the header)."""
    state_names, control_names = tuple(model.states), tuple(model.controls)
    control_bounds = tuple(model.control_bounds)
    n = len(columns["t"])
    for name, values in columns.items():
        if len(values) != n:
            raise ReachsafeError(f"{source}: column {name!r} has {len(values)} rows, 't' has {n}")
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise ReachsafeError(f"{source}, row {bad[0] + 2}, column {name!r}: non-finite value "
                                 f"{float(values[bad[0]])!r} ({bad.size} such rows; nothing is dropped silently)")
    for name, (lo, hi) in zip(control_names, control_bounds):
        bad = np.flatnonzero((columns[name] < lo) | (columns[name] > hi))
        if bad.size:
            raise ReachsafeError(f"{source}, row {bad[0] + 2}, column {name!r}: control "
                                 f"{float(columns[name][bad[0]])!r} outside [{lo}, {hi}] ({bad.size} such rows)")
    traj = columns["trajectory"]
    ids, t_list, x_list, u_list, steps = [], [], [], [], []
    for tid in dict.fromkeys(traj.tolist()):
        rows = np.flatnonzero(traj == tid)
        if np.any(np.diff(rows) != 1):
            raise ReachsafeError(f"{source}: the rows of trajectory {tid:g} are not contiguous (row {rows[0] + 2})")
        t = columns["t"][rows]
        if len(t) < MIN_SAMPLES:
            raise ReachsafeError(f"{source}: trajectory {tid:g} has {len(t)} samples; at least {MIN_SAMPLES} needed")
        step = np.diff(t)
        if np.any(step <= 0):
            r = rows[1 + np.flatnonzero(step <= 0)[0]]
            raise ReachsafeError(f"{source}, row {r + 2}, column 't': time does not increase in trajectory {tid:g}")
        dt = np.median(step)
        off = np.flatnonzero(np.abs(step - dt) > 1e-6 * max(dt, 1e-9) + 1e-9)
        if off.size:
            r = rows[1 + off[0]]
            raise ReachsafeError(f"{source}, row {r + 2}, column 't': non-uniform time step {step[off[0]]:g} s in "
                                 f"trajectory {tid:g} (its step is {dt:g} s)")
        ids.append(tid)
        t_list.append(t)
        x_list.append(np.stack([columns[s][rows] for s in state_names], 1))
        u_list.append(np.stack([columns[c][rows] for c in control_names], 1))
        steps.append(dt)
    if not ids:
        raise ReachsafeError(f"{source} has no samples")
    if max(steps) - min(steps) > 1e-6 * max(steps):
        raise ReachsafeError(f"{source}: trajectories have different time steps ({min(steps):g} to {max(steps):g} s)")
    if len(ids) < 2:
        raise ReachsafeError(f"{source}: a single trajectory cannot be split into fit and held-out flights; "
                             "at least 2 are needed")
    return FlightLog(tuple(ids), tuple(t_list), tuple(x_list), tuple(u_list), float(np.mean(steps)),
                     tuple(state_names), tuple(control_names))
