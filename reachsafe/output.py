"""Writing results: folders checked before any computation, JSON written atomically, figures closed after
saving. Used by the command line and the experiment scripts alike."""

import contextlib
import json
import math
import os
from pathlib import Path

import numpy as np

from reachsafe.errors import ReachsafeError


def jsonable(value):
    """``value`` as plain JSON types, non-finite floats written as strings ("inf", "nan"): JSON has no such
    numbers."""
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else str(value)
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (np.integer, np.bool_)):
        return value.item()
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    return value


def prepare_folder(out_dir) -> Path:
    """Create the output folder and check that it takes files."""
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / ".reachsafe-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as err:
        raise ReachsafeError(f"cannot write results to {str(out_dir)!r}: {err.strerror}") from None
    return out_dir


LOCK = ".reachsafe-lock"
"""The file an output folder's lock is held on (``locked``)."""


@contextlib.contextmanager
def locked(out_dir):
    """Hold ``out_dir`` for one run: a second run into the same folder (appending to the same checkpoints) is
    refused while this one writes. The lock is the operating system's (``flock``), so it goes with the process
    however that ends.

    Raises
    ------
    ReachsafeError
        Another run holds the folder.

    Examples
    --------
    >>> folder = tempfile.mkdtemp()
    >>> with locked(folder):
    ...     with locked(folder):
    ...         pass
    Traceback (most recent call last):
    reachsafe.errors.ReachsafeError: the output folder ... is in use by another run (process ...): wait for it ...
    """
    import fcntl
    folder = prepare_folder(out_dir)
    handle = open(folder / LOCK, "a+")
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "unknown"
            raise ReachsafeError(f"the output folder {str(folder)!r} is in use by another run (process {holder}): "
                                 "wait for it to finish, or give another --out") from None
        handle.seek(0)
        handle.truncate()
        handle.write(str(os.getpid()))
        handle.flush()
        yield folder
    finally:
        handle.close()


def write_json(path, data: dict) -> None:
    """Write ``path`` atomically: a reader sees the old file or the complete new one."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(json.dumps(jsonable(data), indent=2, allow_nan=False) + "\n")
        os.replace(tmp, path)
    except OSError as err:
        raise ReachsafeError(f"cannot write {str(path)!r}: {err.strerror}") from None


def save_figure(fig, path, dpi: int = 130) -> None:
    import matplotlib.pyplot as plt
    try:
        fig.savefig(path, dpi=dpi)
    except OSError as err:
        raise ReachsafeError(f"cannot write {str(path)!r}: {err.strerror}") from None
    finally:
        plt.close(fig)


def save_image(path, rgb) -> None:
    """An RGB uint8 image (height, width, 3) as PNG."""
    import matplotlib.image
    try:
        matplotlib.image.imsave(path, np.asarray(rgb, dtype=np.uint8))
    except OSError as err:
        raise ReachsafeError(f"cannot write {str(path)!r}: {err.strerror}") from None


def write_study(study, result, out_dir, max_witnesses: int = 100, provenance: dict | None = None,
                summary: str | None = None) -> Path:
    """``results.json``, the case's ``figure.png`` and ``area-curve.png`` of a study run into ``out_dir``, the
    trajectories of SPEC's first ``max_witnesses`` witnesses (``witnesses.npz``) and ``report.html``;
    results.json is written before the report and after everything else, so it exists only when the results
    are complete. ``provenance`` (``reachsafe.provenance.provenance``) and the ``summary`` the command printed
    are recorded in it under those keys."""
    from reachsafe.report import write_report
    out_dir = prepare_folder(out_dir)
    _study_figures(study, result, out_dir)
    _witness_trajectories(result, out_dir, max_witnesses)
    extra = {key: value for key, value in (("summary", summary), ("provenance", provenance)) if value is not None}
    write_json(out_dir / "results.json", {**result.to_json(max_witnesses), **extra})
    write_report(out_dir)
    return out_dir


def _study_figures(study, result, out_dir: Path) -> None:
    """The case's figure, the area curve, the falsification's convergence and the stages' own files."""
    from reachsafe.plotting import area_curve_figure, convergence_figure
    if study.figure is not None:
        save_figure(study.figure(study, result), out_dir / "figure.png")
    if result.area_curve:
        save_figure(area_curve_figure(result), out_dir / "area-curve.png")
    if result.falsification is not None and "d_b" in result.estimates:
        save_figure(convergence_figure(result), out_dir / "falsification.png")
    for name, content in result.files.items():
        path = out_dir / name
        prepare_folder(path.parent)
        if isinstance(content, np.ndarray):
            save_image(path, content)
        else:
            save_figure(content, path)


def _witness_trajectories(result, out_dir: Path, max_witnesses: int) -> None:
    """The model's and the system's outputs of SPEC's first ``max_witnesses`` witnesses, for the report."""
    from reachsafe.report import TRAJECTORIES
    spec = result.estimates.get("d_b")
    shown = [] if spec is None else [w for w in spec.witnesses[:max_witnesses] if w.model_outputs is not None]
    if shown:
        try:
            np.savez_compressed(out_dir / TRAJECTORIES, index=np.array([w.index for w in shown]),
                                model=np.stack([w.model_outputs for w in shown]),
                                system=np.stack([w.system_outputs for w in shown]))
        except OSError as err:
            raise ReachsafeError(f"cannot write {str(out_dir / TRAJECTORIES)!r}: {err.strerror}") from None


def write_identification(report, figure, out_dir, provenance: dict | None = None) -> Path:
    """An identification's ``figure.png``, ``report.json`` (``report``, an ``IdentificationReport``, with
    ``provenance`` under that key) and ``report.html`` in ``out_dir``."""
    from reachsafe.report import write_report
    out_dir = prepare_folder(out_dir)
    save_figure(figure, out_dir / "figure.png", dpi=120)
    data = report.to_json()
    write_json(out_dir / "report.json", data if provenance is None else {**data, "provenance": provenance})
    write_report(out_dir)
    return out_dir
