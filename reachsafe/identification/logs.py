"""Measured logs (flights, runs): reading and validating them.

Long format, one row per sample: ``trajectory`` (id), ``t`` (seconds, increasing with a uniform step within
each trajectory; the step is read from the data), state columns and control columns, named by the grey-box
model (the vertical quadrotor: ``z``, ``vz``, ``u`` with u in [0, 1]). CSV or NPZ with the same column names;
names can be mapped. Bad rows are never dropped silently: every problem raises a ``ReachsafeError`` naming
the row and column.
"""

import csv
import dataclasses
import io
import zipfile
from pathlib import Path

import numpy as np

from reachsafe.errors import ReachsafeError, shown

MIN_SAMPLES = 40
"""Shortest trajectory accepted (samples): a held-out window needs its 20-sample prefix and as many after it."""


@dataclasses.dataclass(frozen=True)
class FlightLog:
    """Trajectories of equal step ``dt``: lists of arrays, one entry per trajectory.

    Attributes:
        ids: trajectory ids.
        t: per trajectory (T_i,) times [s].
        x: per trajectory (T_i, n_x) states, in ``state_names`` order.
        u: per trajectory (T_i, n_u) controls.
        dt: the sample step [s].
        excluded: per trajectory (T_i,) rows left out (glitches), or None.
    """

    ids: tuple
    t: tuple
    x: tuple
    u: tuple
    dt: float
    state_names: tuple
    control_names: tuple
    excluded: tuple | None = None
    """Per trajectory (T_i,) rows left out of fits and evaluation (glitches), or None."""

    def subset(self, indices) -> "FlightLog":
        pick = [int(i) for i in indices]
        return dataclasses.replace(self, ids=tuple(self.ids[i] for i in pick), t=tuple(self.t[i] for i in pick),
                                   x=tuple(self.x[i] for i in pick), u=tuple(self.u[i] for i in pick),
                                   excluded=None if self.excluded is None else tuple(self.excluded[i] for i in pick))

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


def _read_csv(path: Path) -> dict:
    """Columns of a CSV file as float arrays; every malformed line is an error naming it."""
    data = path.read_bytes()
    if b"\0" in data:
        raise ReachsafeError(f"flight log {str(path)!r} is not a text CSV file (it contains binary data)")
    try:
        text = data.decode("utf-8-sig")  # a byte-order mark is not part of the first column's name
    except UnicodeDecodeError as err:
        raise ReachsafeError(f"flight log {str(path)!r} is not UTF-8 text (byte {err.start} cannot be decoded)") \
            from None
    rows = list(csv.reader(io.StringIO(text, newline="")))
    while rows and not rows[-1]:
        rows.pop()  # trailing blank lines carry no data
    if not rows:
        raise ReachsafeError(f"flight log {str(path)!r} is empty")
    header = [name.strip() for name in rows[0]]
    seen = set()
    for name in header:
        if not name:
            raise ReachsafeError(f"flight log {str(path)!r}: the header has an empty column name")
        if name in seen:
            raise ReachsafeError(f"flight log {str(path)!r}: the header names column {shown(name)} twice")
        seen.add(name)
    values = np.empty((len(rows) - 1, len(header)))
    for r, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise ReachsafeError(f"flight log {str(path)!r}, row {r}: {len(row)} fields, the header has "
                                 f"{len(header)}")
        for j, field in enumerate(row):
            try:
                values[r - 2, j] = float(field)
            except ValueError:
                raise ReachsafeError(f"flight log {str(path)!r}, row {r}, column {shown(header[j])}: not a number: "
                                     f"{shown(field)}") from None
    return {name: values[:, j] for j, name in enumerate(header)}


def _read_npz(path: Path) -> dict:
    """Columns of an NPZ archive: one 1-D numeric array per column."""
    try:
        data = np.load(path, allow_pickle=False)
    except (ValueError, EOFError, zipfile.BadZipFile) as err:
        raise ReachsafeError(f"flight log {str(path)!r} is not a readable NPZ archive ({shown(str(err), 80)})") \
            from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise ReachsafeError(f"flight log {str(path)!r} is a single NumPy array, not an NPZ archive of columns")
    raw = {}
    with data:
        for key in data.files:
            try:
                column = np.asarray(data[key])
            except ValueError as err:
                raise ReachsafeError(f"flight log {str(path)!r}, column {shown(key)}: {shown(str(err), 80)}") \
                    from None
            if column.ndim != 1:
                raise ReachsafeError(f"flight log {str(path)!r}, column {shown(key)}: shape {column.shape}, one "
                                     "value per row needed")
            if column.dtype.kind not in "iuf":
                raise ReachsafeError(f"flight log {str(path)!r}, column {shown(key)}: values of type "
                                     f"{column.dtype}, numbers needed")
            raw[key] = column.astype(float)
    return raw


def read_log(path, model, column_map=None) -> FlightLog:
    """Read a CSV or NPZ log with the states and controls of the grey-box ``model``. ``column_map`` maps our
    names (``trajectory``, ``t``, states, controls) to the file's column names."""
    path = Path(path)
    state_names, control_names = tuple(model.states), tuple(model.controls)
    names = {n: (column_map or {}).get(n, n) for n in ("trajectory", "t", *state_names, *control_names)}
    try:
        raw = _read_npz(path) if path.suffix.lower() == ".npz" else _read_csv(path)
    except OSError as err:
        raise ReachsafeError(f"cannot read flight log {str(path)!r}: {err.strerror}") from None
    missing = [file_name for file_name in names.values() if file_name not in raw]
    if missing:
        raise ReachsafeError(f"flight log {str(path)!r} lacks column(s) {missing}; it has "
                             f"{shown(sorted(raw), 120)}")
    columns = {ours: raw[theirs] for ours, theirs in names.items()}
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
