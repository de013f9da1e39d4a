"""Test-wide settings: float64, strict dtype promotion, the persistent compilation cache.

The library never flips these (DESIGN §4.10); tests and the CLI do.
"""
import os
from pathlib import Path

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
_cache = os.environ.get("JAXSYNC_CACHE_DIR", str(Path.home() / ".cache" / "jaxsync" / "xla"))
Path(_cache).mkdir(parents=True, exist_ok=True)
jax.config.update("jax_compilation_cache_dir", _cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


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
