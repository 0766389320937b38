"""One page per run: ``report.html``, written next to ``results.json`` (a study) or ``report.json`` (``identify``).

The page is a single self-contained file: images are embedded (data URIs), styles are inline, there is no
script and nothing is fetched, so it opens offline on any laptop and can be mailed as it is. It is built from
the run's folder alone (``reachsafe report DIR`` rebuilds it), never from state in memory:

- a study: the headline numbers (distances, areas, leaks, counts, the guarantee), warnings, the figures, each
  stage's own sentence (a stage output's ``sentence``), a witness gallery (one card per witness of
  ``results.json``, largest distance first, each linkable as ``report.html#witness-<index>``, with the model's
  and the system's outputs from ``witnesses.npz`` and the images a stage notes for it), then the case's own
  numbers, settings and timings;
- an identification: the summary sentence, the named effects with their 95 % intervals, the candidates not
  named and why, the held-out comparison and the gain, the figure.
"""

import base64
import json
import math
from pathlib import Path

import numpy as np

from reachsafe.errors import ReachsafeError
from reachsafe.html import escape, number, table, table_of
from reachsafe.files import prepare_folder, save_figure, save_image, write_json
from reachsafe.schema import METRICS, RESULT_KEYS

TRAJECTORIES = "witnesses.npz"
"""Per-witness model and system outputs a study writes for its report: ``index`` (k,), ``model`` and
``system`` (k, H+1, n_y)."""

HEADLINE = (*METRICS, "d_f")
"""Distances shown first, in this order, where the run has them."""

SHOWN_ELSEWHERE = RESULT_KEYS | set(METRICS)
"""The study's own keys (``reachsafe.schema.StudyJson``); every other key is a stage's output."""

STYLE = """
body{font:14px/1.45 system-ui,sans-serif;margin:0 auto;max-width:1180px;padding:16px 24px;color:#222}
h1{font-size:22px;margin:8px 0}h2{font-size:17px;margin:22px 0 8px;border-bottom:1px solid #ddd}
table{border-collapse:collapse;margin:6px 0}td,th{padding:2px 10px;border-bottom:1px solid #eee;text-align:left;
vertical-align:top}th{background:#f6f6f6}td.n{text-align:right;font-variant-numeric:tabular-nums}
.warn{background:#fff4e5;border-left:4px solid #f0a020;padding:6px 10px;margin:6px 0}
.figs img{max-width:100%;margin:6px 0;border:1px solid #eee}
.gallery{display:grid;grid-template-columns:repeat(auto-fill,minmax(340px,1fr));gap:12px}
.card{border:1px solid #ddd;border-radius:6px;padding:8px 10px}.card:target{border-color:#d33;box-shadow:0 0 6px #d33}
.card h3{font-size:15px;margin:2px 0 6px}.card img{max-width:100%}.muted{color:#777}
"""


def write_report(folder) -> Path:
    """Write ``folder/report.html`` from the run's files (``results.json`` or ``report.json`` and the images);
    returns its path."""
    folder = Path(folder)
    if (folder / "results.json").is_file():
        page = study_page(_read_json(folder / "results.json"), folder)
    elif (folder / "report.json").is_file():
        page = identification_page(_read_json(folder / "report.json"), folder)
    else:
        raise ReachsafeError(f"{str(folder)!r} holds neither results.json (a study) nor report.json (identify): "
                             "nothing to report")
    path = folder / "report.html"
    try:
        path.write_text(page, encoding="utf-8")
    except OSError as err:
        raise ReachsafeError(f"cannot write {str(path)!r}: {err.strerror}") from None
    return path


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ReachsafeError(f"cannot read {str(path)!r}: {err}") from None


