import os
import re

from conftest import ROOT


def test_readme_api_example_runs(capsys, tmp_path):
    """The README's 'Use it with your own system' example, run as written (in a fresh folder: it needs nothing
    but the public API)."""
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Use it with your own system"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        exec(compile(code, "README.md", "exec"), {})
    finally:
        os.chdir(cwd)
    out = capsys.readouterr().out
    assert "area of E_spec(d_b):" in out
    assert (tmp_path / "car-slice.png").stat().st_size > 10_000


def test_readme_commands_match_ci():
    text = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    test_command = "python -m pip install -e '.[test]' && python -m pytest -q"
    assert test_command in text and test_command in ci
    assert ci.index("ruff check") < ci.index("pytest")  # lint before the tests
