"""Process set-up and the small I/O helpers every entry point shares (no jax import at load).

- :func:`default_xla_flags` and :func:`setup_jax`: what a command line entry point does
  before any computation (XLA's loop options, one CPU host device per core, float64, the
  persistent compilation cache). The library itself never flips these settings; the CLI,
  the scripts and the tests do.
- :func:`atomic_write`: the one way jaxsync writes a file that must never be seen half written.
- :func:`json_float` / :func:`json_safe`: numbers made safe for strict JSON.

This module imports nothing from jaxsync and jax only inside :func:`setup_jax`, so that it can
run before jax is imported (XLA_FLAGS must be set first).
"""
from __future__ import annotations

import math
import os
import sys
import threading
from pathlib import Path


__all__ = ["CACHE_ENV", "DEVICES_ENV", "LOOP_FLAGS", "default_cache_dir", "default_xla_flags",
           "with_loop_flags", "use_loop_flags", "setup_jax",
           "fsync_dir", "atomic_write", "remove_partial_files", "json_float",
           "json_safe"]

#: Environment variable naming the persistent compilation cache folder.
CACHE_ENV = "JAXSYNC_CACHE_DIR"
#: Environment variable giving the number of CPU host devices (default: one per core).
DEVICES_ENV = "JAXSYNC_DEVICES"
#: Compiles faster than this many seconds are not written to the persistent cache. 0: every
#: program is kept, the small ones too. A sweep's start-up runs some 30 small programs (a
#: few ms to 0.7 s of compile each: the builder's eager operations, the initial conditions,
#: the per-gain Theorem 3 table); read back they cost milliseconds, and the warm main job
#: took 1-2.5 s less, four pairs alternated (docs/performance.md, "The main job, measured").
CACHE_MIN_COMPILE_S = 0.0


def default_cache_dir() -> str:
    return os.environ.get(CACHE_ENV, str(Path.home() / ".cache" / "jaxsync" / "xla"))


#: XLA options every jaxsync entry point runs with
#: (docs/performance.md, "XLA's small-loop threshold").
#: (1) Compile every while loop into one kernel: XLA:CPU does so only for loops under 1 024
#: bytes of estimated traffic, which no jaxsync time loop is, and otherwise runs each step as
#: a few hundred kernel launches (the chunk programs 1.3-3.6x faster, and the sampled-data
#: loop's results no longer depend on the chunk size). (2) No loop-invariant code motion:
#: under (1) the invariants it hoists out of the time loops were merged in the multi-device
#: program and not in the one-device program, whose results then rounded differently
#: (measured); recomputed in the loop they cost nothing measurable.
LOOP_FLAGS = ("--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold="
              "1000000000000000",
              "--xla_disable_hlo_passes=while-loop-invariant-code-motion")
#: The XLA_FLAGS options that LOOP_FLAGS set: a user's own value of either wins.
LOOP_FLAG_KEYS = ("xla_backend_extra_options", "xla_disable_hlo_passes")


def with_loop_flags(flags: str) -> str:
    """XLA_FLAGS text ``flags`` with :data:`LOOP_FLAGS` added, unless it sets either option
    itself (then it is returned as it is: the user's choice wins, and results may round
    differently from jaxsync's default)."""
    if any(k in flags for k in LOOP_FLAG_KEYS):
        return flags
    return " ".join([flags, *LOOP_FLAGS]).strip()


def use_loop_flags() -> None:
    """Add :data:`LOOP_FLAGS` to XLA_FLAGS (see :func:`with_loop_flags`) while jax is not
    imported yet (XLA reads the variable once; afterwards this does nothing)."""
    if "jax" not in sys.modules:
        os.environ["XLA_FLAGS"] = with_loop_flags(os.environ.get("XLA_FLAGS", ""))


def default_xla_flags() -> None:
    """Set XLA_FLAGS for a jaxsync process: :data:`LOOP_FLAGS` (see :func:`with_loop_flags`)
    and, on CPU, one host device per core so each chunk is sharded over all of them (XLA runs
    one host device on about one core; an explicit XLA_FLAGS device count or JAXSYNC_DEVICES
    wins). Must happen before jax is imported (it does nothing once it is)."""
    if "jax" in sys.modules:
        return
    flags = with_loop_flags(os.environ.get("XLA_FLAGS", ""))
    if "xla_force_host_platform_device_count" not in flags:
        n = os.environ.get(DEVICES_ENV) or str(len(os.sched_getaffinity(0))
                                               if hasattr(os, "sched_getaffinity")
                                               else os.cpu_count() or 1)
        flags = (flags + f" --xla_force_host_platform_device_count={int(n)}").strip()
    os.environ["XLA_FLAGS"] = flags


def setup_jax(cache_dir: str | None = None) -> None:
    """XLA's loop options (:data:`LOOP_FLAGS`, when jax is not imported yet), float64 and the
    persistent compilation cache, before any computation. A cache that cannot be created is
    skipped (it is an optimisation; a run never fails for it)."""
    use_loop_flags()
    import jax
    jax.config.update("jax_enable_x64", True)
    cache = cache_dir or default_cache_dir()
    try:
        Path(cache).mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_S)
    except OSError:
        pass


