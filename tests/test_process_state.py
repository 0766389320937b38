"""The process and the disk are the user's: only ``configure()`` changes process state, the library drops no
compiled program, its caches are bounded, shared files go when their workers do, the on-disk cache has a size
and a command, and a folder a run writes is held against a second run."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

import reachsafe as rs
from reachsafe import cli
from reachsafe.cases import quadrotor as q
from reachsafe.files import locked


def test_a_second_run_into_a_folder_in_use_is_refused_in_one_sentence(tmp_path, capsys):
    out = tmp_path / "run"
    with locked(out):  # another run writes here
        assert cli.main(["running-example", "--samples", "10", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"the output folder {str(out)!r} is in use by another run" in err
    assert not (out / "checkpoint").exists() and not (out / "results.json").exists()
    assert cli.main(["running-example", "--samples", "10", "--out", str(out), "--quiet"]) == 0  # free again


def test_the_cache_command_shows_and_clears_the_cache(tmp_path):
    cache = tmp_path / "cache"
    (cache / "reachsafe-programs" / "1").mkdir(parents=True)
    (cache / "jit_f-cache").write_bytes(b"x" * 2048)
    (cache / "reachsafe-programs" / "1" / "program").write_bytes(b"y" * 1024)
    env = {**os.environ, "REACHSAFE_JAX_CACHE": str(cache)}

    def reachsafe(*args):
        done = subprocess.run([sys.executable, "-m", "reachsafe", *args], env=env, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        return done.stdout
    assert f"in {cache}: 1 compiled programs (0.0 MiB), 1 traced programs (0.0 MiB)" in reachsafe("cache")
    assert "removed from" in reachsafe("cache", "clear") and list(cache.iterdir()) == []
    assert "0 compiled programs" in reachsafe("cache")


def test_the_program_store_keeps_to_its_size_cap(tmp_path):
    from reachsafe.programs import prune
    for i, size in enumerate((300, 300, 300)):
        path = tmp_path / f"p{i}"
        path.write_bytes(b"z" * size)
        os.utime(path, (i, i))  # p0 used longest ago
    assert prune(tmp_path, cap=700) == 1 and sorted(p.name for p in tmp_path.iterdir()) == ["p1", "p2"]


def test_worker_processes_remove_their_shared_files_when_closed():
    with rs.Workers.processes(1) as workers:
        handle = workers.share({"tube": list(range(1000))})
        folder = Path(handle.path).parent
        assert folder.is_dir() and folder.name.startswith("reachsafe-shared-")
    assert not folder.exists()


def test_the_library_keeps_the_user_s_compiled_programs_and_bounds_its_own_caches():
    mine = jax.jit(lambda x: x * 3.0)
    mine(jnp.ones(2))
    rs.run_study(rs.Study("small", q.quadrotor_problem(q.VerticalQuadrotor(k=13.2), _sets()), q.VerticalQuadrotor(12.0),
                          metrics=("d_b",), model_sets=_sets(), safe_sets_at=(), guarantee_check=False), 20)
    assert mine._cache_size() == 1  # not dropped by the library
    from reachsafe import levelset
    from reachsafe.identification.identify import _simulator
    for k in range(levelset.CANONICAL_KEPT + 6):
        levelset.canonical_dynamics(q.VerticalQuadrotor(k=5.0 + k).dynamics)
    assert len(levelset._CANONICAL) <= levelset.CANONICAL_KEPT and _simulator.cache_info().maxsize is not None


def _sets():
    from conftest import resolver
    return resolver(13.2, 31)


@pytest.mark.parametrize("name", ["provenance", "summary"])
def test_a_study_s_results_record_what_made_them(tmp_path, name):
    out = tmp_path / "run"
    assert cli.main(["running-example", "--samples", "10", "--out", str(out), "--quiet"]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results[name]
    if name == "provenance":
        assert results["provenance"]["command"].endswith(f"running-example --samples 10 --out {out} --quiet")
