"""The command lines the README and the documentation show, found by parsing the documents, and how each is run
small.

The commands are found in shell blocks and in inline code that starts like a command, on the pages as rendered
(so the command lines that made the result files count too). Each runs in a subprocess in a fresh folder that
has the repository's grids, tests and experiments, with its size made small by the rules below (``--samples``,
``--falsify``, grids, flight counts, and for an ``identify`` whose output no test checks, two candidates) and every
other flag kept: ``--workers 2`` starts worker processes,
``--scheduler`` talks to a local Dask scheduler. ``test_documented_commands`` runs every one of them but those
a case's own test runs and checks (``CHECKED_IN``).
"""

import dataclasses
import glob
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

sys.path.insert(0, str(ROOT / "docs"))
import render  # noqa: E402

PREFIXES = ("python -m reachsafe ", "reachsafe ", "python experiments/")
QUADROTOR_GRID = "grids/quadrotor_vertical_coarse.toml"
TINY_GRID = "tests/data/quadrotor_vertical_tiny.toml"
SMALL_STUDY = ["--samples", "16", "--grid", QUADROTOR_GRID, "--quiet"]


@dataclasses.dataclass(frozen=True)
class Size:
    """How a command is made small: ``always`` options are set (added or replaced), ``if_given`` ones replaced
    only where the command gives them (a ``--falsify`` budget), ``flags`` added; ``before`` is a command run
    first in the same folder (a report needs a finished run)."""

    always: dict = dataclasses.field(default_factory=dict)
    if_given: dict = dataclasses.field(default_factory=dict)
    flags: tuple = ()
    before: tuple = ()
    unchecked: dict = dataclasses.field(default_factory=dict)
    """Options also set where only the command's running is tested, not what it wrote (``CHECKED_IN``)."""


SIZES = {
    "quadrotor": Size({"--samples": ["16"], "--grid": [QUADROTOR_GRID]}, {"--falsify": ["6"]}),
    "running-example": Size({"--samples": ["16"]}, {"--falsify": ["6"]}),
    "lane-keeping": Size({"--samples": ["2"], "--grid": ["grids/lane_keeping_viability_coarse.toml"],
                          "--witness-frames": ["1"]}, {"--falsify": ["2"]}),
    "rotorpy-loop": Size({"--samples": ["4"], "--flights": ["6"], "--empirical": ["4"], "--grid": [TINY_GRID]},
                         {"--falsify": ["4"]}),
    "quadrotor-3d": Size({"--samples": ["4"], "--flights": ["4"], "--empirical": ["4"], "--axis-points": ["25"]},
                         {"--falsify": ["4"]}),
    "identify": Size({"--grid-points": ["21"]},  # enough nodes for the grid to cover X0 with margin
                     unchecked={"--candidates": ["linear_drag", "quadratic_drag"]}),  # in both models' catalogs
    "report": Size(before=("python", "-m", "reachsafe", "quadrotor", "--case", "optimistic", *SMALL_STUDY,
                           "--out", "{0}")),
    "experiments/quadrotor_figures.py": Size({"--samples": ["16"], "--grid": [QUADROTOR_GRID]}),
    "experiments/car_example.py": Size({"--samples": ["16"]}, flags=("--coarse",)),
    "experiments/identify_example.py": Size({"--flights": ["8"], "--grid-points": ["21"]}),
    "experiments/logger_500hz.py": Size({"--flights": ["2"], "--seconds": ["1"], "--grid-points": ["21"]}),
    "experiments/protocols.py": Size({"--protocols": ["1"], "--samples": ["5000"]}, {"--effects": ["gravity_bias"]}),
    "experiments/running_example_search.py": Size({"--seeds": ["0"], "--grid": ["81", "40"],
                                                   "--budget-scale": ["0.02"]}),
    "experiments/benchmark.py": Size({"--sizes": ["31"], "--samples": ["16"], "--flights": ["4"], "--repeats": ["1"],
                                      "--executor-samples": ["2"], "--lane-samples": ["2"],
                                      "--axis-points": ["17"], "--candidates": ["actuator_lag", "quadratic_drag"]}),
    "experiments/report_screenshot.py": Size(before=("python", "-m", "reachsafe", "quadrotor", "--case",
                                                     "optimistic", *SMALL_STUDY, "--out", "{0}")),
}
"""Per program (a ``reachsafe`` subcommand or an experiment script), how it is made small."""