# --------------------------------------------------------------------------- atomic files

def fsync_dir(path) -> None:
    """fsync a folder, so that a rename or a new file in it survives a crash."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


#: Temp files of the :func:`atomic_write` calls in progress (paths as str), registered before
#: the file is created and dropped after its rename or removal, so that
#: :func:`remove_partial_files` can delete them when the process is stopped in the middle of a
#: write (a second SIGINT/SIGTERM ends a CLI run with ``os._exit``, which runs no ``finally``).
_PARTIAL: set = set()
#: Re-entrant: the signal handler that calls :func:`remove_partial_files` runs in the main
#: thread, possibly while that thread is inside a ``with _PARTIAL_LOCK`` block.
_PARTIAL_LOCK = threading.RLock()


def _create_temp(path: Path):
    """Create ``.<name>.<random>.tmp`` next to ``path`` for writing; returns (fd, temp path).
    Mode 0666 masked by the umask, i.e. what a plain ``open(path, "w")`` gives (0644 under
    umask 022; docs/reliability.md), not the 0600 of ``tempfile.mkstemp``."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = str(path.parent / f".{path.name}.{os.urandom(6).hex()}.tmp")
        with _PARTIAL_LOCK:
            _PARTIAL.add(tmp)           # before it exists: a stop in between leaves nothing
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            _forget(tmp)
        except BaseException:
            _forget(tmp)
            raise
    raise FileExistsError(f"no free temp file name next to {path}")


def _forget(tmp: str) -> None:
    with _PARTIAL_LOCK:
        _PARTIAL.discard(tmp)


def remove_partial_files() -> int:
    """Delete the temp files of the :func:`atomic_write` calls in progress, in any thread; for
    a process that is about to ``os._exit`` (their targets keep their old content). Returns
    how many were deleted. Never raises."""
    n = 0
    try:
        if not _PARTIAL_LOCK.acquire(timeout=1.0):   # another thread holds it for microseconds
            return 0
        try:
            paths = list(_PARTIAL)
            _PARTIAL.clear()
        finally:
            _PARTIAL_LOCK.release()
        for tmp in paths:
            try:
                os.unlink(tmp)
                n += 1
            except OSError:             # not created yet, or already renamed
                pass
    except BaseException:               # a process on its way out: nothing may stop it
        pass
    return n


def atomic_write(path, data) -> None:
    """Write ``data`` to ``path`` so that ``path`` is either its old content or the whole new
    one, also after a crash: a temp file in the same folder (named ``.<name>.<random>.tmp``),
    flush, fsync, ``os.replace``, fsync the folder. ``data`` is bytes, a str (written as
    UTF-8), or a callable ``write(fh)`` that writes to the open binary file. On an error the
    temp file is removed and the error re-raised; an existing ``path`` is then untouched. The
    folder must exist. A process stopped at once in the middle (``os._exit`` after a second
    signal) removes the temp file first (:func:`remove_partial_files`); after a kill -9 it
    stays, and the sweep store deletes it when it next opens the folder.

    The file gets the mode a plain ``open(path, "w")`` would give it, 0666 masked by the
    process umask (0644 under umask 022; docs/reliability.md)."""
    path = Path(path)
    if isinstance(data, str):
        data = data.encode("utf-8")
    tmp = None
    try:
        fd, tmp = _create_temp(path)
        with os.fdopen(fd, "wb") as fh:
            if callable(data):
                data(fh)
            else:
                fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        _forget(tmp)
        tmp = None
        fsync_dir(path.parent)
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            _forget(tmp)


# --------------------------------------------------------------------------- JSON numbers

def json_float(x, *, inf_as_text: bool = False):
    """``x`` as a Python float for strict JSON (``allow_nan=False``): NaN, a missing value or
    something that is not a number -> None; +-inf -> None, or the strings ``"inf"``/``"-inf"``
    when ``inf_as_text`` (where an infinite value means something, e.g. a blow-up time)."""
    if x is None:
        return None
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    if math.isfinite(x):
        return x
    if inf_as_text and not math.isnan(x):
        return "inf" if x > 0 else "-inf"
    return None


def json_safe(obj, *, inf_as_text: bool = False):
    """Recursively: mappings (keys as str), lists/tuples, numpy arrays and scalars -> plain
    Python; floats through :func:`json_float`; bools and ints kept; anything else -> str.
    (numpy is imported here, not at module load: the CLI's signal set-up imports this module
    before anything heavy.)"""
    import numpy as np
    if isinstance(obj, dict):
        return {str(k): json_safe(v, inf_as_text=inf_as_text) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v, inf_as_text=inf_as_text) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist(), inf_as_text=inf_as_text)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return json_float(obj, inf_as_text=inf_as_text)
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)
