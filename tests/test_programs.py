"""Stored programs: a later process loads the traced program instead of tracing it, gets the same numbers, and
nothing is stored that its key does not describe completely."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reachsafe.programs import StoredProgram, jaxpr_description


@pytest.fixture
def store(tmp_path):
    return tmp_path


def kept(function, name, description, folder):
    """A ``StoredProgram`` keeping its programs in ``folder`` (None: nowhere)."""
    return StoredProgram(function, name, description, store=lambda: folder)


def scaled(gain, traced):
    """A jitted ``x -> sin(gain x)`` summed per row, and its description; ``traced`` counts its tracings."""
    def f(x):
        traced.append(x.shape)
        return jnp.sum(jnp.sin(gain * x), axis=-1)
    return jax.jit(f), lambda: jaxpr_description(jax.make_jaxpr(lambda x: jnp.sin(gain * x))(jnp.zeros(3)))


def test_a_new_process_loads_the_program_instead_of_tracing_it(store):
    x = np.linspace(0.0, 1.0, 12).reshape(4, 3)
    traced = []
    function, description = scaled(1.5, traced)
    first = kept(function, "sum", description, store)(x)
    assert len(traced) == 1 and len(list(store.iterdir())) == 1
    traced_later = []
    function_later, description_later = scaled(1.5, traced_later)  # what a new process makes of the same code
    later = kept(function_later, "sum", description_later, store)
    again = later(x)
    assert not traced_later  # loaded, not traced
    np.testing.assert_array_equal(np.asarray(again), np.asarray(first))
    np.testing.assert_allclose(np.asarray(again), np.sin(1.5 * x).sum(axis=1), rtol=1e-15)
    later(x[:2])  # another shape is another program
    assert traced_later == [(2, 3)] and len(list(store.iterdir())) == 2


def test_a_changed_constant_or_name_is_another_program(store):
    x = np.ones((2, 3))
    traced = []
    one, described_one = scaled(1.5, traced)
    other, described_other = scaled(2.5, traced)
    kept(one, "sum", described_one, store)(x)
    changed = kept(other, "sum", described_other, store)(x)
    np.testing.assert_allclose(np.asarray(changed), 3 * np.sin(2.5))  # not the stored program of gain 1.5
    kept(one, "another sum", described_one, store)(x)
    assert len(list(store.iterdir())) == 3


def test_a_constant_array_is_part_of_the_description():
    table = np.arange(3.0)
    first = jaxpr_description(jax.make_jaxpr(lambda x: x * jnp.asarray(table))(jnp.zeros(3)))
    table[1] = 7.0
    assert jaxpr_description(jax.make_jaxpr(lambda x: x * jnp.asarray(table))(jnp.zeros(3))) != first


def test_code_the_jaxpr_does_not_show_is_never_stored(store):
    def host(x):
        return jax.pure_callback(np.cos, jax.ShapeDtypeStruct(x.shape, x.dtype), x)
    assert jaxpr_description(jax.make_jaxpr(host)(jnp.zeros(3))) is None
    stored = kept(jax.jit(host), "host", lambda: jaxpr_description(jax.make_jaxpr(host)(jnp.zeros(3))), store)
    np.testing.assert_allclose(np.asarray(stored(np.zeros(3))), 1.0)
    assert not list(store.iterdir())


def test_an_unreadable_program_is_traced_again_and_replaced(store):
    x = np.ones((2, 3))
    traced = []
    function, description = scaled(1.5, traced)
    kept(function, "sum", description, store)(x)
    (path,) = store.iterdir()
    path.write_bytes(b"not a program")
    np.testing.assert_allclose(np.asarray(kept(function, "sum", description, store)(x)), 3 * np.sin(1.5))
    assert path.read_bytes() != b"not a program"
    later = kept(function, "sum", description, store)
    np.testing.assert_allclose(np.asarray(later(x)), 3 * np.sin(1.5))


def test_without_a_cache_folder_the_function_is_called():
    store = None
    traced = []
    function, description = scaled(1.5, traced)
    np.testing.assert_allclose(np.asarray(kept(function, "sum", description, store)(np.ones((2, 3)))),
                               3 * np.sin(1.5))
    assert len(traced) == 1


def test_a_description_that_fails_stores_nothing(store):
    def fails():
        raise ValueError("no jaxpr")
    traced = []
    function, _ = scaled(1.5, traced)
    np.testing.assert_allclose(np.asarray(kept(function, "sum", fails, store)(np.ones((2, 3)))), 3 * np.sin(1.5))
    assert not list(store.iterdir())
