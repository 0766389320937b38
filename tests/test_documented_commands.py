"""Every command line the README and the documentation show runs, exactly as documented but for its size
(``documented``: how the commands are found and made small). A documented command that no rule covers fails
the suite; one that fails names the command and its first error line.
"""

import pytest
from conftest import ROOT
from documented import (CHECKED_IN, COMMANDS, SIZES, checked_key, commands_in, normalised, prepare, program,
                        run_documented)


@pytest.fixture
def folder(tmp_path):
    """A fresh folder with the repository's grids, tests and experiments (the documents' relative paths)."""
    return prepare(tmp_path)


@pytest.fixture
def scheduler():
    """A local Dask scheduler with two single-threaded worker processes, for ``--scheduler``."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  silence_logs=40) as cluster:
        yield cluster.scheduler_address


def test_every_documented_command_has_a_size_rule():
    missing = sorted({program(normalised(c)) for c, _ in COMMANDS.values()} - set(SIZES))
    assert not missing, f"documented programs no test covers: {missing}"
    assert any("--workers" in key for key in COMMANDS) and any("--scheduler" in key for key in COMMANDS)


def test_the_parser_finds_chains_continuations_and_inline_commands():
    text = ("```bash\npython -m pip install -e . && python -m reachsafe quadrotor --case x \\\n  --samples 5  # why\n"
            "dask scheduler &\n```\nthen `reachsafe report results/x`, `reachsafe identify` and `grids/a.toml`")
    assert commands_in(text) == ["python -m reachsafe quadrotor --case x --samples 5", "reachsafe report results/x"]


CHECKED_THERE = {checked_key(label) for label in CHECKED_IN}


def test_each_command_a_case_test_checks_is_documented_and_run_there():
    for label, (module, _) in CHECKED_IN.items():
        assert checked_key(label) in COMMANDS
        assert f'run_documented("{label}"' in (ROOT / "tests" / module).read_text(), (label, module)


@pytest.mark.parametrize("key", sorted(set(COMMANDS) - CHECKED_THERE), ids=lambda key: COMMANDS[key][0][:90])
def test_a_documented_command_runs(key, folder, request):
    run_documented(key, folder, request.getfixturevalue("scheduler") if "--scheduler" in key else None)
