"""Measured logs (flights, runs) as vehicles record them: reading, validating and cutting them.

Long format, one row per sample: ``t`` (seconds, increasing), the grey-box model's state and control columns
(the vertical quadrotor: ``z``, ``vz``, ``u`` with u in [0, 1]) and optionally ``trajectory`` (a flight id; a
file without it is one flight). CSV or NPZ; several files are several flights. Each of our columns can be a
column of the file or an expression of its columns in physical units (``u = thrust_cmd_N * R33 / 0.6``,
``reachsafe.identification.expressions``), and a row condition (``airborne == 1 and z_m > 0.047``) splits a
flight where it fails (ground contact, motors off).

Timestamps are taken as logged, in seconds (``--column t=timestamp_ms/1000`` for a clock in ms; a Unix-time
stamp, after ``EPOCH`` seconds, counts from the file's first row): any jitter is accepted and every sample is
simulated with its own step (exact under the zero-order hold of the controls, nothing is resampled); a step of
more than ``GAP`` times the flight's median step is a gap (lost samples) that cuts the flight into segments.
Segments shorter than ``MIN_SAMPLES`` are set aside. A row whose control sits at a bound of the model's range
(a command pinned at its limit: the actuator saturates, and what it delivers is not the logged command) is
left out too, unless ``saturated="use"``. A file with no usable segment (a flight that never meets the row
condition, a file with no flight) is skipped with a note naming why and what its states span; only where no
file is usable is the reading refused. Every exclusion, cut, set-aside and skip is counted in
``FlightLog.reading`` and the report; bad values (not a number, non-finite, a control outside its bounds, time
running backward) raise a ``ReachsafeError`` naming the file, row and column.

A file is a CSV table, an NPZ archive of columns, or a Crazyflie micro-SD log (``cfusd``, detected by its
header): its streams at their own rates are aligned on the times of the stream the controls are read from
(``align``).
"""

import csv
import dataclasses
import io
import re
import zipfile
from pathlib import Path

import numpy as np

from reachsafe.errors import ReachsafeError, shown

MIN_SAMPLES = 40
"""Shortest segment used (samples): a held-out window needs its prefix and as many samples after it."""
GAP = 1.5
"""A time step more than this many times its flight's median step is a gap (a sample lost, at least); any
shorter or longer-by-less step is clock jitter, simulated exactly."""
EPOCH = 1e8
"""Time stamps from this many seconds on (1973 in Unix time) are Unix time: counted from the file's first row."""
SATURATED = ("drop", "use")
"""What to do with rows whose control sits at a bound: leave them out (the actuator saturates) or use them (a
simulator that applies exactly the clipped command)."""
RATES = (20.0, 1000.0)
"""Sample rates accepted [Hz] (the median step of each flight)."""


