"""Test-wide settings: float64, strict dtype promotion, the persistent compilation cache.

The library never flips these; tests and the CLI do (jaxsync.runtime.setup_jax).
"""
import jax
import pytest

from jaxsync.runtime import setup_jax

setup_jax()      # float64 and the persistent compilation cache, as the CLI does
jax.config.update("jax_numpy_dtype_promotion", "strict")


class FakeKeyValueClient:
    """The three calls of jax.distributed's key-value client that jaxsync.sweep.multihost uses,
    with the runtime's semantics: ``key_value_set`` refuses to overwrite a key (the runtime's
    default, allow_overwrite=False), ``key_value_dir_get`` returns [] for an empty prefix,
    ``blocking_key_value_get`` raises when the key does not come (here: at once)."""

    def __init__(self):
        self.kv = {}

    def key_value_set(self, key, value, allow_overwrite=False):
        if key in self.kv and not allow_overwrite:
            raise RuntimeError(f"ALREADY_EXISTS: {key}")
        self.kv[key] = value

    def key_value_dir_get(self, prefix):
        return sorted((k, v) for k, v in self.kv.items() if k.startswith(prefix))

    def blocking_key_value_get(self, key, timeout_ms):
        if key not in self.kv:
            raise RuntimeError(f"DEADLINE_EXCEEDED: {key}")
        return self.kv[key]


@pytest.fixture
def fake_kv(monkeypatch):
    """A fake key-value store in place of jax.distributed's (the test sets the process
    count and index it plays)."""
    from jaxsync.sweep import multihost
    client = FakeKeyValueClient()
    monkeypatch.setattr(multihost, "kv_client", lambda: client)
    return client