def study_page(r: dict, folder: Path) -> str:
    """The report of a study's ``results.json`` ``r`` (images and ``witnesses.npz`` from ``folder``)."""
    name = r.get("study", "study")
    lead = (f"N = {r.get('n_samples')} scenarios, eps = {number(r.get('eps'))}, beta = {number(r.get('beta'))}, "
            f"seed {r.get('seed')}: with confidence 1 - beta at most a fraction eps of (environment, controller) "
            "pairs drawn as Algorithm 1 draws them has a distance above d_b (Proposition 3).")
    parts = [f"<h1>reachsafe: {escape(name)}</h1>", f"<p>{escape(lead)}</p>", "<h2>Headline</h2>", _headline(r)]
    parts += [f'<div class="warn">{escape(w)}</div>' for w in r.get("warnings", [])]
    parts += ["<h2>Figures</h2>", _figures(folder), *_witness_section(r, folder)]
    others = {k: _stage_numbers(v) for k, v in r.items() if k not in SHOWN_ELSEWHERE}
    for title, content in (("The case's own numbers", others),
                           ("Falsification", {k: v for k, v in (r.get("falsification") or {}).items() if k != "trace"}),
                           ("Settings", r.get("settings")), ("Timings (s)", r.get("timings"))):
        if content:
            parts += [f"<h2>{title}</h2>", table(content)]
    return _page(name, parts + _provenance(r))


def _witness_section(r: dict, folder: Path) -> list:
    """The witnesses' heading, each stage's own sentence, and the gallery."""
    notes = _witness_notes(r)
    witnesses = [{**w, **notes.get(w.get("index"), {})} for w in r.get("witnesses") or []]
    total = ((r.get("counts") or {}).get("spec") or {}).get("n_witnesses", len(witnesses))
    parts = [f"<h2>Witnesses ({len(witnesses)}{f' of {total}' if total > len(witnesses) else ''})</h2>"]
    parts += [f"<p><b>{escape(name.replace('_', ' ').capitalize())}.</b> {escape(output['sentence'])}</p>"
              for name, output in r.items() if name not in SHOWN_ELSEWHERE and isinstance(output, dict)
              and isinstance(output.get("sentence"), str)]  # a stage's own sentence
    parts.append("<p class='muted'>Samples whose system run violated phi(e), largest distance first: the "
                 "distance is the model trajectory's robustness (eq. (10)). Model (blue) and system (red) "
                 "outputs against the step.</p>" if witnesses else "<p>No witness: no sampled system run "
                 "violated the spec.</p>")
    return parts + [_gallery(witnesses, _trajectories(folder), folder)]


def _provenance(r: dict) -> list:
    """The run's command line, code version, date, machine and wall time, where its file records them."""
    return ["<h2>Provenance</h2>", table(r["provenance"])] if r.get("provenance") else []


def identification_page(data: dict, folder: Path) -> str:
    """The report of ``identify``'s ``report.json`` ``data`` (read as an ``IdentificationReport``; the figure from
    ``folder``)."""
    from reachsafe.identification.report import IdentificationReport, summary
    report = IdentificationReport.from_json(data)
    parts = [f"<h1>reachsafe identify: {escape(report.model)}</h1>", f"<p>{escape(summary(report))}</p>",
             "<h2>Named effects</h2>"]
    rows = [[e["name"], e.get("form", ""), p, number(v), f"[{number(e['ci95'][p][0])}, {number(e['ci95'][p][1])}]",
             e["units"].get(p, "")] for e in report.effects for p, v in e["coefficients"].items()]
    parts.append(table_of(["effect", "form", "coefficient", "value", "95 % interval", "units"], rows)
                 if rows else "<p>None: the base model explains the data.</p>")
    not_named = [[kind, r.get("name", ", ".join(r.get("effects", []))), r.get("reason") or r.get("status")
                  or ", ".join(r.get("shapes", []))]
                 for kind in ("rejected", "shape_only", "unresolved", "confounded", "not_converged")
                 for r in getattr(report, kind)]
    not_named += [["diverged", name, "its simulation diverged from every start"] for name in report.diverged]
    if not_named:
        parts += ["<h2>Not named, and why</h2>", table_of(["kind", "candidate", "reason"], not_named)]
    base, extended, gain = report.baseline, report.extended, report.gain
    held_out = [[metric, number(base.get(metric)), number(extended.get(metric)), _percent(gain.get(metric))]
                for metric in ("multi_step_sup_error", "multi_step_rmse", "ssm_distance")]
    held_out += [[f"one_step_rmse {s}", number(base["one_step_rmse"][s]), number(extended["one_step_rmse"][s]),
                  _percent(gain["one_step_rmse"][s])] for s in base["one_step_rmse"]]
    parts += ["<h2>Held-out flights: base model against the extended one</h2>",
              table_of(["error", "base", "extended", "reduction"], held_out), "<h2>Figures</h2>", _figures(folder)]
    rest = {k: getattr(report, k) for k in ("flights", "windows", "reading", "noise_std", "whiteness",
                                            "safe_set_area", "notes", "seconds") if getattr(report, k) is not None}
    parts += ["<h2>Data and checks</h2>", table(rest), *_provenance(data)]
    return _page(f"identify {report.model}", parts)


