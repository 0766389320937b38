"""Shared fixtures: coarse grids and solved tubes, cached for the whole session."""

import functools
from pathlib import Path

import jax
import pytest

import reachsafe as rs

rs.configure()  # 64-bit mode and the compilation cache, before any test module makes an array
from reachsafe.cases import quadrotor as q  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
COARSE_GRID = ROOT / "grids" / "quadrotor_vertical_coarse.toml"


@pytest.fixture(autouse=True, scope="module")
def release_compiled_programs():
    """Release every compiled XLA program when a test module ends. Each program's code is its own memory maps;
    the whole suite in one process compiles enough of them to pass Linux's limit (vm.max_map_count, 65530), and
    XLA then crashes the process (CI: "Fatal Python error: Aborted" in the last test modules, at 65,000 maps).
    Cleared, a module starts from about 1,200 maps; a program needed again is read from the compilation cache."""
    yield
    jax.clear_caches()


@functools.cache
def resolver(k: float, shape: int = 61) -> rs.ModelSafeSets:
    grid = rs.GridSpec(lo=(0.0, -5.0), hi=(3.0, 6.0), shape=(shape, shape), names=("z", "v_z"))
    return rs.ModelSafeSets(q.VerticalQuadrotor(k=k), grid, q.quadrotor_spec(), q.HORIZON, (q.X0_LO, q.X0_HI))


@functools.cache
def problem(k_model: float, feedback: bool = True) -> rs.Problem:
    return q.quadrotor_problem(q.VerticalQuadrotor(k=k_model), resolver(k_model), feedback)


@pytest.fixture(scope="session")
def coarse_grid_file():
    return COARSE_GRID


CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def check_report_in_browser(folder: Path) -> dict:
    """Open ``folder/report.html`` in headless Chromium (Playwright driving Debian's browser) and check what a
    person would see: every image loaded (natural width > 0), no console or page errors, and for a study one
    gallery card per witness of results.json, in its order, with its distance; for an identification one row per
    named coefficient. Saves ``report-screenshot.png`` beside it; returns what it read from the page."""
    import json
    import shutil
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("no Chromium on this machine and none could be installed (.ci/run installs Debian's chromium): "
                    "the report's browser check cannot run")
    from playwright.sync_api import sync_playwright
    errors = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.on("console", lambda message: errors.append(message.text) if message.type == "error" else None)
            page.on("pageerror", lambda error: errors.append(str(error)))
            page.goto((folder / "report.html").as_uri(), wait_until="load")
            seen = {"images": page.eval_on_selector_all("img", "els => els.map(e => e.complete ? e.naturalWidth : 0)"),
                    "cards": page.eval_on_selector_all(".card", "els => els.map(e => [e.id, e.querySelector('h3')"
                                                                ".textContent])"),
                    "rows": page.eval_on_selector_all("table tr", "els => els.map(e => e.textContent)")}
            page.screenshot(path=str(folder / "report-screenshot.png"), full_page=True)
        finally:
            browser.close()
    assert errors == []
    assert seen["images"] and all(width > 0 for width in seen["images"]), seen["images"]
    if (folder / "results.json").is_file():
        witnesses = json.loads((folder / "results.json").read_text())["witnesses"]
        assert [c[0] for c in seen["cards"]] == [f"witness-{w['index']}" for w in witnesses]
        assert all(c[1].endswith(f"d = {w['distance']:.4g}") for c, w in zip(seen["cards"], witnesses))
    else:
        report = json.loads((folder / "report.json").read_text())
        for effect in report["effects"]:
            for name in effect["coefficients"]:
                assert any(row.startswith(effect["name"]) and name in row for row in seen["rows"]), (effect, name)
    return seen