@dataclasses.dataclass(frozen=True)
class FlightLog:
    """Trajectories (gap-free segments of flights, or windows of them): lists of arrays, one entry each.

    Attributes
    ----------
    ids
        trajectory ids.
    t
        per trajectory (T_i,) times [s] as logged (each sample is simulated with its own step).
    x
        per trajectory (T_i, n_x) states, in ``state_names`` order.
    u
        per trajectory (T_i, n_u) controls.
    dt
        the median sample step [s] (the nominal period).
    excluded
        per trajectory (T_i,) rows left out (glitches), or None.
    flights
        per trajectory the flight it comes from (held-out data are whole flights); default ``ids``.
    origins
        per trajectory the time its flight began, from which time in flight (a battery's sag) is
        counted, so a flight's windows and its segments after a gap keep counting from its start; read from
        a file
        the flight's first row that meets the row condition (a piece too short to use still counts);
        default
        the earliest logged time of its flight's trajectories.
    reading
        what reading did: rows, rows outside the condition, gaps, segments set aside, jitter.
    signal_names
        the logged signals named for effects to read (``--signal vbat=pwr_pm_vbat``), besides the
        states and controls; ``signals`` per trajectory their (T_i, n_s) values (None without any), and
        ``signal_references`` per signal its median over every row read (where an effect's law is
        referred to
        a battery's thrust at its median voltage).
    others
        per trajectory the file's other logged columns ({name: (T_i,) values}, those finite on every
        row of it), or None: where the named effects leave structure, the report's ``leads`` are read
        from them.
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
    signal_names: tuple = ()
    signals: tuple | None = None
    signal_references: tuple = ()
    others: tuple | None = dataclasses.field(default=None, compare=False, repr=False)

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
                                   origins=tuple(self.origins[i] for i in pick),
                                   signals=None if self.signals is None else tuple(self.signals[i] for i in pick),
                                   others=None if self.others is None else tuple(self.others[i] for i in pick))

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
        ids, t, x, u, excluded, flights, origins, others, signals = [], [], [], [], [], [], [], [], []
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
                signals.append(None if self.signals is None else self.signals[i][a:b])
                others.append(None if self.others is None else {k: v[a:b] for k, v in self.others[i].items()})
        return dataclasses.replace(self, ids=tuple(ids), t=tuple(t), x=tuple(x), u=tuple(u), flights=tuple(flights),
                                   origins=tuple(origins),
                                   excluded=None if self.excluded is None else tuple(excluded),
                                   signals=None if self.signals is None else tuple(signals),
                                   others=None if self.others is None else tuple(others))

    def to_columns(self) -> dict:
        columns = {"trajectory": np.concatenate([np.full(len(t), k) for k, t in enumerate(self.t)]),
                   "t": np.concatenate(self.t)}
        for j, name in enumerate(self.state_names):
            columns[name] = np.concatenate([x[:, j] for x in self.x])
        for j, name in enumerate(self.control_names):
            columns[name] = np.concatenate([u[:, j] for u in self.u])
        for j, name in enumerate(self.signal_names):
            columns[name] = np.concatenate([w[:, j] for w in self.signals])
        return columns

    def write_csv(self, path) -> None:
        columns = self.to_columns()
        with open(path, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(columns)
            for row in zip(*columns.values()):
                writer.writerow([repr(float(v)) if k != "trajectory" else int(v) for k, v in zip(columns, row)])


INDEX_COLUMN = re.compile(r"(Unnamed: \d+)?")
"""Header names of an exported row index (pandas' ``to_csv`` writes an empty one, or ``Unnamed: 0`` once read
back and written again): such a column is left out, with a note, unless the mapping names it."""


@dataclasses.dataclass(frozen=True)
class Unreadable:
    """A column with text that is not a number (first at ``row``): it blocks only a reading that uses it."""

    row: int
    field: str

    def error(self, path: Path, name: str) -> ReachsafeError:
        return ReachsafeError(f"flight log {str(path)!r}, row {self.row}, column {shown(name)}: not a number: "
                              f"{shown(self.field)}")


def _read_csv(path: Path) -> tuple[dict, dict, list]:
    """Columns of a CSV file as float arrays (an empty cell is a missing value, NaN), the columns whose text is
    not a number (``Unreadable``, by name) and notes; a malformed line is an error naming it."""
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
        if name in seen and name:
            raise ReachsafeError(f"flight log {str(path)!r}: the header names column {shown(name)} twice")
        seen.add(name)
    values = np.empty((len(rows) - 1, len(header)))
    unreadable = {}
    for r, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise ReachsafeError(f"flight log {str(path)!r}, row {r}: {len(row)} fields, the header has "
                                 f"{len(header)}")
        for j, field in enumerate(row):
            try:
                values[r - 2, j] = float(field) if field.strip() else np.nan
            except ValueError:
                values[r - 2, j] = np.nan
                unreadable.setdefault(header[j], Unreadable(r, field))
    notes = [f"{path.name}: column {j + 1}, with no name (an exported row index), not used"
             for j, name in enumerate(header) if not name]
    return {name: values[:, j] for j, name in enumerate(header) if name}, unreadable, notes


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




def _read_usd(path: Path, control_columns) -> tuple[dict, list]:
    """The columns of a Crazyflie micro-SD log under their own names (``stateEstimate.z``) and ``timestamp``
    (seconds), its streams aligned on the control stream's times (``align``), and notes on what was done."""
    from reachsafe.identification.cfusd import read_usd_log
    log = read_usd_log(path)
    if not log.streams:
        raise ReachsafeError(f"flight log {str(path)!r} (a micro-SD log) holds no records")
    notes = [] if log.crc_ok else [f"{path.name}: the micro-SD log's CRC does not match (the records were read)"]
    notes += [f"{path.name}: a corrupt record at byte {offset} ({why}) was skipped" for offset, why in log.corrupt]
    columns, aligned = align(log.streams, control_columns, str(path))
    return columns, notes + aligned


