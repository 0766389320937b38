"""The README and the documentation say what the code does now, with numbers it wrote: the README is short and
holds the two commands, every number comes from a result file, the examples run as written, no history leaks
outside the changelog, and the site builds with warnings as errors and reads in a browser."""

import functools
import http.server
import os
import re
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from conftest import CHROMIUM_FLAGS, ROOT

sys.path.insert(0, str(ROOT / "docs"))
import render  # noqa: E402

README = ROOT / "README.md"
PAGES = sorted(p for p in (ROOT / "docs").rglob("*.md") if "results" not in p.relative_to(ROOT / "docs").parts)
SOURCES = [README, *PAGES]
MAIN_JOB = ("python -m pip install -e . && python -m reachsafe quadrotor --case conservative && "
            "python -m reachsafe quadrotor --case optimistic --falsify 600")
TESTS = "python -m pip install -e '.[test]' && python -m pytest -q"


def name(path: Path) -> str:
    return str(path.relative_to(ROOT))


def test_the_readme_is_short_and_holds_the_two_commands():
    text = README.read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    assert len(text.splitlines()) <= 250
    assert MAIN_JOB in text and TESTS in text and TESTS in ci
    assert ci.index("ruff check") < ci.index("pytest") and "mkdocs build --strict" in ci


def test_the_readme_s_generated_blocks_are_rendered_from_the_result_files():
    """The README's headline table and printed output are those of docs/results (``python docs/render.py``
    rewrites them; building the site does too)."""
    assert render.rendered_readme(render.read_runs()) == README.read_text(), "run python docs/render.py"


def test_the_printed_block_comes_from_exactly_the_command_shown():
    """Each run whose summary the README prints was made by its main job's command (less where it writes)."""
    runs = render.read_runs()
    for run in ("quadrotor-conservative", "quadrotor-optimistic"):
        command = re.sub(r" --out \S+| --quiet", "", runs[run].provenance.command)
        assert command in MAIN_JOB.split(" && "), (run, command)


@pytest.mark.parametrize("page", SOURCES, ids=name)
def test_no_number_on_a_page_is_typed_by_hand(page):
    """A measured number is an expression of a result file; only a run's inputs (declared in the page's front
    matter) are written out."""
    assert render.hand_typed(page.read_text()) == [], f"{name(page)}: numbers that come from no result file"


def test_the_check_for_typed_numbers_finds_them():
    page = "---\ninputs: [10.8]\n---\nk = 10.8, d_b = 0.266, N = 2964, `0.123`, {{ r.x | f(3) }}, 3 of 5, 0.5 m"
    assert render.hand_typed(page) == ["0.266", "2964"]


@pytest.mark.parametrize("page", PAGES, ids=name)
def test_every_page_renders_from_the_result_files(page):
    meta, body = render.split_front_matter(page.read_text())
    render.render(body, render.read_runs(), name(page))


def test_every_result_file_records_its_provenance_and_is_shown():
    runs = render.read_runs()
    text = "\n".join(p.read_text() for p in PAGES)
    for run, data in runs.items():
        provenance = data.provenance
        assert provenance.command.startswith(("python -m reachsafe ", "python experiments/")), run
        assert {"code_version", "date", "machine", "wall_seconds"} <= set(provenance.keys()), run
        assert f'r["{run}"]' in text, f"docs/results/{run} is shown on no page"


def test_a_missing_result_is_an_error_naming_it():
    with pytest.raises(render.RenderError, match="docs/results/x/results.json has no entry 'd_z'"):
        render.render("{{ r.x.d_z }}", {"x": render.Value({"d_b": 0.1}, "docs/results/x/results.json")})


HISTORY = re.compile("|".join((r"\b20\d\d-\d\d-\d\d\b", r"\bthis release\b", r"\bprevious release\b",
                               r"\bbefore the fix\b", r"\bused to\b", r"\b[Ii]ssue \d+", r"\buntil this\b")))


def history_sources():
    for folder in ("reachsafe", "experiments", "tests", "docs"):
        yield from (p for p in (ROOT / folder).rglob("*.py") if "results" not in p.parts)
    yield from SOURCES


def test_no_history_outside_the_changelog():
    """README, pages, docstrings, comments and tests say what the code does now; dates, releases, fixes and
    issue numbers belong in CHANGELOG.md."""
    found = [f"{name(p)}:{i}: {line.strip()[:80]}" for p in history_sources()
             for i, line in enumerate(p.read_text().splitlines(), 1) if HISTORY.search(line)]
    assert found == []