def _headline(r: dict) -> str:
    rows = [[f"{m}", number(r[m])] for m in HEADLINE if m in r]
    for kind in ("area", "leak"):
        rows += [[f"{kind} {k}", number(v)] for k, v in (r.get(kind) or {}).items()]
    for metric, c in (r.get("counts") or {}).items():
        rows.append([f"{metric}: violations / null controllers / failures",
                     f"{c.get('system_violations')} / {c.get('null_controllers')} / {c.get('oracle_failures')}"])
    if r.get("guarantee"):
        g = r["guarantee"]
        rows.append(["fresh samples above d_b (Proposition 3)", f"{number(g['exceed_fraction'])} "
                     f"of {g['fresh_samples']} (eps {number(g['eps'])})"])
    return table_of(["", "value"], rows)


def _figures(folder: Path) -> str:
    images = sorted(folder.glob("*.png"), key=lambda p: (p.name != "figure.png", p.name))
    return "<div class='figs'>" + "".join(f"<figure><img alt='{escape(p.name)}' src='{_data_uri(p)}'>"
                                          f"<figcaption class='muted'>{escape(p.name)}</figcaption></figure>"
                                          for p in images) + "</div>"


NESTED_DETAIL = {"witnesses", "settings", "area_curve", "counts", "shift_check", "timings", "warnings"}
"""What a stage's table leaves out: the witnesses (on their cards) and, of a nested study, what is not a number
a person compares."""


def _stage_numbers(output):
    if not isinstance(output, dict):
        return output
    hidden = NESTED_DETAIL if "study" in output else {"witnesses"}
    return {k: v for k, v in output.items() if k not in hidden}


def _witness_notes(r: dict) -> dict:
    """Witness index -> what the study's stages say about it: the entries of a stage's ``witnesses`` list of
    dicts with an ``index`` (lane keeping's camera frame and cause); a nested study's witnesses are its own."""
    notes = {}
    for name, output in r.items():
        if (name != "witnesses" and isinstance(output, dict) and "study" not in output
                and isinstance(output.get("witnesses"), list)):
            for note in output["witnesses"]:
                if isinstance(note, dict) and "index" in note:
                    notes.setdefault(note["index"], {}).update(note)
    return notes


def _trajectories(folder: Path) -> dict:
    path = folder / TRAJECTORIES
    if not path.is_file():
        return {}
    with np.load(path) as data:
        return {int(i): (m, s) for i, m, s in zip(data["index"], data["model"], data["system"])}


