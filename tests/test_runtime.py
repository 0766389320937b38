"""Importing reachsafe changes nothing in the process; ``reachsafe.configure()`` sets what it needs, and the
library refuses to compute in 32-bit mode instead of giving float32 answers; it has XLA:CPU compile
small loops whole, unless the user chose otherwise."""

import json
import subprocess
import sys

from reachsafe.runtime import SMALL_LOOP_BYTES

PROBE = """
import json, sys
import jax
from jax._src import monitoring
listeners = len(monitoring.get_event_duration_listeners())
import matplotlib
backend = matplotlib.rcParams._get_backend_or_none()
import reachsafe as rs
from reachsafe.cases import quadrotor as q
state = {"x64": bool(jax.config.jax_enable_x64), "cache": jax.config.jax_compilation_cache_dir,
         "listeners": len(monitoring.get_event_duration_listeners()) - listeners,
         "backend_changed": matplotlib.rcParams._get_backend_or_none() != backend}
try:
    rs.ModelSafeSets(q.VerticalQuadrotor(), rs.GridSpec(lo=(0.0, -5.0), hi=(3.0, 6.0), shape=(31, 31)),
                q.quadrotor_spec(), q.HORIZON, (q.X0_LO, q.X0_HI))
    state["refused"] = ""
except rs.ReachsafeError as err:
    state["refused"] = str(err)
rs.configure(cache=sys.argv[1], plotting="Agg")
state.update(after_x64=bool(jax.config.jax_enable_x64), after_cache=jax.config.jax_compilation_cache_dir,
             after_backend=matplotlib.get_backend())
print(json.dumps(state))
"""


def test_import_has_no_side_effects_and_configure_sets_them(tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    env = {"HOME": str(home), "PATH": "/usr/bin:/bin", "JAX_PLATFORMS": "cpu"}
    result = subprocess.run([sys.executable, "-c", PROBE, str(tmp_path / "cache")], capture_output=True, text=True,
                            timeout=300, env=env)
    assert result.returncode == 0, result.stderr
    state = json.loads(result.stdout.strip().splitlines()[-1])
    assert state["x64"] is False and not state["cache"] and state["listeners"] == 0
    assert not state["backend_changed"]
    assert not list(home.rglob("*reachsafe*"))  # no cache folder made under $HOME (matplotlib keeps its own)
    assert "needs JAX's 64-bit mode" in state["refused"] and "reachsafe.configure()" in state["refused"]
    assert state["after_x64"] is True and state["after_cache"] == str(tmp_path / "cache")
    assert state["after_backend"].lower() == "agg"


LOOPS = """
import json, os
import jax, jax.numpy as jnp
import reachsafe as rs
rs.configure(cache=None)
step = lambda s, u: (jnp.sin(s) * u + s, s[0])
loop = jax.jit(lambda s: jax.lax.scan(step, s, jnp.linspace(0.0, 1.0, 300)))
text = loop.lower(jnp.ones((75, 12))).compile().as_text()
print(json.dumps({"flags": os.environ.get("XLA_FLAGS", ""), "whole": "xla_cpu_small_call" in text,
                  "again": rs.runtime.compile_small_loops_whole()}))
"""


def loops(flags=None):
    env = {"PATH": "/usr/bin:/bin", "JAX_PLATFORMS": "cpu", **({} if flags is None else {"XLA_FLAGS": flags})}
    result = subprocess.run([sys.executable, "-c", LOOPS], capture_output=True, text=True, timeout=300, env=env)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_configure_compiles_small_loops_whole_and_keeps_the_users_choice():
    state = loops()
    assert state["whole"] and f"xla_cpu_small_while_loop_byte_threshold={SMALL_LOOP_BYTES}" in state["flags"]
    assert state["again"] is False  # once JAX has started, XLA_FLAGS is read: nothing is set
    own = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=0"
    assert loops(own) == {"flags": own, "whole": False, "again": False}
    joined = loops("--xla_backend_extra_options=xla_cpu_use_fusion_emitters=true")
    assert joined["whole"] and joined["flags"].endswith(",xla_cpu_use_fusion_emitters=true")
