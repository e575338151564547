"""The exported-program cache (tandemarm.xla.exported, cached_program, fingerprint): a
program loaded from disk is the traced one (bit for bit), keys follow what decides the
program, and what cannot be keyed is traced as before."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tandemarm import xla
from tandemarm.ident.flight import flight_loop
from tandemarm.model.multibody import end_effector
from tandemarm.sim import composite_loop


@pytest.fixture
def programs(tmp_path, monkeypatch):
    """An empty program folder and an empty in-process table."""
    monkeypatch.setenv("TANDEMARM_CACHE", str(tmp_path / "jax"))
    monkeypatch.setattr(xla, "_PROGRAMS", {})
    return tmp_path / "programs"


_EXPORTS: list = []  # calls of the patched jax.export.export: must stay empty where loaded


def _no_export(*a, **k):
    _EXPORTS.append(a)
    raise AssertionError("traced again: the program was not loaded from the cache")


def test_fingerprint_is_by_value():
    make = composite_loop.composite_loop.__wrapped__  # new objects, not the lru_cache's
    a, b = make(0.01), make(0.01)
    assert a is not b and a._fingerprint() == b._fingerprint() is not None
    assert make(0.01, delay=1)._fingerprint() != a._fingerprint()
    assert make(0.005)._fingerprint() != a._fingerprint()
    assert xla.fingerprint(np.arange(3.0)) != xla.fingerprint(np.arange(3))  # dtype counts
    assert xla.fingerprint((1.0, "x")) == xla.fingerprint((1.0, "x"))
    assert xla.fingerprint({"a": 1, "b": 2}) == xla.fingerprint({"b": 2, "a": 1})
    # a closure is keyed by what it closes over
    f1 = functools.partial(end_effector, np.zeros(3))
    f2 = functools.partial(end_effector, np.ones(3))
    assert xla.fingerprint(f1) != xla.fingerprint(f2)
    assert xla.fingerprint(jax.jit(end_effector)) == xla.fingerprint(jax.jit(end_effector))


def test_what_cannot_be_keyed_is_refused():
    with pytest.raises(xla.NotKeyable, match="not tandemarm's"):
        xla.fingerprint(lambda x: x)  # this test module's code is not in the source digest
    with pytest.raises(xla.NotKeyable):
        xla.fingerprint(object())
    assert xla.exported("t", lambda x: x + 1.0, (jnp.zeros(2),)) is None


def test_a_program_from_disk_is_the_traced_one(programs, params, monkeypatch):
    q = jnp.asarray([0.3, 1.2, -0.4])
    fn = jax.jit(end_effector)
    call, leaves = xla.exported("ee", fn, (params.arm, q))
    out = call(*leaves)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(fn(params.arm, q)))
    files = list(programs.glob("ee-*.jaxexport"))
    assert len(files) == 1
    # a new process (an empty table): loaded, not traced
    monkeypatch.setattr(xla, "_PROGRAMS", {})
    monkeypatch.setattr(jax.export, "export", _no_export)
    _EXPORTS.clear()
    call2, leaves2 = xla.exported("ee", fn, (params.arm, q))
    np.testing.assert_array_equal(np.asarray(call2(*leaves2)), np.asarray(out))
    assert not _EXPORTS
    # other shapes: another key (it would be traced: here the patched export refuses, and
    # the caller is told to call the function itself)
    assert xla.exported("ee", fn, (params.arm, jnp.zeros((3,), jnp.float32))) is None
    assert len(_EXPORTS) == 1
    # a torn or foreign file is traced again and rewritten
    files[0].write_bytes(b"not a program")
    monkeypatch.setattr(xla, "_PROGRAMS", {})
    monkeypatch.undo()
    monkeypatch.setenv("TANDEMARM_CACHE", str(programs.parent / "jax"))
    monkeypatch.setattr(xla, "_PROGRAMS", {})
    call3, leaves3 = xla.exported("ee", fn, (params.arm, q))
    np.testing.assert_array_equal(np.asarray(call3(*leaves3)), np.asarray(out))
    assert files[0].read_bytes() != b"not a program"


def test_switch_off_traces(programs, params, monkeypatch):
    monkeypatch.setenv(xla.PROGRAMS_SWITCH, "0")
    assert xla.exported("ee", jax.jit(end_effector), (params.arm, jnp.zeros(3))) is None
    assert not programs.exists()


def _linear_flight_inputs(n=300, batch=2):
    rng = np.random.default_rng(3)
    A = -0.5 * np.eye(9) + 0.05 * rng.standard_normal((9, 9))
    B = 0.2 * rng.standard_normal((9, 4))
    bp = {"pid": {"K": np.broadcast_to(0.1 * rng.standard_normal((4, 15)), (batch, 4, 15)),
                  "u_trim": np.zeros((batch, 4))},
          "plant": {"A": np.broadcast_to(A, (batch, 9, 9)),
                    "B": np.broadcast_to(B, (batch, 9, 4)), "u_trim": np.zeros((batch, 4))}}
    exo = {"noise": 1e-3 * rng.standard_normal((batch, n, 18)),
           "excitation": 0.1 * rng.standard_normal((batch, n, 4))}
    return bp, np.zeros((batch, 18)), exo


def test_loop_run_through_the_cache_equals_the_traced_loop(programs, params, monkeypatch):
    loop = flight_loop("linear", 0.01)
    bp, x0, exo = _linear_flight_inputs()
    res = loop.run(params, bp, x0, exo, batched=True, check=False)
    assert len(list(programs.glob("loop-*.jaxexport"))) == 1
    exo_j, x0_j, _ = loop._inputs(x0, exo, True)
    # the batch flies in lanes (one single run's program per run): each lane traced here
    assert loop.one_function()
    lanes = [loop._run(params, jax.tree.map(lambda a, i=i: a[i], bp), x0_j[i],
                       {k: v[i] for k, v in exo_j.items()}, batched=False)
             for i in range(x0.shape[0])]
    xs, sigs, oks = jax.tree.map(lambda *a: np.stack(a), *lanes)
    np.testing.assert_array_equal(res.x, np.asarray(xs))
    np.testing.assert_array_equal(res.ok, np.asarray(oks))
    assert set(res.signals) >= set(sigs)
    for k, v in sigs.items():
        np.testing.assert_array_equal(res.signals[k], np.asarray(v))
    # another loop object of the same structure in a "new process": loaded
    monkeypatch.setattr(xla, "_PROGRAMS", {})
    monkeypatch.setattr(jax.export, "export", _no_export)
    _EXPORTS.clear()
    again = flight_loop.__wrapped__("linear", 0.01)
    res2 = again.run(params, bp, x0, exo, batched=True, check=False)
    np.testing.assert_array_equal(res2.x, res.x)
    assert not _EXPORTS
    # compile ahead through the cache, then run: the same outputs' shapes
    info = again.compile(params, bp, x0, exo, batched=True)
    assert info[0].shape == res.x.shape and set(info[1]) == set(sigs)
    assert not _EXPORTS
    # the shapes alone, from the program's signature (nothing compiled or traced again)
    shapes = again.output_shapes(params, bp, x0, exo, batched=True)
    assert shapes[0].shape == res.x.shape and shapes[2].shape == res.ok.shape
    assert {k: v.shape for k, v in shapes[1].items()} == {k: v.shape for k, v in sigs.items()}
    assert not _EXPORTS


def test_the_oldest_programs_go_beyond_the_bound(programs, monkeypatch):
    import os

    programs.mkdir(parents=True)
    for i in range(5):
        f = programs / f"old{i}.jaxexport"
        f.write_bytes(b"x")
        os.utime(f, (1000 + i, 1000 + i))
    monkeypatch.setattr(xla, "PROGRAMS_KEPT", 3)
    xla._evict(programs)
    assert sorted(f.name for f in programs.iterdir()) == [
        "old2.jaxexport", "old3.jaxexport", "old4.jaxexport"]


def test_an_error_while_exporting_leaves_the_plain_path(programs, params, monkeypatch):
    def refuse(*a, **k):
        raise ValueError("cannot export this")

    monkeypatch.setattr(jax.export, "export", refuse)
    assert xla.exported("ee", jax.jit(end_effector), (params.arm, jnp.zeros(3))) is None


def test_an_output_tree_jax_cannot_serialize_is_used_but_not_kept(programs, params):
    """A program whose outputs hold a NamedTuple JAX has no serialization for (the
    estimator's state): served in this process, bit for bit, and not written."""
    from tandemarm.control import estimator as est

    def fn(q):
        return est.init()._replace(**{est.init()._fields[0]: q.sum()}), q * 2.0

    q = jnp.asarray([0.3, 1.2, -0.4])
    key = ("namedtuple-output", xla.fingerprint(end_effector))  # fn is a local function
    got = xla.exported("nt", fn, (q,), key=key)
    assert got is not None
    call, leaves = got
    out = call(*leaves)
    ref = fn(q)
    assert type(out[0]) is type(ref[0])
    for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(ref), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not list(programs.glob("nt-*.jaxexport"))