def align(streams: dict, control_columns, source: str) -> tuple[dict, list]:
    """One table of several streams (``cfusd.Stream``) sampled at their own times: the stream that holds the
    ``control_columns`` (the first of them found; else the stream with the most records) gives the rows and
    ``timestamp``; every other stream's variables are aligned on its times, interpolated linearly where they
    are floating-point (a continuous signal: a motion-capture pose) and held from the last record where they
    are integers (events, counters, a battery's millivolts), and not a number before their first or after
    their last record (such rows are left out where a used column lacks a value). A variable in several streams
    is the control stream's. Returns the columns and a note per aligned stream."""
    wanted = list(control_columns)
    base = next((s for name in wanted for s in streams.values() if name in s.columns),
                max(streams.values(), key=lambda s: len(s.time)))
    columns, notes = {**base.columns, "timestamp": base.time}, []
    for stream in streams.values():
        if stream is base:
            continue
        held, interpolated = [], []
        for name, values in stream.columns.items():
            if name in columns:
                continue
            if stream.kinds.get(name, "f") in "efd":
                columns[name] = np.interp(base.time, stream.time, values, left=np.nan, right=np.nan)
                interpolated.append(name)
            else:
                index = np.searchsorted(stream.time, base.time, side="right") - 1
                columns[name] = np.where((index >= 0) & (base.time <= stream.time[-1]),
                                         values[np.clip(index, 0, None)], np.nan)
                held.append(name)
        if held or interpolated:
            notes.append(f"{Path(source).name}: stream {stream.name!r} ({len(stream.time)} records) aligned on the "
                         f"times of {base.name!r}" + (f", interpolated: {', '.join(interpolated)}" if interpolated
                                                       else "") + (f", held: {', '.join(held)}" if held else ""))
    return columns, notes


def _read_file(path: Path, control_columns=()) -> tuple[dict, dict, list, bool]:
    """A file's columns (CSV, NPZ or micro-SD log, told apart by the first bytes), those that are not numbers
    (``Unreadable``), notes on its reading, and whether it holds several streams aligned on one's times."""
    from reachsafe.identification.cfusd import is_usd_log
    try:
        with open(path, "rb") as f:
            head = f.read(5)
        if is_usd_log(head):
            columns, notes = _read_usd(path, control_columns)
            return columns, {}, notes, True
        if path.suffix.lower() == ".npz":
            return _read_npz(path), {}, [], False
        return *_read_csv(path), False
    except OSError as err:
        raise ReachsafeError(f"cannot read flight log {str(path)!r}: {err.strerror}") from None


def read_log(path, model, column_map=None, keep=None, gap: float = GAP, saturated: str = "drop",
             signals=None) -> FlightLog:
    """Read one log (see ``read_logs``)."""
    return read_logs([path], model, column_map, keep, gap, saturated, signals)


