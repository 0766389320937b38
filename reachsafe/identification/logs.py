"""Measured logs (flights, runs) as vehicles record them: reading, validating and cutting them.

Long format, one row per sample: ``t`` (seconds, increasing), the grey-box model's state and control columns
(the vertical quadrotor: ``z``, ``vz``, ``u`` with u in [0, 1]) and optionally ``trajectory`` (a flight id; a
file without it is one flight). CSV or NPZ; several files are several flights. Each of our columns can be a
column of the file or an expression of its columns in physical units (``u = thrust_cmd_N * R33 / 0.6``,
``reachsafe.identification.expressions``), and a row condition (``airborne == 1 and z_m > 0.047``) splits a
flight where it fails (ground contact, motors off).

Timestamps are taken as logged: a step within ``JITTER_TOLERANCE`` of the flight's median step is jitter,
and every sample is simulated with its own step (exact under the zero-order hold of the controls, nothing is
resampled); a longer or shorter step is a gap that splits the flight into segments. Segments shorter than
``MIN_SAMPLES`` are set aside. Every exclusion, split and set-aside is counted in ``FlightLog.reading`` and
the report; bad values (not a number, non-finite, a control outside its bounds, time running backward) raise
a ``ReachsafeError`` naming the file, row and column.
"""

import csv
import dataclasses
import io
import zipfile
from pathlib import Path

import numpy as np

from reachsafe.errors import ReachsafeError, shown

MIN_SAMPLES = 40
"""Shortest segment used (samples): a held-out window needs its prefix and as many samples after it."""
JITTER_TOLERANCE = 0.05
"""Largest relative departure of a time step from its flight's median step that counts as clock jitter."""
RATES = (20.0, 1000.0)
"""Sample rates accepted [Hz] (the median step of each flight)."""