def _gallery(witnesses: list, trajectories: dict, folder: Path) -> str:
    cards = []
    for w in sorted(witnesses, key=lambda w: -_float(w.get("distance"))):
        index = w.get("index")
        images = [v for v in w.values() if isinstance(v, str) and v.endswith(".png") and (folder / v).is_file()]
        shown = {k: v for k, v in w.items() if k != "index" and v not in images and v not in (None, {}, [])}
        card = [f"<section class='card' id='witness-{index}'><h3><a href='#witness-{index}'>Witness {index}</a>"
                f" &middot; d = {number(w.get('distance'))}</h3>", table(shown)]
        if index in trajectories:
            card.append(_svg(*trajectories[index]))
        card += [f"<img alt='{escape(image)} of witness {index}' src='{_data_uri(folder / image)}'>"
                 for image in images]  # what a stage notes for it (lane keeping: the camera frame)
        cards.append("".join(card) + "</section>")
    return "<div class='gallery'>" + "".join(cards) + "</div>"


def _svg(model: np.ndarray, system: np.ndarray, width: int = 320, height: int = 120) -> str:
    """The model's (blue) and the system's (red) outputs against the step, one panel per output."""
    panels = []
    for k in range(model.shape[-1]):
        ys = np.concatenate([model[:, k], system[:, k]])
        ys = ys[np.isfinite(ys)]
        lo, hi = (float(ys.min()), float(ys.max())) if ys.size else (0.0, 1.0)
        hi = hi if hi > lo else lo + 1.0
        steps = max(model.shape[0] - 1, 1)

        def line(values, colour):
            x = 4 + (width - 8) * np.arange(len(values)) / steps
            y = height - 14 - (height - 22) * (np.asarray(values) - lo) / (hi - lo)
            points = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(x, y) if math.isfinite(b))
            return f"<polyline fill='none' stroke='{colour}' stroke-width='1.6' points='{points}'/>"

        panels.append(f"<svg width='{width}' height='{height}' role='img' aria-label='output {k}'>"
                      f"<rect width='{width}' height='{height}' fill='#fafafa'/>{line(model[:, k], '#2b6cb0')}"
                      f"{line(system[:, k], '#c53030')}<text x='4' y='{height - 2}' font-size='10' fill='#555'>"
                      f"output {k}: {lo:.3g} to {hi:.3g} over {steps} steps</text></svg>")
    return "".join(panels)


def _percent(v) -> str:
    return f"{100 * float(v):+.1f} %" if isinstance(v, (int, float)) else str(v)


def _float(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return -math.inf


def _data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _page(title: str, parts: list) -> str:
    return (f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{escape(title)}</title>"
            "<meta name='viewport' content='width=device-width, initial-scale=1'>"
            f"<style>{STYLE}</style></head><body>" + "\n".join(parts) + "</body></html>\n")


def write_study(study, result, out_dir, max_witnesses: int = 100, provenance: dict | None = None,
                summary: str | None = None) -> Path:
    """``results.json``, the case's ``figure.png`` and ``area-curve.png`` of a study run into ``out_dir``, the
    trajectories of SPEC's first ``max_witnesses`` witnesses (``witnesses.npz``) and ``report.html``;
    results.json is written before the report and after everything else, so it exists only when the results
    are complete. ``provenance`` (``reachsafe.provenance.provenance``) and the ``summary`` the command printed
    are recorded in it under those keys."""
    out_dir = prepare_folder(out_dir)
    _study_figures(study, result, out_dir)
    _witness_trajectories(result, out_dir, max_witnesses)
    extra = {key: value for key, value in (("summary", summary), ("provenance", provenance)) if value is not None}
    write_json(out_dir / "results.json", {**result.to_json(max_witnesses), **extra})
    write_report(out_dir)
    return out_dir


def _study_figures(study, result, out_dir: Path) -> None:
    """The case's figure, the area curve, the falsification's convergence and the stages' own files."""
    from reachsafe.plot import area_curve_figure, convergence_figure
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
    out_dir = prepare_folder(out_dir)
    save_figure(figure, out_dir / "figure.png", dpi=120)
    data = report.to_json()
    write_json(out_dir / "report.json", data if provenance is None else {**data, "provenance": provenance})
    write_report(out_dir)
    return out_dir