def read_logs(paths, model, column_map=None, keep=None, gap: float = GAP, saturated: str = "drop",
              signals=None) -> FlightLog:
    """Read logs with the states and controls of the grey-box ``model`` (module docstring): each file is one
    flight, or several if it has a ``trajectory`` column.

    Parameters
    ----------
    paths : list of path-like
        CSV, NPZ or micro-SD log files.
    model : GreyBoxModel
    column_map : dict, optional
        Our names (``trajectory``, ``t``, states, controls) to the file's column names or to expressions of its
        columns in the names the vehicle logs (``{"u": "thrust_cmd_N * R33 / 0.6"}``,
        ``{"z": "stateEstimate.z / 1000"}``).
    keep : str, optional
        A row condition: rows where it fails are left out and cut their flight.
    gap : float
        A step longer than ``gap`` times the median step cuts a flight.
    saturated : {"drop", "use"}
        Rows whose control sits at a bound of the model's range: left out, or used.
    signals : dict, optional
        Logged signals for effects that read them (``Effect.signals``): a name to a column or an expression of
        columns (``{"vbat": "pwr_pm_vbat", "vh": "sqrt(vx**2 + vy**2)"}``), checked like a state (finite on
        every row used).

    Returns
    -------
    FlightLog
        The gap-free segments as trajectories; ``reading`` counts what was left out and why, the mapping used,
        and the files skipped.

    Examples
    --------
    >>> import numpy as np
    >>> import tempfile
    >>> from pathlib import Path
    >>> from reachsafe.identification.logs import read_logs
    >>> from reachsafe.cases.quadrotor import VerticalFlight
    >>> path = Path(tempfile.mkdtemp()) / "log.csv"
    >>> t = np.arange(400) * 0.01
    >>> rows = ["time_ms,stateEstimate.z,stateEstimate.vz,pwm"] + [
    ...     f"{1000 * s:.0f},{1 + 0.1 * np.sin(s):.4f},{0.1 * np.cos(s):.4f},{30000 + 1000 * np.sin(3 * s):.0f}"
    ...     for s in t]
    >>> _ = path.write_text("\\n".join(rows))
    >>> log = read_logs([path], VerticalFlight(k=16.0), {"t": "time_ms / 1000", "z": "stateEstimate.z",
    ...                                                   "vz": "stateEstimate.vz", "u": "pwm / 65535"})
    >>> len(log), log.reading["rows_used"], log.reading["columns"]["u"]
    (1, 400, 'pwm / 65535')
    """
    from reachsafe.identification.expressions import Expression

    paths = [Path(p) for p in paths]
    if not paths:
        raise ReachsafeError("no flight log given")
    _check_options(gap, saturated)
    column_map = dict(column_map or {})
    ours = ("t", *model.states, *model.controls)
    unknown = sorted(set(column_map) - {"trajectory", *ours})
    if unknown:
        raise ReachsafeError(f"column mapping names {unknown}, which are not columns of model {model.name} "
                             f"(trajectory, {', '.join(ours)})")
    signals = dict(signals or {})
    clash = sorted(set(signals) & {"trajectory", *ours})
    if clash:
        raise ReachsafeError(f"signal name(s) {clash} are the model's own columns; give a signal another name")
    bad = [name for name in signals if not (isinstance(name, str) and name.isidentifier())]
    if bad:
        raise ReachsafeError(f"a signal needs a name such as vbat, got {bad[0]!r}")
    mapping = _Mapping({**{name: column_map.get(name, name) for name in ours}, **signals},
                       column_map.get("trajectory"), None if keep is None else Expression(keep, "row condition"),
                       tuple(model.controls), tuple(signals))
    pieces = [mapping.read(path, model, gap, saturated, path.stem if len(paths) > 1 else "") for path in paths]
    return _join(pieces, model, ", ".join(str(p) for p in paths) if len(paths) < 4 else f"{len(paths)} logs",
                 mapping.texts, mapping.signals)


def _check_options(gap, saturated) -> None:
    if saturated not in SATURATED:
        raise ReachsafeError(f"saturated must be one of {SATURATED}, got {saturated!r}")
    if not (isinstance(gap, (int, float)) and gap > 1.0 and np.isfinite(gap)):
        raise ReachsafeError(f"gap must be a number above 1 (times the median step), got {gap!r}")


@dataclasses.dataclass(frozen=True)
class _Mapping:
    """How a file's columns become the model's: ``texts`` (our name -> the file's column or an expression),
    the file's ``trajectory`` column if named, the row ``condition``, the model's ``controls`` (whose
    stream gives the rows of a file of several streams) and the ``signals`` named (``texts`` has them too)."""

    texts: dict
    trajectory: str | None
    condition: object
    controls: tuple
    signals: tuple = ()

    def read(self, path: Path, model, gap: float, saturated: str, prefix: str) -> "Reading":
        """One file's segments and counts (``_segments``): an exported row index and the columns not used never
        block; a row where a column used has no value (an empty cell, NaN, or outside another stream's times) is
        left out and counted."""
        raw, unreadable, notes, streams = _read_file(path, [name for c in self.controls for name in
                                                            _names(self.texts[c])])
        source = f"flight log {str(path)!r}"
        used = {n for text in self.texts.values() for n in _names(text)} | set(
            self.condition.names if self.condition else ()) | {self.trajectory or "trajectory"}
        for name in [n for n in raw if INDEX_COLUMN.fullmatch(n) and n not in used]:
            del raw[name]
            notes.append(f"{path.name}: column {name!r} (an exported row index) not used")
        for name in sorted(used & set(unreadable)):
            raise unreadable[name].error(path, name)
        columns = _mapped(raw, self.texts, self.trajectory, source)
        kept = np.ones(len(columns["t"]), bool) if self.condition is None else \
            self.condition.evaluate(raw, source).astype(bool)
        spanned = np.all([~np.isnan(raw[n]) for n in used if n in raw], axis=0)
        if not spanned.any():
            empty = next(n for n in used if n in raw and np.isnan(raw[n]).all())
            raise ReachsafeError(f"{source}: column {empty!r} " + ("comes from a stream that never overlaps the "
                                                                   "stream of the controls" if streams else
                                                                   "has no value on any row"))
        lacking = int(np.sum(~spanned))
        return _segments(columns, model, source, kept & spanned, gap, saturated, name=path.name, prefix=prefix,
                         notes=notes, unspanned=lacking if streams else 0, missing=0 if streams else lacking,
                         others=raw, signals=self.signals, texts=self.texts)


