"""MkDocs hooks: every page is rendered from the result files (``render.py``) before Markdown sees it, and the
README's generated blocks are brought up to date when the site is built."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import render  # noqa: E402

RUNS = {}


def on_pre_build(config):
    RUNS.clear()
    RUNS.update(render.read_runs())
    text = render.rendered_readme(RUNS)
    if text != render.README.read_text():
        render.README.write_text(text)


def on_page_markdown(markdown, page, config, files):
    _, body = render.split_front_matter(markdown)
    return render.render(body, RUNS, page.file.src_path)