@dataclasses.dataclass(frozen=True)
class FlightLog:
    """Trajectories (gap-free segments of flights, or windows of them): lists of arrays, one entry each.

    Attributes:
        ids: trajectory ids.
        t: per trajectory (T_i,) times [s] as logged (each sample is simulated with its own step).
        x: per trajectory (T_i, n_x) states, in ``state_names`` order.
        u: per trajectory (T_i, n_u) controls.
        dt: the median sample step [s] (the nominal period).
        excluded: per trajectory (T_i,) rows left out (glitches), or None.
        flights: per trajectory the flight it comes from (held-out data are whole flights); default ``ids``.
        origins: per trajectory the time its flight began, from which time in flight (a battery's sag) is
            counted, so a flight's windows and its segments after a gap keep counting from its start; read from
            a file: the flight's first row that meets the row condition (a piece too short to use still counts);
            default: the earliest logged time of its flight's trajectories.
        reading: what reading did: rows, rows outside the condition, gaps, segments set aside, jitter.
    """

    ids: tuple
    t: tuple
    x: tuple
    u: tuple
    dt: float
    state_names: tuple
    control_names: tuple
    excluded: tuple | None = None
    flights: tuple | None = None
    origins: tuple | None = None
    reading: dict = dataclasses.field(default_factory=dict, compare=False)

    def __post_init__(self):
        if self.flights is None:
            object.__setattr__(self, "flights", tuple(self.ids))
        if self.origins is None:
            began = {}
            for flight, t in zip(self.flights, self.t):
                began[flight] = min(began.get(flight, np.inf), float(t[0]))
            object.__setattr__(self, "origins", tuple(began[flight] for flight in self.flights))

    def subset(self, indices) -> "FlightLog":
        pick = [int(i) for i in indices]
        return dataclasses.replace(self, ids=tuple(self.ids[i] for i in pick), t=tuple(self.t[i] for i in pick),
                                   x=tuple(self.x[i] for i in pick), u=tuple(self.u[i] for i in pick),
                                   excluded=None if self.excluded is None else tuple(self.excluded[i] for i in pick),
                                   flights=tuple(self.flights[i] for i in pick),
                                   origins=tuple(self.origins[i] for i in pick))

    def of_flights(self, flights) -> "FlightLog":
        """The trajectories of the given flights."""
        wanted = set(flights)
        return self.subset([i for i, f in enumerate(self.flights) if f in wanted])

    def __len__(self):
        return len(self.ids)

    @property
    def duration(self) -> float:
        """Seconds of data in all trajectories."""
        return float(sum(t[-1] - t[0] for t in self.t))

    def windows(self, seconds: float) -> "FlightLog":
        """Each trajectory cut into consecutive windows of about ``seconds`` (multiple shooting: each window gets
        its own initial state in a fit). A trajectory of length L becomes max(1, round(L / seconds)) windows of
        equal sample count, so every sample is used and a window is between 2/3 and 3/2 of ``seconds`` long
        (or the whole trajectory, if shorter)."""
        ids, t, x, u, excluded, flights, origins = [], [], [], [], [], [], []
        for i, ti in enumerate(self.t):
            n = len(ti)
            pieces = max(1, int(round((ti[-1] - ti[0]) / seconds)), 1)
            pieces = min(pieces, max(1, n // MIN_SAMPLES))
            bounds = np.linspace(0, n, pieces + 1).round().astype(int)
            for k, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
                ids.append(self.ids[i] if pieces == 1 else f"{self.ids[i]}/{k}")
                t.append(ti[a:b])
                x.append(self.x[i][a:b])
                u.append(self.u[i][a:b])
                excluded.append(None if self.excluded is None else self.excluded[i][a:b])
                flights.append(self.flights[i])
                origins.append(self.origins[i])
        return dataclasses.replace(self, ids=tuple(ids), t=tuple(t), x=tuple(x), u=tuple(u), flights=tuple(flights),
                                   origins=tuple(origins),
                                   excluded=None if self.excluded is None else tuple(excluded))

    def to_columns(self) -> dict:
        columns = {"trajectory": np.concatenate([np.full(len(t), k) for k, t in enumerate(self.t)]),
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




def _read_file(path: Path) -> dict:
    try:
        return _read_npz(path) if path.suffix.lower() == ".npz" else _read_csv(path)
    except OSError as err:
        raise ReachsafeError(f"cannot read flight log {str(path)!r}: {err.strerror}") from None


def read_log(path, model, column_map=None, keep=None, tolerance: float = JITTER_TOLERANCE) -> FlightLog:
    """Read one CSV or NPZ log (see ``read_logs``)."""
    return read_logs([path], model, column_map, keep, tolerance)


def read_logs(paths, model, column_map=None, keep=None, tolerance: float = JITTER_TOLERANCE) -> FlightLog:
    """Read CSV or NPZ logs with the states and controls of the grey-box ``model``: each file is one flight, or
    several if it has a ``trajectory`` column.

    ``column_map`` maps our names (``trajectory``, ``t``, states, controls) to the file's column names or to
    expressions of its columns (``{"u": "thrust_cmd_N * R33 / 0.6"}``); ``keep`` is a row condition (rows
    where it fails are left out and split their flight); ``tolerance`` is the clock jitter accepted (relative
    to each flight's median step). Returns the gap-free segments as trajectories, with ``reading`` counting
    what was left out and why."""
    from reachsafe.identification.expressions import Expression

    paths = [Path(p) for p in paths]
    if not paths:
        raise ReachsafeError("no flight log given")
    state_names, control_names = tuple(model.states), tuple(model.controls)
    column_map = dict(column_map or {})
    unknown = sorted(set(column_map) - {"trajectory", "t", *state_names, *control_names})
    if unknown:
        raise ReachsafeError(f"column mapping names {unknown}, which are not columns of model {model.name} "
                             f"(trajectory, t, {', '.join(state_names + control_names)})")
    condition = None if keep is None else Expression(keep, "row condition")
    pieces = []
    for path in paths:
        raw = _read_file(path)
        columns = _mapped(raw, column_map, model, path)
        kept = None if condition is None else condition.evaluate(raw, f"flight log {str(path)!r}").astype(bool)
        pieces.append(_segments(columns, model, f"flight log {str(path)!r}", kept, tolerance,
                                prefix=path.stem if len(paths) > 1 else ""))
    return _join(pieces, model, ", ".join(str(p) for p in paths) if len(paths) < 4 else f"{len(paths)} logs")


def _mapped(raw: dict, column_map: dict, model, path: Path) -> dict:
    """The model's columns (trajectory, t, states, controls) of one file's ``raw`` columns: each its own column,
    the column ``column_map`` names for it, or an expression of columns."""
    from reachsafe.identification.expressions import Expression
    names = ("t", *model.states, *model.controls)
    columns = {}
    for ours in ("trajectory", *names):
        text = column_map.get(ours, ours)
        if text in raw:
            columns[ours] = raw[text]
        elif ours == "trajectory" and ours not in column_map:
            columns[ours] = np.zeros(len(next(iter(raw.values()))))
        elif ours in column_map and not text.isidentifier():
            columns[ours] = Expression(text, f"the expression for {ours}").evaluate(raw, f"flight log {str(path)!r}")
        else:
            missing = [column_map.get(n, n) for n in names
                       if column_map.get(n, n) not in raw and column_map.get(n, n).isidentifier()]
            raise ReachsafeError(f"flight log {str(path)!r} lacks column(s) {missing}; it has "
                                 f"{shown(sorted(raw), 120)}")
    return columns


def from_columns(columns: dict, model, source: str = "flight log", keep=None,
                 tolerance: float = JITTER_TOLERANCE) -> FlightLog:
    """Validate long-format columns (the states and controls of the grey-box ``model``; ``trajectory`` optional)
    and split them into gap-free segments (rows counted from 1 after the header). ``keep``: a boolean array of
    rows to use, or None."""
    columns = dict(columns)
    columns.setdefault("trajectory", np.zeros(len(columns["t"])))
    return _join([_segments(columns, model, source, keep, tolerance)], model, source)


@dataclasses.dataclass(frozen=True)
class Segment:
    """A gap-free run of samples of one flight: its ``rows`` in the file (0-based), times, states (T, n_x) and
    controls (T, n_u), and the time its flight ``began`` (its first row that meets the row condition)."""

    flight: str
    rows: np.ndarray
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    began: float


@dataclasses.dataclass
class Reading:
    """One file read: its usable ``segments`` and what was left out (rows outside the row condition, gaps, short
    segments), its flights, their median steps and the largest clock jitter accepted."""

    rows: int
    outside_condition: int
    segments: list = dataclasses.field(default_factory=list)
    gaps: list = dataclasses.field(default_factory=list)
    short: list = dataclasses.field(default_factory=list)
    flights: int = 0
    steps: list = dataclasses.field(default_factory=list)
    jitter: float = 0.0


def _segments(columns: dict, model, source: str, keep, tolerance: float, prefix: str = "") -> Reading:
    """The gap-free segments of one file's flights, and the counts of what was left out."""
    n = len(columns["t"])
    keep = np.ones(n, bool) if keep is None else np.asarray(keep, bool)
    _check_columns(columns, model, source, keep)
    traj = columns["trajectory"]
    reading = Reading(rows=n, outside_condition=int(n - keep.sum()))
    for tid in dict.fromkeys(traj.tolist()):
        rows = np.flatnonzero(traj == tid)
        flight = tid if not prefix else (prefix if len(set(traj.tolist())) == 1 else f"{prefix}#{tid:g}")
        _flight(columns, model, source, rows, keep[rows], tid, flight, tolerance, reading)
    if not reading.segments:
        if reading.short:
            s = reading.short[0]
            raise ReachsafeError(f"{source}: no segment is long enough after the row condition and the gaps: "
                                 f"trajectory {s['flight']} (rows {s['rows'][0]} to {s['rows'][1]}) has "
                                 f"{s['samples']} samples; at least {MIN_SAMPLES} needed")
        raise ReachsafeError(f"{source} has no samples" + (" that meet the row condition" if n else ""))
    return reading


def _check_columns(columns: dict, model, source: str, keep: np.ndarray) -> None:
    """Every column as long as ``t``, finite and (controls) inside the model's bounds wherever a row is used."""
    n = len(columns["t"])
    for name, values in columns.items():
        if len(values) != n:
            raise ReachsafeError(f"{source}: column {name!r} has {len(values)} rows, 't' has {n}")
    for name, values in columns.items():
        bad = np.flatnonzero(~np.isfinite(values) & keep)
        if bad.size:
            raise ReachsafeError(f"{source}, row {bad[0] + 2}, column {name!r}: non-finite value "
                                 f"{float(values[bad[0]])!r} ({bad.size} such rows; nothing is dropped silently)")
    for name, (lo, hi) in zip(model.controls, model.control_bounds):
        bad = np.flatnonzero(((columns[name] < lo) | (columns[name] > hi)) & keep)
        if bad.size:
            raise ReachsafeError(f"{source}, row {bad[0] + 2}, column {name!r}: control "
                                 f"{float(columns[name][bad[0]])!r} outside [{lo}, {hi}] ({bad.size} such rows)")


def _flight(columns: dict, model, source: str, rows, used, tid, flight, tolerance: float, reading: Reading) -> None:
    """One flight's (``rows``, those ``used`` by the row condition) segments and gaps, added to ``reading``."""
    if np.any(np.diff(rows) != 1):
        raise ReachsafeError(f"{source}: the rows of trajectory {tid:g} are not contiguous (row {rows[0] + 2})")
    t = columns["t"][rows]
    step = np.diff(t)
    if np.any(step <= 0):
        r = rows[1 + np.flatnonzero(step <= 0)[0]]
        raise ReachsafeError(f"{source}, row {r + 2}, column 't': time does not increase in trajectory {tid:g}")
    reading.flights += 1
    linked = _links(source, t, step, rows, used, tid, flight, tolerance, reading) if len(t) > 1 else \
        np.zeros(0, bool)
    began = float(t[np.argmax(used)])  # time in flight counts from its first row that meets the condition,
    # whether or not that row's segment is long enough to use
    starts = np.flatnonzero(used & ~np.r_[False, linked])
    ends = np.flatnonzero(used & ~np.r_[linked, False]) + 1
    for a, b in zip(starts, ends):
        if b - a < MIN_SAMPLES:
            reading.short.append({"flight": flight, "rows": (int(rows[a] + 2), int(rows[b - 1] + 2)),
                                  "samples": int(b - a)})
            continue
        segment = rows[a:b]
        reading.segments.append(Segment(flight, segment, t[a:b],
                                        np.stack([columns[s][segment] for s in model.states], 1),
                                        np.stack([columns[c][segment] for c in model.controls], 1), began))


def _links(source, t, step, rows, used, tid, flight, tolerance: float, reading: Reading) -> np.ndarray:
    """Whether each pair of consecutive rows belongs to one segment: both used and no gap between them (a step
    off the median by more than ``tolerance``); the gaps and the jitter accepted are added to ``reading``."""
    both = used[1:] & used[:-1]
    dt = float(np.median(step[both] if np.any(both) else step))
    if not RATES[0] <= 1.0 / dt <= RATES[1]:
        raise ReachsafeError(f"{source}, trajectory {tid:g}: median time step {dt:g} s ({1 / dt:.4g} Hz) is "
                             f"outside the rates accepted, {RATES[0]:g} to {RATES[1]:g} Hz (is column 't' in "
                             "seconds?)")
    reading.steps.append(dt)
    jittered = np.abs(step / dt - 1.0)
    gap = jittered > tolerance
    for k in np.flatnonzero(gap & both):
        reading.gaps.append({"flight": flight, "t": float(t[k]), "step": float(step[k]), "row": int(rows[k] + 3)})
    ok = ~gap & both
    if ok.any():
        reading.jitter = max(reading.jitter, float(jittered[ok].max()))
    return both & ~gap


def _join(pieces: list, model, source: str) -> FlightLog:
    """One ``FlightLog`` of the segments of every file (``Reading``s), with the counts of the reading."""
    segments = [s for piece in pieces for s in piece.segments]
    flights = [s.flight for s in segments]
    counts = {}
    for f in flights:
        counts[f] = counts.get(f, 0) + 1
    seen, ids = {}, []
    for f in flights:
        seen[f] = seen.get(f, 0) + 1
        ids.append(f if counts[f] == 1 else f"{f}:{seen[f] - 1}")
    if len(segments) < 2 and len(segments[0].rows) < 2 * MIN_SAMPLES:
        raise ReachsafeError(f"{source}: a single short trajectory cannot be split into fit and held-out data; "
                             "at least 2 are needed")
    steps = [dt for piece in pieces for dt in piece.steps]
    return FlightLog(tuple(ids), tuple(s.t for s in segments), tuple(s.x for s in segments),
                     tuple(s.u for s in segments), float(np.median(steps)), tuple(model.states),
                     tuple(model.controls), flights=tuple(flights), origins=tuple(s.began for s in segments),
                     reading=_counts(pieces, segments, steps))


def _counts(pieces: list, segments: list, steps: list) -> dict:
    """The report's ``reading``: what the files held and what was left out."""
    gaps = [g for piece in pieces for g in piece.gaps]
    short = [s for piece in pieces for s in piece.short]
    return {"files": len(pieces), "flights": sum(p.flights for p in pieces), "rows": sum(p.rows for p in pieces),
            "rows_used": int(sum(len(s.rows) for s in segments)),
            "outside_condition": sum(p.outside_condition for p in pieces),
            "gaps": len(gaps), "first_gaps": gaps[:5], "segments": len(segments),
            "short_segments": len(short), "short_rows": int(sum(s["samples"] for s in short)),
            "rate_hz": [round(1 / max(steps), 3), round(1 / min(steps), 3)] if steps else None,
            "jitter": max(p.jitter for p in pieces)}
