"""Crazyflie micro-SD card logs (the uSD deck's binary files), read as they come off the card.

The format, as the firmware's logger writes it (versions 1 and 2): the byte 0xBC; the version (uint16) and the
number of event types (uint16); for each event type its id (uint16), its name (NUL-terminated), the number of
its variables (uint16) and each variable as ``group.name(t)`` (NUL-terminated; ``t`` a struct type character);
then the records, each an event id (uint16), a time stamp (uint32 milliseconds in version 1, uint64
microseconds in version 2) and the event's values packed little-endian in the header's order; last, the CRC-32
of everything before it (uint32). Every integer is little-endian.

An event type is a *stream*: ``fixedFrequency`` samples at the logger's rate, event streams (a motion-capture
pose, a set-point) at their own times. ``read_usd_log`` returns each stream's times (seconds) and columns under
the variables' own names (``stateEstimate.z``). A record whose event id the header does not know, or that runs
past the end, is corrupt: it is reported with its byte offset and the reader goes on from the next offset where
two records in a row are plausible (known ids, time stamps that do not go back); a CRC that does not match is
reported too.
"""

import dataclasses
import struct
import zlib
from pathlib import Path

import numpy as np

from reachsafe.errors import ReachsafeError

MAGIC = 0xBC
VERSIONS = {1: ("<HI", 1e-3), 2: ("<HQ", 1e-6)}
"""Per version: the record head (event id, time stamp) and the time stamp's unit in seconds."""
TYPES = "bBhHiIqQefd"
"""The struct type characters a variable may have."""
MAX_JUMP = 3600.0
"""Seconds a plausible record's time stamp may lie after the last one (a resynchronisation's test)."""


@dataclasses.dataclass(frozen=True)
class Stream:
    """One event type of a log: its ``time`` (seconds, as the vehicle's clock counts them), its ``columns`` by
    variable name (``group.name``), one value per record, and each variable's struct type character
    (``kinds``: ``f`` a float, ``H`` a uint16, ...)."""

    name: str
    time: np.ndarray
    columns: dict
    kinds: dict


@dataclasses.dataclass(frozen=True)
class UsdLog:
    """A micro-SD log: its format ``version``, its ``streams`` by name (those with at least one record), whether
    its CRC matched, and the ``corrupt`` records skipped: (byte offset, what was wrong)."""

    version: int
    streams: dict
    crc_ok: bool
    corrupt: tuple


@dataclasses.dataclass(frozen=True)
class _EventType:
    name: str
    variables: tuple
    codes: str
    layout: struct.Struct


def is_usd_log(head: bytes) -> bool:
    """Does ``head``, the first bytes of a file, begin a micro-SD log (the magic byte, a known version, at least
    one event type)?

    Examples
    --------
    >>> from reachsafe.identification.cfusd import is_usd_log
    >>> is_usd_log(bytes([0xBC, 2, 0, 1, 0])), is_usd_log(b"t,z,vz")
    (True, False)
    """
    if len(head) < 5 or head[0] != MAGIC:
        return False
    version, types = struct.unpack_from("<HH", head, 1)
    return version in VERSIONS and types >= 1


def read_usd_log(path) -> UsdLog:
    """Read the micro-SD log at ``path`` (module docstring).

    Raises
    ------
    ReachsafeError
        A file that is not such a log or whose header cannot be read, naming the file and the byte offset.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from reachsafe.identification.cfusd import example_log, read_usd_log
    >>> path = Path(tempfile.mkdtemp()) / "log00"
    >>> path.write_bytes(example_log())
    92
    >>> log = read_usd_log(path)
    >>> log.streams["fixedFrequency"].columns["stateEstimate.z"].tolist(), log.crc_ok, log.corrupt
    ([0.5, 0.75], True, ())
    """
    data = Path(path).read_bytes()
    if not is_usd_log(data[:5]):
        raise ReachsafeError(f"{str(path)!r} is not a Crazyflie micro-SD log (its first byte is not 0xBC followed "
                             "by a known format version)")
    version, count = struct.unpack_from("<HH", data, 1)
    types, offset = _header(data, count, str(path))
    head, unit = VERSIONS[version]
    end = len(data) - 4
    crc_ok = end >= offset and zlib.crc32(data[:end]) == struct.unpack_from("<I", data, end)[0]
    records = {event: ([], []) for event in types}
    corrupt, last = [], -np.inf
    while offset < end:
        record = _record(data, offset, end, types, head, last, unit)
        if record is None:
            found = _resync(data, offset + 1, end, types, head, last, unit)
            corrupt.append((offset, "an unknown event id or a record past the end"))
            if found is None:
                break
            offset = found
            continue
        event, stamp, values, offset = record
        last = stamp
        records[event][0].append(stamp)
        records[event][1].append(values)
    streams = {}
    for event, (times, values) in records.items():
        if times:
            kind = types[event]
            table = np.array(values, dtype=float).reshape(len(times), len(kind.variables))
            streams[kind.name] = Stream(kind.name, np.array(times) * unit,
                                        {v: table[:, j] for j, v in enumerate(kind.variables)},
                                        dict(zip(kind.variables, kind.codes)))
    return UsdLog(version, streams, bool(crc_ok), tuple(corrupt))


