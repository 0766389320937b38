"""The documentation's numbers, rendered from the files the runs wrote.

Every full-size run the documentation reports writes its ``results.json`` (or ``report.json``) into
``docs/results/<run>/``, with its ``provenance`` (command line, code version, date, machine, wall time). A page
is a Jinja template: ``r["quadrotor-optimistic"].d_b | f(3)`` is that file's ``d_b`` with three decimals, so
rerunning a run's command and building the documentation again updates every page; nothing is typed by hand.
The README's generated blocks (between ``<!-- generated: NAME -->`` and ``<!-- end: NAME -->``) are rendered
the same way (``python docs/render.py`` rewrites them; the docs build does so too, and a test checks that they
are current).

``hand_typed`` finds numbers in a page's source that do not come from a file: a measured value must be an
expression of a result file, an input of a run (a parameter, a value quoted from the paper) is declared in the
page's front matter (``inputs:``).
"""

import json
import math
import re
import sys
from pathlib import Path

import jinja2
import numpy as np

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
RESULTS = DOCS / "results"
README = ROOT / "README.md"


class RenderError(Exception):
    """A page asks for a result that no file has."""


class Value:
    """A result file's JSON, read by attribute or by key; a missing entry is an error naming its path."""

    def __init__(self, data, path: str):
        self._data, self._path = data, path

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return self[name]

    def __getitem__(self, key):
        data = self._data
        if isinstance(data, list) and isinstance(key, int) and -len(data) <= key < len(data):
            return wrap(data[key], f"{self._path}[{key}]")
        if isinstance(data, dict) and key in data:
            return wrap(data[key], f"{self._path}.{key}")
        raise RenderError(f"{self._path} has no entry {key!r}")

    def __contains__(self, key):
        return isinstance(self._data, dict) and key in self._data

    def __iter__(self):
        items = self._data if isinstance(self._data, list) else list(self._data)
        return iter([wrap(v, f"{self._path}[{i}]") for i, v in enumerate(items)] if isinstance(self._data, list)
                    else items)

    def __len__(self):
        return len(self._data)

    def items(self):
        return [(k, wrap(v, f"{self._path}.{k}")) for k, v in self._data.items()]

    def keys(self):
        return list(self._data)

    @property
    def raw(self):
        return self._data

    def __str__(self):
        return str(self._data)


def wrap(value, path: str):
    return Value(value, path) if isinstance(value, (dict, list)) else value


def read_runs(folder: Path = RESULTS) -> dict:
    """Every run under ``folder``: its name (the folder's) -> its result file, as a ``Value``."""
    runs = {}
    for path in sorted(folder.glob("*/results.json")) + sorted(folder.glob("*/report.json")):
        runs[path.parent.name] = Value(json.loads(path.read_text()), f"docs/results/{path.parent.name}/{path.name}")
    return runs


