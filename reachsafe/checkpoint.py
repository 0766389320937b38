"""Checkpoints of long estimates: every finished system execution is appended to a JSON-lines file, so a run that
is interrupted (Ctrl-C, a lost machine) resumes where it stopped and gives the same result.

The first line holds the settings the estimate was started with and its identity: a digest of everything the
outputs depend on (the model, the spec, the environment distribution, the controllers, the system and its
timeout, reachsafe's version and source; ``reachsafe.fingerprint``). A later run whose settings or identity
differ is refused, naming what differs. Each further line is one finished sample: its index, the tightening d
it was drawn for, its initial state and scenario parameters, the seed that reproduces its controller, the
system's outputs (or the failure message); its scores follow from them (the estimator computes them once, for
all samples together, when a batch has run). Lines are flushed as written; a line cut short by a crash is
ignored on reading (its sample is executed again).
"""

import json
from pathlib import Path

import numpy as np

from reachsafe.errors import ReachsafeError
from reachsafe.files import jsonable

FORMAT = 3


class Checkpoint:
    """An append-only record of finished samples at ``path`` for an estimate with ``settings`` (a JSON-ready
    dict: metric, seed, N and whatever defines the study). The estimator ``bind``s it to the identity of what it
    runs (model, spec, controllers, environments, system, reachsafe's code) before it reads or writes a sample,
    so a resume can never reuse the outputs of something else.

    Parameters
    ----------
    path : str or Path
        The file (created at the first sample; an existing one is read and resumed).
    settings : dict
        What the run is, beyond what ``bind`` checks.

    Raises
    ------
    ReachsafeError
        A file that cannot be read or written, is not a checkpoint, was written by another version of
        reachsafe, or was made with other settings or for another model, spec, controller or system (naming
        what differs).

    Examples
    --------
    >>> from reachsafe import estimate
    >>> from reachsafe.cases.examples import drifting_integrator
    >>> from reachsafe.checkpoint import Checkpoint
    >>> problem, system = drifting_integrator()
    >>> import pathlib, tempfile
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "spec.jsonl"
    >>> first = estimate(problem, system, size=50, seed=0, checkpoint=Checkpoint(path, {"run": "doc"}))
    >>> again = estimate(problem, system, size=50, seed=0, checkpoint=Checkpoint(path, {"run": "doc"}))
    >>> again.value == first.value
    True
    >>> estimate(problem, system, size=50, seed=1, checkpoint=Checkpoint(path, {"run": "doc"}))
    Traceback (most recent call last):
    reachsafe.errors.ReachsafeError: checkpoint ... was made ...
    """

    def __init__(self, path, settings: dict):
        self.path, self.settings = Path(path), jsonable(settings)
        self.records: dict[tuple[int, float], dict] = {}
        self.identity: dict | None = None
        if self.path.exists():
            self._load()

    def _load(self) -> None:
        try:
            lines = self.path.read_text().splitlines()
        except (OSError, UnicodeDecodeError) as err:
            raise ReachsafeError(f"cannot read checkpoint {str(self.path)!r}: {err}") from None
        try:
            header = json.loads(lines[0]) if lines else None
        except json.JSONDecodeError:
            header = None
        if not isinstance(header, dict) or "reachsafe_checkpoint" not in header:
            raise ReachsafeError(f"{str(self.path)!r} is not a reachsafe checkpoint; remove it or choose another "
                                 "output folder")
        if header["reachsafe_checkpoint"] != FORMAT:
            raise ReachsafeError(f"checkpoint {str(self.path)!r} was written by another version of reachsafe "
                                 f"(format {header['reachsafe_checkpoint']!r}, this one reads {FORMAT}); remove it")
        if header.get("settings") != self.settings:
            theirs = header.get("settings") or {}
            changed = sorted(k for k in set(theirs) | set(self.settings) if theirs.get(k) != self.settings.get(k))
            raise ReachsafeError(f"checkpoint {str(self.path)!r} was made with other settings (differing: "
                                 f"{', '.join(changed)}); rerun with the same settings to resume, or remove it")
        self.identity = header.get("identity")
        for line in lines[1:]:
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut short by a crash: that sample runs again
            self.records[(int(record["index"]), float(record["d"]))] = record

    def bind(self, identity: dict) -> None:
        """Tie the checkpoint to ``identity`` (name -> digest of what the outputs depend on): a new file gets its
        header; an existing one must have been made for the same identity."""
        if self.identity is not None:
            changed = sorted(k for k in set(self.identity) | set(identity) if self.identity.get(k) != identity.get(k))
            if changed:
                raise ReachsafeError(f"checkpoint {str(self.path)!r} was made for another {', '.join(changed)} (its "
                                     "outputs are not this run's); remove it or choose another output folder")
            return
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path, "w") as f:
                f.write(json.dumps({"reachsafe_checkpoint": FORMAT, "settings": self.settings,
                                    "identity": identity}) + "\n")
        except OSError as err:
            raise ReachsafeError(f"cannot write checkpoint {str(self.path)!r}: {err.strerror}") from None
        self.identity = dict(identity)

    def __len__(self) -> int:
        return len(self.records)

    def get(self, index: int, d: float):
        """(outputs (H+1, n_y) or None, failure message or None, x0) of a finished sample, or None."""
        record = self.records.get((int(index), float(d)))
        if record is None:
            return None
        outputs = None if record["outputs"] is None else np.asarray(record["outputs"], dtype=float)
        return outputs, record["failure"], record["x0"]

    def append(self, *, index: int, d: float, x0, scenario: dict, seed: int, outputs, failure) -> None:
        if self.identity is None:
            raise ReachsafeError("a checkpoint must be bound to what it records (Checkpoint.bind) before appending")
        record = jsonable({"index": int(index), "d": float(d), "x0": np.asarray(x0), "scenario": scenario,
                         "seed": int(seed), "outputs": None if outputs is None else np.asarray(outputs),
                         "failure": failure})
        self.records[(int(index), float(d))] = record
        with open(self.path, "a") as f:
            f.write(json.dumps(record) + "\n")
            f.flush()
