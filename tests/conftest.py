"""Test-wide settings: float64, strict dtype promotion, the persistent compilation cache.

The library never flips these (DESIGN §4.10); tests and the CLI do.
"""
import os
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
_cache = os.environ.get("JAXSYNC_CACHE_DIR", str(Path.home() / ".cache" / "jaxsync" / "xla"))
Path(_cache).mkdir(parents=True, exist_ok=True)
jax.config.update("jax_compilation_cache_dir", _cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