def _names(text: str) -> list:
    """The file's columns that ``text``, a column's name or an expression of columns, reads."""
    from reachsafe.identification.expressions import Expression
    try:
        return Expression(text).names
    except ReachsafeError:
        return [text]


def _mapped(raw: dict, texts: dict, trajectory: str | None, source: str) -> dict:
    """The model's columns (trajectory, t, states, controls) of one file's ``raw`` columns: each the column
    ``texts`` names for it (its own name by default) or an expression of columns; the flight id from the
    ``trajectory`` column (its own name by default; without one the file is one flight)."""
    from reachsafe.identification.expressions import Expression
    if trajectory is not None and trajectory not in raw:
        raise ReachsafeError(f"{source} lacks column {trajectory!r} (trajectory){_closest(trajectory, raw)}")
    name = trajectory or "trajectory"
    columns = {"trajectory": raw[name] if name in raw else np.zeros(len(next(iter(raw.values()))))}
    missing = [text for text in texts.values() if text not in raw and text.isidentifier()]
    if missing:
        raise ReachsafeError(f"{source} lacks column(s) {missing}{_closest(missing[0], raw)}")
    for ours, text in texts.items():
        columns[ours] = raw[text] if text in raw else \
            Expression(text, f"the expression for {ours}").evaluate(raw, source)
    return columns


def _closest(name: str, raw: dict) -> str:
    import difflib
    close = difflib.get_close_matches(name, list(raw), n=3, cutoff=0.6)
    return f"; did you mean {', '.join(close)}?" if close else f"; it has {shown(sorted(raw), 120)}"


def from_columns(columns: dict, model, source: str = "flight log", keep=None, gap: float = GAP,
                 saturated: str = "drop", signals=()) -> FlightLog:
    """Validate long-format columns (the states and controls of the grey-box ``model``; ``trajectory`` optional)
    and split them into gap-free segments (rows counted from 1 after the header). ``keep``: a boolean array of
    rows to use, or None; ``gap``, ``saturated``: as for ``read_logs``; ``signals``: the names of the columns that
    are logged signals for effects to read (``FlightLog.signal_names``)."""
    _check_options(gap, saturated)
    columns = dict(columns)
    columns.setdefault("trajectory", np.zeros(len(columns["t"])))
    n = len(columns["t"])
    keep = np.ones(n, bool) if keep is None else np.asarray(keep, bool)
    signals = tuple(signals)
    missing = [name for name in signals if name not in columns]
    if missing:
        raise ReachsafeError(f"{source} lacks the signal column(s) {missing}")
    ours = {"trajectory", "t", *model.states, *model.controls, *signals}
    others = {k: np.asarray(v, float) for k, v in columns.items() if k not in ours}
    columns = {k: v for k, v in columns.items() if k in ours}
    return _join([_segments(columns, model, source, keep, gap, saturated, others=others, signals=signals)], model,
                 source, signals=signals)


@dataclasses.dataclass(frozen=True)
class Segment:
    """A gap-free run of samples of one flight: its ``rows`` in the file (0-based), times, states (T, n_x),
    controls (T, n_u) and named signals (T, n_s), and the time its flight ``began`` (its first row that meets
    the row condition)."""

    flight: str
    rows: np.ndarray
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    w: np.ndarray
    began: float
    others: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class Reading:
    """One file read: its usable ``segments`` and what was left out (rows outside the row condition or another
    stream's times, rows missing a value a column used needs, rows at a control's bound, gaps, short segments),
    its flights, their median steps, the largest clock jitter accepted, and why the file gave nothing
    (``skipped``) with ``notes`` on its reading."""

    source: str
    name: str
    rows: int
    outside_condition: int
    unspanned: int = 0
    missing: int = 0
    saturated: int = 0
    segments: list = dataclasses.field(default_factory=list)
    gaps: list = dataclasses.field(default_factory=list)
    short: list = dataclasses.field(default_factory=list)
    flights: int = 0
    steps: list = dataclasses.field(default_factory=list)
    jitter: float = 0.0
    skipped: str | None = None
    notes: list = dataclasses.field(default_factory=list)
    policy: str = "drop"