def commands_in(text: str) -> list[str]:
    """The command lines of a document: shell blocks (continuation lines joined, ``&&`` chains split, a trailing
    ``&`` and comments dropped) and inline code that starts like a command (a bare ``reachsafe NAME`` names a
    command, it is not a command line)."""
    found = []
    for block in re.findall(r"```(?:bash|sh|console)\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            tokens, part = shlex.split(line, comments=True), []
            for token in [*tokens, "&&"]:
                if token == "&&":
                    found.append(shlex.join(part[:-1] if part[-1:] == ["&"] else part))
                    part = []
                else:
                    part.append(token)
    stripped = re.sub(r"```.*?```", "", text, flags=re.S)
    found += [c for c in re.findall(r"`([^`\n]+)`", stripped) if not re.fullmatch(r"reachsafe [\w-]+", c)]
    return [c for c in found if c.startswith(PREFIXES)]


def documents() -> dict:
    """README.md as written and every page as rendered from the result files."""
    runs = render.read_runs()
    pages = {"README.md": (ROOT / "README.md").read_text()}
    for page in sorted((ROOT / "docs").rglob("*.md")):
        if "results" not in page.relative_to(ROOT / "docs").parts:
            pages[str(page.relative_to(ROOT))] = render.render(render.split_front_matter(page.read_text())[1], runs)
    return pages


def program(argv: list[str]) -> str:
    return argv[argv.index("reachsafe") + 1] if argv[0] == "reachsafe" or argv[:3] == ["python", "-m", "reachsafe"] \
        else argv[1]


def normalised(command: str) -> list[str]:
    """``command`` as an argument list: ``reachsafe`` as ``python -m reachsafe``, globs expanded."""
    argv = shlex.split(command)
    if argv[0] == "reachsafe":
        argv = ["python", "-m", *argv]
    return [a for arg in argv for a in (sorted(glob.glob(arg, root_dir=ROOT)) or [arg] if glob.has_magic(arg)
                                        else [arg])]


def collected() -> dict:
    """Each distinct command (commands that differ only in ``--out`` are one) -> (its text, where it is)."""
    out = {}
    for source, text in documents().items():
        for command in commands_in(text):
            argv = normalised(command)
            key = " ".join(a for i, a in enumerate(argv) if a != "--out" and (i == 0 or argv[i - 1] != "--out"))
            out.setdefault(key, (command, source))
    return out


COMMANDS = collected()


def small(argv: list[str], size: Size) -> list[str]:
    """``argv`` with ``size``'s options set, every other flag kept."""
    out, i = [], 0
    while i < len(argv):
        arg = argv[i]
        name = arg.partition("=")[0]
        if name in size.always or name in size.if_given:
            values = (size.always | size.if_given)[name]
            n = 1
            while i + n < len(argv) and not argv[i + n].startswith("--"):
                n += 1
            out += [name, *values]
            i += n
            continue
        out.append(arg)
        i += 1
    for name, values in size.always.items():
        if name not in out:
            out += [name, *values]
    return out + [f for f in size.flags if f not in out]


def run(argv: list[str], cwd: Path, where: str, command: str) -> subprocess.CompletedProcess:
    executable = [sys.executable, *argv[1:]]
    done = subprocess.run(executable, cwd=cwd, capture_output=True, text=True, timeout=1500)
    if done.returncode != 0:
        lines = [line for line in done.stderr.splitlines() if line.strip()]
        errors = [line for line in lines if "error" in line.lower()] or lines[-1:]
        first = lines[-1] if errors and errors[0].startswith("Traceback") else (errors[0] if errors else "")
        pytest.fail(f"`{command}` ({where}) failed with exit status {done.returncode}: {first}", pytrace=False)
    return done


CHECKED_IN = {
    "quadrotor-3d loop": ("test_quadrotor_3d.py", ("quadrotor-3d", "--workers 2")),
    "rotorpy loop": ("test_rotorpy_loop.py", ("rotorpy-loop", "--workers 2")),
    "crazyswarm2 logs": ("test_real_logs.py", ("identify", "crazyswarm2-tools/log22.csv")),
}
"""Documented commands whose small run a case's own test makes (``run_documented`` with the label) and then
checks what it wrote, so that each runs once in the suite: label -> (the test module, words that pick the one
documented command, ``checked_key``)."""


def checked_key(label: str) -> str:
    """The one key of ``COMMANDS`` that the ``CHECKED_IN`` entry ``label`` picks."""
    words = CHECKED_IN[label][1]
    keys = [key for key in COMMANDS if all(word in key for word in words)]
    assert len(keys) == 1, f"{label!r} ({words}) picks {len(keys)} documented commands, not one: {keys}"
    return keys[0]


def prepare(folder: Path) -> Path:
    """``folder`` with the repository's grids, tests and experiments (the documents' relative paths)."""
    for name in ("grids", "tests", "experiments"):
        (folder / name).symlink_to(ROOT / name)
    return folder


def run_documented(key: str, folder: Path, scheduler: str | None = None) -> tuple[Path | None, str]:
    """The documented command ``key`` (a key of ``COMMANDS``, or a label of ``CHECKED_IN``) run in the fresh
    ``folder``, made small by its
    program's ``SIZES`` rule (a command it needs run first, a ``--scheduler`` address replaced by ``scheduler``).
    Returns (the folder it wrote: the one its ``--out`` names, or without one the one folder it made under
    ``results/``, the command line's default, else None; what it printed)."""
    command, where = COMMANDS[checked_key(key) if key in CHECKED_IN else key]
    argv = normalised(command)
    size = SIZES.get(program(argv))
    if size is None:
        pytest.fail(f"`{command}` ({where}) has no size rule in {Path(__file__).name}", pytrace=False)
    argv = small(argv, size if key in CHECKED_IN else dataclasses.replace(size, always=size.always | size.unchecked))
    if "--scheduler" in argv:
        argv[argv.index("--scheduler") + 1] = scheduler
    if size.before:  # the folder the command reads, made by a small run first
        start = argv.index(program(argv)) + 1
        target = next(a for a in argv[start:] if not a.startswith("-"))
        run([a.format(target) for a in size.before], folder, where, command)
    printed = run(argv, folder, where, command).stdout
    if "--out" in argv:
        return folder / argv[argv.index("--out") + 1], printed
    made = sorted((folder / "results").glob("*"))
    return (made[0] if len(made) == 1 else None), printed


