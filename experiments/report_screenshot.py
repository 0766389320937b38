"""A screenshot of a run's report.html, as a person sees it in a browser (headless Chromium), for the
documentation.

    python experiments/report_screenshot.py FOLDER [--witness INDEX] [--out PNG]

Opens FOLDER/report.html at the card of a witness (default: the largest, the first of results.json) and writes
FOLDER/report.png (a viewport of 1280 x 900 pixels). Needs Playwright and Debian's chromium (the test extra
and ``.ci/run`` install them).
"""

import argparse
import json
import shutil
import sys
from pathlib import Path

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a study's output folder (results.json and report.html)")
    parser.add_argument("--witness", type=int, help="the witness to open at (default: the largest)")
    parser.add_argument("--out", type=Path, help="the PNG to write (default FOLDER/report.png)")
    args = parser.parse_args(argv)
    page, results = args.folder / "report.html", args.folder / "results.json"
    if not (page.is_file() and results.is_file()):
        parser.error(f"{str(args.folder)!r} holds no report.html and results.json of a study")
    witnesses = json.loads(results.read_text()).get("witnesses") or []
    index = args.witness if args.witness is not None else (witnesses[0]["index"] if witnesses else None)
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        parser.error("no Chromium found (Debian: apt-get install chromium)")
    from playwright.sync_api import sync_playwright
    out = args.out or args.folder / "report.png"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=FLAGS)
        try:
            view = browser.new_page(viewport={"width": 1280, "height": 900})
            anchor = "" if index is None else f"#witness-{index}"
            view.goto(page.resolve().as_uri() + anchor, wait_until="load")
            view.screenshot(path=str(out))
        finally:
            browser.close()
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