def _segments(columns: dict, model, source: str, keep, gap: float, saturated: str, name: str = "", prefix: str = "",
              notes=(), unspanned: int = 0, missing: int = 0, others=None, signals=(), texts=None) -> Reading:
    """The gap-free segments of one file's flights, the counts of what was left out, and why nothing was
    usable where nothing was."""
    n = len(columns["t"])
    _check_columns(columns, model, source, keep, texts or {})
    t = columns["t"]
    origin = float(np.nanmin(t)) if np.isfinite(t).any() else 0.0
    if origin >= EPOCH:
        columns = {**columns, "t": t - origin}
        notes = [*notes, "time stamps in Unix time: each file counted from its first row"]
    at_bound = np.zeros(n, bool)
    for control, (lo, hi) in zip(model.controls, model.control_bounds):
        at_bound |= (columns[control] <= lo) | (columns[control] >= hi)
    idle = n > 0 and bool(at_bound.all())  # motors off (or pinned) throughout: no flight at all
    at_bound &= keep
    reading = Reading(source=source, name=name or source, rows=n,
                      outside_condition=int(n - keep.sum() - unspanned - missing), unspanned=unspanned,
                      missing=missing, saturated=int(at_bound.sum()), notes=list(notes), policy=saturated)
    if saturated == "drop":
        keep = keep & ~at_bound
    traj = columns["trajectory"]
    for tid in dict.fromkeys(traj.tolist()):
        rows = np.flatnonzero(traj == tid)
        flight = tid if not prefix else (prefix if len(set(traj.tolist())) == 1 else f"{prefix}#{tid:g}")
        _flight(columns, model, source, rows, keep[rows], tid, flight, gap, reading, others or {}, signals)
    if not reading.segments:
        reading.skipped = _why_nothing(columns, model, keep, at_bound, reading, saturated, idle)
    return reading


def _why_nothing(columns: dict, model, keep, at_bound, reading: Reading, saturated: str, idle: bool) -> str:
    """Why a file gave no usable segment, in a sentence with what its states span (a flight that never leaves
    the ground says so)."""
    spans = ", ".join(f"{name} {np.nanmin(columns[name]):.3g} to {np.nanmax(columns[name]):.3g}"
                      for name in model.states if len(columns[name]))
    bounds = "; ".join(f"{c} at {lo:g} or {hi:g}" for c, (lo, hi) in zip(model.controls, model.control_bounds))
    if not reading.rows:
        return "it has no rows"
    if idle:
        return f"it holds no flight: on every row a control sits at its bound ({bounds}; its states span {spans})"
    if not (keep | at_bound).any():
        return f"no row meets the row condition (its states span {spans})"
    if saturated == "drop" and not keep.any():
        return f"on every row that meets the row condition a control sits at its bound ({bounds}): no flight " \
               f"(its states span {spans})"
    s = max(reading.short, key=lambda piece: piece["samples"]) if reading.short else None
    flight = f"{s['flight']:g}" if s and isinstance(s["flight"], float) else s and s["flight"]
    where = f"; the longest, {s['samples']} samples, is flight {flight}, rows {s['rows'][0]} to " \
        f"{s['rows'][1]}" if s else ""
    return f"no segment has {MIN_SAMPLES} samples or more after the row condition, the bounds and the gaps" + \
        (f" ({len(reading.short)} shorter ones{where})" if reading.short else "") + f" (its states span {spans})"