CODE = re.compile(r"```python\n(.*?)```", re.S)


def examples(page: Path) -> list[str]:
    meta, body = render.split_front_matter(page.read_text())
    setup = [] if "setup" not in meta else examples(ROOT / meta["setup"])
    return setup + CODE.findall(body)


@pytest.mark.parametrize("page", [p for p in SOURCES if CODE.search(p.read_text())], ids=name)
def test_the_examples_on_a_page_run_as_written(page, tmp_path, capsys):
    """Each page's Python blocks, in order, in one namespace (after the blocks of the page its front matter
    names as ``setup``), in a fresh folder that has the repository's grids and test data."""
    for folder in ("grids", "tests"):
        (tmp_path / folder).symlink_to(ROOT / folder)
    cwd = os.getcwd()
    os.chdir(tmp_path)
    namespace = {"__name__": "__main__"}
    try:
        for i, block in enumerate(examples(page)):
            exec(compile(block, f"{name(page)} (example {i + 1})", "exec"), namespace)
    finally:
        os.chdir(cwd)
    assert capsys.readouterr().out.strip(), f"{name(page)}: its examples print nothing"


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The site, built as .ci/run builds it (warnings are errors)."""
    folder = tmp_path_factory.mktemp("site")
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(folder)],
                          cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    return folder


def test_the_site_builds_with_every_page_of_the_navigation(site):
    pages = {p.relative_to(site).as_posix() for p in site.rglob("index.html")}
    for page in PAGES:
        relative = page.relative_to(ROOT / "docs").with_suffix("")
        expected = "index.html" if relative.as_posix() == "index" else f"{relative.as_posix()}/index.html"
        assert expected in pages, expected
    reference = (site / "reference" / "cli" / "index.html").read_text()
    assert all(f"reachsafe {command}" in reference for command in ("quadrotor", "identify", "rotorpy-loop"))
    assert "RunningMaxSampler" in (site / "reference" / "api" / "index.html").read_text()


def test_the_site_reads_in_a_browser(site, tmp_path):
    """Every page in headless Chromium: it loads, every image loads, every internal link and anchor resolves,
    no console error; screenshots of the home page and a tutorial are saved."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("no Chromium on this machine and none could be installed (.ci/run installs Debian's chromium)")
    from playwright.sync_api import sync_playwright
    handler = functools.partial(QuietHandler, directory=str(site))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    base = f"http://127.0.0.1:{server.server_address[1]}/"
    pages = sorted(p.relative_to(site).parent.as_posix() for p in site.rglob("index.html")
                   if "search" not in p.parts and "assets" not in p.parts)
    errors, broken, links = [], [], set()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_FLAGS)
            view = browser.new_page(viewport={"width": 1280, "height": 900})
            view.on("console", lambda m: errors.append(f"{view.url}: {m.text}") if m.type == "error" else None)
            view.on("pageerror", lambda e: errors.append(f"{view.url}: {e}"))
            for page in pages:
                url = base + ("" if page == "." else page + "/")
                assert view.goto(url, wait_until="load").ok, url
                images = view.eval_on_selector_all("article img", "els => els.map(e => [e.src, e.naturalWidth])")
                broken += [src for src, width in images if not width]
                links |= set(view.eval_on_selector_all("a[href]", "els => els.map(e => e.href)"))
                if page in (".", "tutorials/own-system"):
                    view.screenshot(path=str(tmp_path / f"{'home' if page == '.' else 'tutorial'}.png"))
            anchors = {}  # each linked page once, with every anchor linked on it
            for link in links:
                if link.startswith(base):
                    target, _, anchor = link.partition("#")
                    anchors.setdefault(target, set()).update({anchor} - {""})
            for target, wanted in sorted(anchors.items()):
                assert view.goto(target, wait_until="load").ok, f"broken link {target}"
                ids = set(view.eval_on_selector_all("[id]", "els => els.map(e => e.id)"))
                assert wanted <= ids, f"no anchor {sorted(wanted - ids)} on {target}"
            browser.close()
    finally:
        server.shutdown()
        server.server_close()
    assert broken == [] and errors == []
    assert (tmp_path / "home.png").stat().st_size > 10_000 and (tmp_path / "tutorial.png").stat().st_size > 10_000


class QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass
