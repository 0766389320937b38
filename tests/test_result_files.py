"""Result files cannot be older than what they were made from: every run records in its provenance the project
files it loaded and read (``depends_on``: its modules, its script, its grids and data, each with its content's
git object id), and a result file the documentation renders whose dependencies have changed since fails here,
naming the command that regenerates it."""

import json
from pathlib import Path

import pytest

from reachsafe import provenance
from reachsafe.provenance import Run, object_id, stale

ROOT = Path(__file__).resolve().parents[1]
RESULTS = sorted(p for p in (ROOT / "docs" / "results").rglob("*.json") if p.name in ("results.json", "report.json"))
UNRECORDED = {"rotorpy-loop"}
"""Result folders whose files lack the record, each a long run still to be made again (their code versions
say what they were made with); no other file may lack it."""


def _provenance(path: Path) -> dict:
    return json.loads(path.read_text())["provenance"]


def _of_the_project(name: str) -> bool:
    """Whether a recorded dependency is the project's: an install's metadata (``*.egg-info``, which
    ``importlib.metadata`` reads and every install writes anew) is not."""
    return not any(part.endswith(".egg-info") for part in Path(name).parts)


def test_no_result_file_is_older_than_a_file_it_was_made_from():
    old = {str(path.relative_to(ROOT)): (_provenance(path)["command"], changed) for path in RESULTS
           if "depends_on" in _provenance(path)
           and (changed := [name for name in stale(_provenance(path)) if _of_the_project(name)])}
    assert not old, "regenerate each with its command; changed since: " + json.dumps(old, indent=1)


def test_every_result_file_records_what_it_was_made_from():
    unrecorded = {path.parent.relative_to(ROOT / "docs" / "results").as_posix() for path in RESULTS
                  if "depends_on" not in _provenance(path)}
    assert unrecorded == UNRECORDED
    for path in RESULTS:
        depends = _provenance(path).get("depends_on")
        if depends is not None:  # the package and the program that wrote it at least
            assert "reachsafe/provenance.py" in depends and "reachsafe/files.py" in depends, path


def test_a_run_records_the_modules_and_files_it_read_and_goes_stale_when_one_changes(tmp_path, monkeypatch):
    monkeypatch.setattr(provenance, "ROOT", tmp_path)
    (tmp_path / "grids").mkdir()
    grid, written, result = tmp_path / "grids" / "g.toml", tmp_path / "out.txt", tmp_path / "results" / "r.json"
    grid.write_text("points = 3\n")
    result.parent.mkdir()
    result.write_text("{}")
    run = Run(["experiments/x.py"])
    assert grid.read_text() and result.read_text() == "{}"
    written.write_text("made, not read")
    record = run.finish()
    assert record["depends_on"] == {"grids/g.toml": object_id(grid)}  # not what it wrote, nor a result it read
    assert stale(record) == []
    grid.write_text("points = 5\n")
    assert stale(record) == ["grids/g.toml"]
    grid.unlink()
    assert stale(record) == ["grids/g.toml"]


def test_a_run_made_in_the_project_depends_on_the_package(monkeypatch):
    record = Run(["experiments/x.py"]).finish()
    assert record["depends_on"]["reachsafe/spec.py"] == object_id(ROOT / "reachsafe" / "spec.py")
    assert not any(name.endswith(".pyc") or "__pycache__" in name for name in record["depends_on"])


@pytest.mark.parametrize("content", [b"", b"x\n", bytes(range(256))])
def test_object_ids_are_git_s(tmp_path, content):
    import subprocess
    path = tmp_path / "f"
    path.write_bytes(content)
    assert object_id(path) == subprocess.run(["git", "hash-object", str(path)], capture_output=True, text=True,
                                             check=True).stdout.strip()
