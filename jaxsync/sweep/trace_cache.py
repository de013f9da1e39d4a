"""An on-disk cache of TRACED chunk programs (jax.export), beside XLA's compilation cache.

Why: XLA's persistent compilation cache saves the compile of a warm sweep but not the trace
that precedes it. The component-form sweep element is some 11 000 jaxpr equations under
jit(shard_map(vmap)), and tracing it costs about 9 s of Python on the 2-core development CPU
(most of a warm quickstart's start-up; docs/performance.md). A traced program is a pure
function of the code and of what the element closes over, so it is stored as a serialized
``jax.export.Exported`` and a warm run deserializes it (milliseconds) instead of tracing.

What a stored program is keyed by (sha256 of all of it): the caller's ``identity`` (the
sweep's fingerprint: every result-affecting setting, the URDF file content included), the
code (a digest of every module of the installed jaxsync package), the jax and jaxlib versions,
the argument structure (tree definition, shapes, dtypes, shardings: so the chunk size and the
device count) and the name. A key mismatch in any of these is a miss, never a wrong program.

The program that runs is the same on a hit and on a miss: ``jit(exported.call)`` of the
flattened arguments (a miss exports, stores, and then runs that same call), so results do not
depend on whether the cache was warm (tests/test_trace_cache.py, bitwise). An unreadable or
corrupt entry is traced again; a cache that cannot be written, or a program that cannot be
exported, runs uncached (it is an optimisation; a run never fails for it).
``JAXSYNC_NO_TRACE_CACHE=1`` turns it off; multi-process runs never use it.
"""
from __future__ import annotations

import hashlib
import logging
import os
from pathlib import Path

__all__ = ["NO_TRACE_CACHE_ENV", "trace_cache_dir", "cached", "prepare"]

log = logging.getLogger(__name__)

#: Environment variable that turns the trace cache off (any non-empty value).
NO_TRACE_CACHE_ENV = "JAXSYNC_NO_TRACE_CACHE"
#: Bumped when the stored format or the flattening convention changes.
_FORMAT = "1"


def trace_cache_dir() -> Path:
    """``traces/`` next to the XLA compilation cache (``JAXSYNC_CACHE_DIR`` moves both)."""
    from ..runtime import default_cache_dir
    return Path(default_cache_dir()).parent / "traces"


def _key(name: str, identity: str, leaves, treedef) -> str:
    import jax
    import jaxlib

    from ..bounds.constants import _source_digest
    h = hashlib.sha256()
    parts = [_FORMAT, name, identity, _source_digest(), jax.__version__, jaxlib.__version__,
             repr(treedef)]
    for x in leaves:
        parts += [str(x.shape), str(x.dtype), repr(getattr(x, "sharding", None))]
    for part in parts:
        h.update(str(part).encode())
        h.update(b"\0")
    return h.hexdigest()


class _Cached:
    """``fn(*args)`` through a stored (or freshly exported) traced program; see the module
    docstring. ``hit`` says how the program was obtained (None before the first call)."""

    def __init__(self, fn, identity: str, name: str):
        self.fn, self.identity, self.name = fn, identity, name
        self._call = None
        self._treedef = None
        self.hit = None

    def __call__(self, *args):
        leaves, call = self._program(args)
        return call(*leaves)

    def _program(self, args):
        """(flat leaves of ``args``, the jitted program for their structure): loaded or
        exported once per tree structure."""
        import jax
        leaves, treedef = jax.tree_util.tree_flatten(args)
        if self._call is None or treedef != self._treedef:
            self._call = self._load_or_export(leaves, treedef)
            self._treedef = treedef
        return leaves, self._call

    def prepare(self, *args) -> None:
        """Trace (or load) and compile the program for arguments like ``args`` without running
        it. A later call with arguments of the same structure, shapes, dtypes and shardings
        runs that executable at once (jax keeps the executable of ``jit(...).lower(...)
        .compile()`` for the jit's own calls), so a sweep can compile its chunk program in a
        thread while it does other work (jaxsync.sweep.engine.PreparedProgram)."""
        leaves, call = self._program(args)
        call.lower(*leaves).compile()

    def _load_or_export(self, leaves, treedef):
        import jax
        from jax import export

        from ..runtime import atomic_write
        fn = self.fn
        flat = jax.jit(lambda *l: fn(*jax.tree_util.tree_unflatten(treedef, l)))
        path = trace_cache_dir() / f"{self.name}-{_key(self.name, self.identity, leaves, treedef)}.bin"
        try:
            exp = export.deserialize(bytearray(path.read_bytes()))
            self.hit = True
            log.info("trace cache hit %s", path.name)
            return self._named(exp.call)
        except FileNotFoundError:
            pass
        except Exception as err:  # noqa: BLE001  (corrupt or foreign entry: trace again)
            log.warning("trace cache entry %s unreadable (%s); tracing again", path.name, err)
        self.hit = False
        try:
            exp = export.export(flat)(*leaves)
        except Exception as err:  # noqa: BLE001  (not exportable: run the plain program)
            log.warning("trace cache: %s not exportable (%s); running it uncached", self.name, err)
            return flat
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(path, bytes(exp.serialize()))
        except Exception as err:  # noqa: BLE001  (unwritable cache, missing flatbuffers, ...)
            log.info("trace cache: %s not stored (%s)", path.name, err)
        return self._named(exp.call)

    def _named(self, call):
        """jit(call) under the wrapped program's name, so compile logs and profiles still say
        ``jit(element)`` (as the uncached program does)."""
        import jax

        def program(*leaves):
            return call(*leaves)
        program.__name__ = program.__qualname__ = getattr(self.fn, "__name__", self.name)
        return jax.jit(program)


def prepare(fn, *args) -> None:
    """Compile ``fn`` (what :func:`cached` returned: a cached program or a plain jit) for
    arguments like ``args`` without running it; see ``_Cached.prepare``."""
    if isinstance(fn, _Cached):
        fn.prepare(*args)
    else:
        fn.lower(*args).compile()


def cached(fn, identity: str | None, name: str):
    """``fn`` itself when ``identity`` is None, the cache is off or this is a multi-process
    run; else a callable with fn's signature that traces fn at most once per key."""
    import jax
    if identity is None or os.environ.get(NO_TRACE_CACHE_ENV) or jax.process_count() > 1:
        return fn
    return _Cached(fn, identity, name)
