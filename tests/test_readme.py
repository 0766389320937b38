import os
import re

import numpy as np

from conftest import ROOT


def test_readme_api_example_runs(capsys, tmp_path):
    """The README's 'Use it with your own system' examples, run as written (in a fresh folder: they need nothing
    but the public API)."""
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Use it with your own system"):text.index("## Long runs")]
    example, own_metric = re.findall(r"```python\n(.*?)```", section, re.S)
    cwd = os.getcwd()
    os.chdir(tmp_path)
    namespace = {}
    try:
        exec(compile(example, "README.md", "exec"), namespace)
        exec(compile(own_metric, "README.md", "exec"), namespace)  # the metric of one's own, on the same car
    finally:
        os.chdir(cwd)
    out = capsys.readouterr().out
    assert "area of E_spec(d_b):" in out
    assert (tmp_path / "car-slice.png").stat().st_size > 10_000
    terminal, running = namespace["terminal"], namespace["running"]
    assert terminal.metric == "terminal_spec" and terminal.beta == 1e-3 and out.count("terminal_spec") == 1
    raised = running.distances[running.violating]  # in sample order: each violation raised the running max
    assert running.metric == "spec_informative" and len(raised) > 1 and all(np.diff(raised) > 0)


def test_readme_commands_match_ci():
    text = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    test_command = "python -m pip install -e '.[test]' && python -m pytest -q"
    assert test_command in text and test_command in ci
    assert ci.index("ruff check") < ci.index("pytest")  # lint before the tests
