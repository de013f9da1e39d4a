"""The on-disk cache of traced programs (jaxsync/sweep/trace_cache.py): a stored program is
reused only under the same key, gives bitwise the results of the uncached program, and a
corrupt entry is traced again instead of failing. (Through the whole sweep it is exercised by
tests/test_sweep_engine.py, whose in-process runs go through it and are compared bitwise with
chunk programs built without it, E1.)"""
import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsync.sweep import trace_cache as T


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    # JAXSYNC_CACHE_DIR names the XLA cache folder; the traces live beside it
    monkeypatch.setenv("JAXSYNC_CACHE_DIR", str(tmp_path / "xla"))
    monkeypatch.delenv(T.NO_TRACE_CACHE_ENV, raising=False)
    return tmp_path / "traces"


def _program():
    """A jitted fn(x, consts) with a pytree of consts, like the chunk program's (vals, ..., k)."""
    def element(x, k):
        s, c = jnp.sin(x * k["a"]), jnp.cos(x + k["b"][0])
        return {"y": s * c + k["b"][1], "z": jnp.sum(s)}
    return jax.jit(element)


def _args(n=8):
    x = jnp.linspace(0.0, 3.0, n)
    return x, {"a": jnp.asarray(1.7), "b": (jnp.asarray(0.3), jnp.asarray(-2.0))}


def _bits(out):
    return {k: np.asarray(v).tobytes() for k, v in out.items()}


def test_miss_then_hit_gives_bitwise_the_uncached_results(cache_dir):
    fn = _program()
    direct = _bits(fn(*_args()))
    first = T.cached(fn, "sweep-A", "chunk")
    assert _bits(first(*_args())) == direct and first.hit is False
    assert len(list(cache_dir.glob("chunk-*.bin"))) == 1
    again = T.cached(_program(), "sweep-A", "chunk")       # a new process, the same key
    assert _bits(again(*_args())) == direct and again.hit is True


def test_key_covers_identity_and_argument_shapes(cache_dir):
    T.cached(_program(), "sweep-A", "chunk")(*_args(8))
    other_id = T.cached(_program(), "sweep-B", "chunk")
    other_id(*_args(8))
    other_shape = T.cached(_program(), "sweep-A", "chunk")
    out = other_shape(*_args(16))
    assert other_id.hit is False and other_shape.hit is False
    assert out["y"].shape == (16,)
    assert len(list(cache_dir.glob("chunk-*.bin"))) == 3


def test_corrupt_entry_is_traced_again(cache_dir, caplog):
    fn = _program()
    direct = _bits(fn(*_args()))
    T.cached(fn, "sweep-A", "chunk")(*_args())
    (path,) = cache_dir.glob("chunk-*.bin")
    path.write_bytes(b"not a serialized program")
    c = T.cached(_program(), "sweep-A", "chunk")
    with caplog.at_level(logging.WARNING, logger=T.__name__):
        assert _bits(c(*_args())) == direct
    assert c.hit is False and "unreadable" in caplog.text
    assert T.cached(_program(), "sweep-A", "chunk").__call__(*_args()) is not None
    assert path.read_bytes() != b"not a serialized program"   # replaced by a good entry


def test_off_switches_return_the_program_itself(cache_dir, monkeypatch):
    fn = _program()
    assert T.cached(fn, None, "chunk") is fn                  # callers without an identity
    monkeypatch.setenv(T.NO_TRACE_CACHE_ENV, "1")
    assert T.cached(fn, "sweep-A", "chunk") is fn


@pytest.mark.parametrize("through_cache", [True, False])
def test_prepare_in_a_thread_compiles_once_and_the_call_reuses_it(cache_dir, caplog,
                                                                  through_cache, monkeypatch):
    """The sweep compiles its chunk program in a background thread (engine.PreparedProgram,
    via trace_cache.prepare, through the cache or as a plain jit): the later call in the main thread must run that executable (no second
    compile) and give bitwise the results of the plain program."""
    import threading
    direct = _bits(_program()(*_args()))
    if not through_cache:
        monkeypatch.setenv(T.NO_TRACE_CACHE_ENV, "1")
    c = T.cached(_program(), "sweep-A", "chunk")
    assert isinstance(c, T._Cached) == through_cache
    args = _args()
    old = jax.config.jax_log_compiles
    jax.config.update("jax_log_compiles", True)
    try:
        with caplog.at_level(logging.WARNING, logger="jax._src.dispatch"):
            t = threading.Thread(target=T.prepare, args=(c, *args))
            t.start()
            t.join()
            n_prepared = caplog.text.count("Finished XLA compilation")
            out = _bits(c(*args))
            n_after = caplog.text.count("Finished XLA compilation")
    finally:
        jax.config.update("jax_log_compiles", old)
    assert n_prepared >= 1 and n_after == n_prepared
    assert out == direct