def _check_columns(columns: dict, model, source: str, keep: np.ndarray, texts: dict) -> None:
    """Every column as long as ``t``, finite and (controls) inside the model's bounds wherever a row is used
    (``texts``: the file's column or expression each of ours is read from, for the fix an error names)."""
    n = len(columns["t"])
    for name, values in columns.items():
        if len(values) != n:
            raise ReachsafeError(f"{source}: column {name!r} has {len(values)} rows, 't' has {n}")
    if len(keep) != n:
        raise ReachsafeError(f"{source}: the row condition has {len(keep)} rows, 't' has {n}")
    for name, values in columns.items():
        bad = np.flatnonzero(~np.isfinite(values) & keep)
        if bad.size:
            raise ReachsafeError(f"{source}, row {bad[0] + 2}, column {name!r}: non-finite value "
                                 f"{float(values[bad[0]])!r} ({bad.size} such rows; nothing is dropped silently)")
    for name, (lo, hi) in zip(model.controls, model.control_bounds):
        outside = ((columns[name] < lo) | (columns[name] > hi)) & keep
        bad = np.flatnonzero(outside)
        if bad.size:
            share = bad.size / max(int(keep.sum()), 1)
            scale = f"check the scale of {name} (--column {name}=EXPR, e.g. a PWM over its full scale)"
            text = texts.get(name, name)
            text = text if text.isidentifier() else f"({text})"
            drop = (f"leave these rows out with a row condition (--keep '{text} >= {lo:g} and {text} <= {hi:g}'): a "
                    "filter's overshoot of a saturated command (rows at a bound are left out by --saturated drop, "
                    "the default)")
            fix = f"if the scale is right, {drop}; else {scale}" if share < 0.1 else \
                f"{100 * share:.0f} % of the rows used are outside: {scale}"
            raise ReachsafeError(f"{source}, row {bad[0] + 2}, column {name!r}: control "
                                 f"{float(columns[name][bad[0]])!r} outside [{lo}, {hi}] ({bad.size} such rows, from "
                                 f"{float(columns[name][outside].min())!r} to {float(columns[name][outside].max())!r});"
                                 f" {fix}")


def _flight(columns: dict, model, source: str, rows, used, tid, flight, gap: float, reading: Reading,
            others: dict, signals: tuple) -> None:
    """One flight's (``rows``, those ``used``) segments and gaps, added to ``reading``, each with its named
    ``signals`` and the ``others`` finite on every row of it."""
    if np.any(np.diff(rows) != 1):
        raise ReachsafeError(f"{source}: the rows of trajectory {tid:g} are not contiguous (row {rows[0] + 2})")
    t = columns["t"][rows]
    step = np.diff(t)
    if np.any(step <= 0):
        r = rows[1 + np.flatnonzero(step <= 0)[0]]
        raise ReachsafeError(f"{source}, row {r + 2}, column 't': time does not increase in trajectory {tid:g}")
    reading.flights += 1
    if not used.any():
        return
    linked = _links(source, t, step, rows, used, tid, flight, gap, reading) if len(t) > 1 else np.zeros(0, bool)
    began = float(t[np.argmax(used)])  # time in flight counts from its first row used,
    # whether or not that row's segment is long enough to use
    starts = np.flatnonzero(used & ~np.r_[False, linked])
    ends = np.flatnonzero(used & ~np.r_[linked, False]) + 1
    for a, b in zip(starts, ends):
        if b - a < MIN_SAMPLES:
            reading.short.append({"flight": flight, "rows": (int(rows[a] + 2), int(rows[b - 1] + 2)),
                                  "samples": int(b - a)})
            continue
        segment = rows[a:b]
        logged = {k: np.asarray(v[segment], float) for k, v in others.items() if len(v) == len(columns["t"])}
        reading.segments.append(Segment(flight, segment, t[a:b],
                                        np.stack([columns[s][segment] for s in model.states], 1),
                                        np.stack([columns[c][segment] for c in model.controls], 1),
                                        np.stack([columns[c][segment] for c in signals], 1) if signals else
                                        np.zeros((len(segment), 0)), began,
                                        {k: v for k, v in logged.items() if np.isfinite(v).all()}))


def _links(source, t, step, rows, used, tid, flight, gap: float, reading: Reading) -> np.ndarray:
    """Whether each pair of consecutive rows belongs to one segment: both used and no gap between them (a step
    over ``gap`` times the median); the gaps and the jitter accepted are added to ``reading``."""
    both = used[1:] & used[:-1]
    dt = float(np.median(step[both] if np.any(both) else step))
    if not RATES[0] <= 1.0 / dt <= RATES[1]:
        raise ReachsafeError(f"{source}, trajectory {tid:g}: median time step {dt:g} s ({1 / dt:.4g} Hz) is "
                             f"outside the rates accepted, {RATES[0]:g} to {RATES[1]:g} Hz (is column 't' in "
                             "seconds?)")
    reading.steps.append(dt)
    cut = step > gap * dt
    for k in np.flatnonzero(cut & both):
        reading.gaps.append({"flight": flight, "t": float(t[k]), "step": float(step[k]), "row": int(rows[k] + 3)})
    ok = ~cut & both
    if ok.any():
        reading.jitter = max(reading.jitter, float(np.abs(step[ok] / dt - 1.0).max()))
    return both & ~cut