def _header(data: bytes, count: int, source: str) -> tuple[dict, int]:
    """The event types by id, and the offset of the first record."""
    offset, types = 5, {}
    try:
        for _ in range(count):
            event, = struct.unpack_from("<H", data, offset)
            name, offset = _string(data, offset + 2)
            n, = struct.unpack_from("<H", data, offset)
            offset += 2
            variables, codes = [], "<"
            for _ in range(n):
                text, offset = _string(data, offset)
                if len(text) < 4 or text[-3] != "(" or text[-1] != ")" or text[-2] not in TYPES:
                    raise ValueError(f"variable {text!r} is not written as group.name(type)")
                variables.append(text[:-3])
                codes += text[-2]
            types[event] = _EventType(name, tuple(variables), codes[1:], struct.Struct(codes))
    except (struct.error, ValueError, UnicodeDecodeError) as err:
        raise ReachsafeError(f"{source}: the micro-SD log's header cannot be read at byte {offset} ({err})") from None
    return types, offset


def _string(data: bytes, offset: int) -> tuple[str, int]:
    end = data.index(b"\0", offset)
    return data[offset:end].decode("utf-8"), end + 1


def _record(data, offset, end, types, head, last, unit):
    """The record at ``offset`` (event id, time stamp, values, the next offset), or None where it is not one."""
    size = struct.calcsize(head)
    if offset + size > end:
        return None
    event, stamp = struct.unpack_from(head, data, offset)
    kind = types.get(event)
    if kind is None or offset + size + kind.layout.size > end or stamp < last or \
            (np.isfinite(last) and (stamp - last) * unit > MAX_JUMP):
        return None
    return event, stamp, kind.layout.unpack_from(data, offset + size), offset + size + kind.layout.size


def _resync(data, offset, end, types, head, last, unit) -> int | None:
    """The next offset from ``offset`` where two plausible records follow each other (or one ends the file)."""
    for start in range(offset, end):
        first = _record(data, start, end, types, head, last, unit)
        if first is not None and (first[3] == end or _record(data, first[3], end, types, head, first[1], unit)):
            return start
    return None


def encode(streams: dict, version: int = 2) -> bytes:
    """The bytes of a micro-SD log of ``streams`` ({name: (times [s], {"group.name": (type character,
    values)})}, event ids in order from 1), its records in time order, with its CRC: what the card would hold
    (for examples and tests of readers)."""
    head, unit = VERSIONS[version]
    header = struct.pack("<BHH", MAGIC, version, len(streams))
    records = []
    for event, (name, (times, variables)) in enumerate(streams.items(), start=1):
        header += struct.pack("<H", event) + name.encode() + b"\0" + struct.pack("<H", len(variables))
        header += b"".join(f"{v}({code})".encode() + b"\0" for v, (code, _) in variables.items())
        layout = struct.Struct("<" + "".join(code for code, _ in variables.values()))
        for k, t in enumerate(times):
            stamp = int(round(t / unit))
            values = [int(vs[k]) if code not in "efd" else float(vs[k]) for code, vs in variables.values()]
            records.append((stamp, event, struct.pack(head, event, stamp) + layout.pack(*values)))
    payload = header + b"".join(r[2] for r in sorted(records, key=lambda r: (r[0], r[1])))
    return payload + struct.pack("<I", zlib.crc32(payload))


def example_log(version: int = 2) -> bytes:
    """A small micro-SD log: one ``fixedFrequency`` stream of ``stateEstimate.z`` (float) and ``pm.vbatMV``
    (uint16), two records 4 ms apart (for examples and tests)."""
    return encode({"fixedFrequency": ((0.100, 0.104), {"stateEstimate.z": ("f", (0.5, 0.75)),
                                                         "pm.vbatMV": ("H", (4100, 4090))})}, version)
