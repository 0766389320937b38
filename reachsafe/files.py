"""Files of a run: output folders checked before any computation and locked for one run, JSON written
atomically, figures closed after saving. A leaf of the package: it imports nothing of reachsafe but its
errors."""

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
    >>> import tempfile
    >>> from reachsafe.files import locked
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