def _join(pieces: list, model, source: str, mapping: dict | None = None, signals: tuple = ()) -> FlightLog:
    """One ``FlightLog`` of the segments of every file (``Reading``s), with the counts of the reading; refused
    in one sentence where no file gave a usable segment."""
    segments = [s for piece in pieces for s in piece.segments]
    if not segments:
        if len(pieces) == 1:
            raise ReachsafeError(f"{pieces[0].source} has nothing usable: {pieces[0].skipped}")
        raise ReachsafeError(f"{source}: no file has a usable flight (" +
                             "; ".join(f"{p.name}: {p.skipped}" for p in pieces) + ")")
    if len(segments) < 2 and len(segments[0].rows) < 2 * MIN_SAMPLES:
        raise ReachsafeError(f"{source}: a single short trajectory cannot be split into fit and held-out data; "
                             "at least 2 are needed")
    flights = [s.flight for s in segments]
    steps = [dt for piece in pieces for dt in piece.steps]
    return FlightLog(_unique_ids(flights), tuple(s.t for s in segments), tuple(s.x for s in segments),
                     tuple(s.u for s in segments), float(np.median(steps)), tuple(model.states),
                     tuple(model.controls), flights=tuple(flights), origins=tuple(s.began for s in segments),
                     reading=_counts(pieces, segments, steps, mapping), others=_common_others(segments),
                     signal_names=tuple(signals), signals=tuple(s.w for s in segments) if signals else None,
                     signal_references=tuple(np.median(np.concatenate([s.w for s in segments]), axis=0).tolist()))


def _common_others(segments: list) -> tuple | None:
    """Per segment the other logged columns every segment has (None where they share none)."""
    names = set.intersection(*(set(s.others) for s in segments))
    return tuple({k: s.others[k] for k in sorted(names)} for s in segments) if names else None


def _unique_ids(flights: list) -> tuple:
    """A trajectory id per segment: its flight's, numbered ``flight:k`` where a flight has several segments."""
    counts = {f: flights.count(f) for f in set(flights)}
    seen, ids = {}, []
    for f in flights:
        seen[f] = seen.get(f, 0) + 1
        ids.append(f if counts[f] == 1 else f"{f}:{seen[f] - 1}")
    return tuple(ids)


def _counts(pieces: list, segments: list, steps: list, mapping: dict | None) -> dict:
    """The report's ``reading``: what the files used held and what was left out, with ``_extras``."""
    gaps = [g for piece in pieces for g in piece.gaps]
    short = [s for piece in pieces for s in piece.short]
    used = [p for p in pieces if p.segments]
    return {"files": len(pieces), "flights": sum(p.flights for p in used), "rows": sum(p.rows for p in used),
            "rows_used": int(sum(len(s.rows) for s in segments)),
            "outside_condition": sum(p.outside_condition for p in used),
            "gaps": len(gaps), "first_gaps": gaps[:5], "segments": len(segments),
            "short_segments": len(short), "short_rows": int(sum(s["samples"] for s in short)),
            "rate_hz": [round(1 / max(steps), 3), round(1 / min(steps), 3)],
            "jitter": max(p.jitter for p in pieces), **_extras(pieces, used, mapping)}


def _extras(pieces: list, used: list, mapping: dict | None) -> dict:
    """What only some readings have: rows outside another stream's times, rows at a control's bound (and what
    was done with them), the files skipped and why, notes (streams aligned, a Unix-time clock, a corrupt
    record) and the column mapping where it is not the identity."""
    extra = {"outside_streams": sum(p.unspanned for p in used), "missing_values": sum(p.missing for p in used),
             "at_bounds": sum(p.saturated for p in used),
             "saturated": pieces[0].policy,
             "skipped": [{"file": p.name, "reason": p.skipped} for p in pieces if not p.segments],
             "notes": list(dict.fromkeys(note for p in pieces for note in p.notes)),
             "columns": mapping if mapping and any(a != b for a, b in mapping.items()) else None}
    if not extra["at_bounds"]:
        del extra["saturated"]
    return {k: v for k, v in extra.items() if v}