def number(value) -> float:
    if isinstance(value, str) and value in ("inf", "-inf", "nan"):
        return float(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise RenderError(f"expected a number, got {value!r}")
    return float(value)


def fixed(value, digits: int = 3) -> str:
    """``value`` with ``digits`` decimals."""
    return f"{number(value):.{digits}f}"


def significant(value, digits: int = 4) -> str:
    """``value`` with ``digits`` significant digits."""
    return f"{number(value):.{digits}g}"


def percent(value, digits: int = 0) -> str:
    """A fraction as a percentage."""
    return f"{100 * number(value):.{digits}f} %"


def signed_percent(value, digits: int = 0) -> str:
    """A relative change as a signed percentage."""
    return f"{100 * number(value):+.{digits}f} %"


def duration(seconds) -> str:
    """Seconds as "1 h 02 min", "23 min 37 s" or "9.5 s"."""
    s = number(seconds)
    if s < 60:
        return f"{s:.1f} s"
    if s < 3600:
        return f"{int(s // 60)} min {int(round(s % 60)):02d} s"
    return f"{int(s // 3600)} h {int(round(s % 3600 / 60)):02d} min"


def provenance(run: Value) -> str:
    """One line: the command that made the run's file, its code version, date, machine and wall time."""
    p = run.provenance
    machine = p.machine
    return (f"Made by `{p.command}` (reachsafe {p.code_version}, {p.date[:10]}, {machine.system}, "
            f"{machine.cpus} cores, JAX {machine.jax} on {'/'.join(machine.devices)}; "
            f"wall time {duration(p.wall_seconds)}).")


def first_exceeding(trace, level) -> str:
    """The executions after which a falsification's trace first exceeds ``level`` ("—" where it never does)."""
    for point in trace:
        if number(point["d_f"]) > number(level):
            return str(point["executions"])
    return "—"


def identify_summary(run: Value) -> str:
    """The sentence ``reachsafe identify`` prints, made from the run's report.json."""
    from reachsafe.identification import summary
    return summary(run.raw)


def effect_curve(run: Value, name: str) -> Value:
    """The curve of effect ``name`` in an identification report: its own where it is named, else the one it draws
    together with a confounded partner."""
    for effect in run.effects:
        if effect.name == name and "curve" in effect:
            return effect.curve
    for group in run.confounded:
        if name in group.effects.raw and "curve" in group:
            return group.curve
    raise RenderError(f"{run._path} has no curve of {name}")


def curve_at(curve: Value, x) -> float:
    """A reported curve's value at ``x`` within its range (linear between its points)."""
    points = [number(v) for v in curve.x.raw]
    if not points[0] <= number(x) <= points[-1]:
        raise RenderError(f"{x} is outside the curve's range [{points[0]}, {points[-1]}]")
    return float(np.interp(number(x), points, [number(v) for v in curve.value.raw]))


def protocol_table(run: Value, subject: str = "truth") -> str:
    """The table of a protocol sweep's rows (``experiments/protocols.py``)."""
    from reachsafe.cases.quadrotor.protocols import table
    return table(run.rows.raw, subject)


def cli_reference() -> str:
    """The command line's help, generated from its parser: ``reachsafe --help`` and each subcommand's."""
    from reachsafe import cli
    parser = cli.build_parser()
    parts = ["## reachsafe", "", "```text", parser.format_help().rstrip(), "```", ""]
    subparsers = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, sub in subparsers.choices.items():
        parts += [f"## reachsafe {name}", "", "```text", sub.format_help().rstrip(), "```", ""]
    return "\n".join(parts)


CASE_ROWS = (
    ("quadrotor-conservative", "cases/quadrotor.md", "Quadrotor, conservative model (Section 7.1)"),
    ("quadrotor-optimistic", "cases/quadrotor.md", "Quadrotor, optimistic model (Section 7.1)"),
    ("running-example", "cases/running-example.md", "Running example, LQR (Sections 4, 6)"),
    ("lane-keeping", "cases/lane-keeping.md", "Lane keeping, camera in the loop (Section 7.2)"),
    ("rotorpy-loop", "cases/rotorpy-loop.md", "RotorPy: SPEC, identify, extend, SPEC"),
    ("quadrotor-3d", "cases/quadrotor-3d.md", "RotorPy in a room, 6-D sets by decomposition"),
)


def headline_table(runs: dict, prefix: str = "") -> str:
    """One row per case: N, d^b, the areas of E_spec(0) and E_spec(d^b), the system's violations, each row
    linking to its page (``prefix`` before the page's path)."""
    rows = ["| case | N | d^b | E_spec(0) | E_spec(d^b) | system violations |", "|---|---|---|---|---|---|"]
    for name, page, title in CASE_ROWS:
        if name not in runs:
            raise RenderError(f"the headline table needs docs/results/{name}/results.json")
        r = runs[name]
        violations = r.counts.spec.system_violations
        rows.append(f"| [{title}]({prefix}{page}) | {r.n_samples} | {fixed(r.d_b)} | {fixed(r.area.E_spec_0)} | "
                    f"{fixed(r.area.E_spec_d_b)} | {violations} of {r.n_samples} |")
    return "\n".join(rows)


def environment(runs: dict) -> jinja2.Environment:
    env = jinja2.Environment(undefined=jinja2.StrictUndefined, keep_trailing_newline=True, autoescape=False)
    env.filters.update(f=fixed, g=significant, pct=percent, spct=signed_percent, duration=duration)
    env.globals.update(r=runs, provenance=provenance, cli_reference=cli_reference, first_exceeding=first_exceeding,
                       identify_summary=identify_summary, protocol_table=protocol_table, effect_curve=effect_curve,
                       curve_at=curve_at,
                       headline_table=lambda prefix="": headline_table(runs, prefix), isfinite=math.isfinite)
    return env


def split_front_matter(text: str) -> tuple[dict, str]:
    """A page's YAML front matter (only ``key: value`` and ``key: [a, b]`` lines) and the rest; the README, which
    GitHub shows as it is, has it in an HTML comment on its first line (``<!-- inputs: [a, b] -->``)."""
    if text.startswith("<!-- inputs:"):
        head, _, body = text[5:].partition(" -->\n")
    elif text.startswith("---\n"):
        head, _, body = text[4:].partition("\n---\n")
    else:
        return {}, text
    meta = {}
    for line in head.splitlines():
        key, _, value = line.partition(":")
        value = value.strip()
        meta[key.strip()] = [v.strip() for v in value[1:-1].split(", ") if v.strip()] if value.startswith("[") \
            else value
    return meta, body


def render(text: str, runs: dict, name: str = "page") -> str:
    """``text`` (a page without its front matter) with every expression replaced by its result file's value."""
    try:
        return environment(runs).from_string(text).render()
    except (jinja2.TemplateError, RenderError) as err:
        raise RenderError(f"{name}: {err}") from None


BLOCK = re.compile(r"(<!-- generated: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- end: (?P=name) -->)", re.S)


def readme_blocks(runs: dict) -> dict:
    """The README's generated blocks by name."""
    return {"headline": headline_table(runs, prefix="docs/") + "\n",
            "printed": "```text\n" + "\n".join(runs[n].summary for n in ("quadrotor-conservative",
                                                                           "quadrotor-optimistic")) + "\n```\n"}


def rendered_readme(runs: dict, text: str | None = None) -> str:
    """README.md with its generated blocks rendered from the result files."""
    text = README.read_text() if text is None else text
    blocks = readme_blocks(runs)

    def fill(match):
        if match["name"] not in blocks:
            raise RenderError(f"README.md: no generated block named {match['name']!r}")
        return match.group(1) + blocks[match["name"]] + match.group(4)
    return BLOCK.sub(fill, text)


CODE = re.compile(r"```.*?```|`[^`\n]*`", re.S)
EXPRESSION = re.compile(r"\{\{.*?\}\}|\{%.*?%\}|\{#.*?#\}", re.S)
LINK_TARGET = re.compile(r"\]\([^)]*\)|<[^>]*>")
NUMBER = re.compile(r"(?<![\w.])[-+−]?(?:\d{1,3}(?:,\d{3})+|\d+)(?:\.\d+)?(?:[eE][-+]?\d+)?(?![\w])")


def hand_typed(text: str) -> list[str]:
    """Numbers in a page's source that are neither expressions of a result file nor declared inputs: any
    decimal with three or more significant digits and any integer of four or more digits outside code, link
    targets, the README's generated blocks (rendered from the result files) and the page's ``inputs``."""
    meta, body = split_front_matter(text)
    allowed = {v.replace("−", "-") for v in meta.get("inputs", [])}
    prose = LINK_TARGET.sub(" ", EXPRESSION.sub(" ", CODE.sub(" ", BLOCK.sub(" ", body))))
    found = []
    for match in NUMBER.finditer(prose):
        token = match.group().replace("−", "-").lstrip("+")
        digits = token.lstrip("-").replace(",", "")
        mantissa = re.split("[eE]", digits)[0]
        significant_digits = len(mantissa.replace(".", "").lstrip("0"))
        measured = ("." in mantissa and significant_digits >= 3) or ("." not in mantissa and len(mantissa) >= 4)
        if measured and token not in allowed and token.lstrip("-") not in allowed:
            found.append(token)
    return found


def main() -> int:
    """Rewrite the README's generated blocks from docs/results."""
    runs = read_runs()
    text = rendered_readme(runs)
    if text != README.read_text():
        README.write_text(text)
        print("README.md: generated blocks updated")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    raise SystemExit(main())
