"""Constants, errors and small helpers shared by the store modules (atomic writes, JSON,
config diffs)."""
from __future__ import annotations

import datetime as _dt
import errno
import json
import logging
import re
from pathlib import Path
from typing import Any, Mapping, Optional

from ...codes import EXIT_INPUT, EXIT_IO, EXIT_LOCKED  # noqa: F401  (re-exported)
from ...runtime import atomic_write as _atomic_write_bytes  # noqa: F401  (used by chunks)
from ...runtime import fsync_dir as _fsync_dir  # noqa: F401  (used by chunks)

log = logging.getLogger("jaxsync.sweep.store")

FORMAT = 1

LOCK_NAME = ".jaxsync.lock"
CHUNK_DIR = "chunks"
CORRUPT_DIR = ".corrupt"
MANIFEST_NAME = "manifest.jsonl"
CONFIG_NAME = "config.json"
YAML_NAME = "resolved_config.yaml"
PROVENANCE_NAME = "provenance.json"
TMP_PATTERN = "*.tmp*"

_CHUNK_RE = re.compile(r"^chunk_(\d+)_(\d+)\.npz$")
_META_KEY = "__meta__"
_IDX_KEY = "idx"
_RESERVED = {_META_KEY, _IDX_KEY, "computed"}
_NO_SPACE = {errno.ENOSPC, errno.EFBIG, getattr(errno, "EDQUOT", errno.ENOSPC)}
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)
_PROBE_PREFIX = ".jaxsync-probe-"


# ------------------------------------------------------------------------------------ errors

class StoreError(Exception):
    """An error the CLI reports as one line with ``exit_code`` (2 input/mismatch, 3 I/O, 75
    locked)."""

    def __init__(self, message: str, exit_code: int = EXIT_IO):
        msg = "; ".join(p.strip() for p in str(message).splitlines() if p.strip())
        super().__init__(msg)
        self.exit_code = exit_code

    @property
    def message(self) -> str:
        return str(self)


class IncompleteSweepError(StoreError):
    """The sweep is not complete (exit 2). Attributes give the progress."""

    def __init__(self, message: str, runs_done: int, n_total: int, chunks_done: int,
                 n_chunks: int):
        super().__init__(message, EXIT_INPUT)
        self.runs_done, self.n_total = runs_done, n_total
        self.chunks_done, self.n_chunks = chunks_done, n_chunks


class _Corrupt(Exception):
    pass


def _reason(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror + (f": {exc.filename}" if exc.filename else "")
    return str(exc) or type(exc).__name__


# ------------------------------------------------------------------------------------ helpers

def _utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _json_default(o: Any):
    import numpy as np   # lazy: the package imports without numpy (see __init__)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, (set, frozenset)):
        return sorted(o)
    if isinstance(o, (Path, bytes)):
        return str(o)
    return repr(o)


def _dumps(obj: Any, indent: Optional[int] = None) -> str:
    return json.dumps(obj, sort_keys=True, default=_json_default, indent=indent,
                      allow_nan=True, ensure_ascii=False)


def _normalise(obj: Any) -> Any:
    """What ``obj`` becomes after a JSON round trip (tuples -> lists, numpy -> Python)."""
    return json.loads(_dumps(obj))


def _flatten(d: Any, prefix: str = "") -> dict:
    if isinstance(d, dict):
        out = {}
        if not d and prefix:
            out[prefix] = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: d}


def _fmt(v: Any) -> str:
    return json.dumps(v, default=_json_default, ensure_ascii=False)


def config_diff(old: Mapping, new: Mapping) -> list[str]:
    """Key-level diff of two nested config dicts (dotted paths, lists compared whole), e.g.
    ``changed: gains.mu1.geomspace: [10, 10000.0, 64] -> [10, 10000.0, 32]``; also ``added:`` and
    ``removed:``. Values are compared after a JSON round trip, by their JSON text."""
    fo, fn = _flatten(_normalise(old)), _flatten(_normalise(new))
    lines = []
    for k in sorted(set(fo) | set(fn)):
        if k in fo and k in fn:
            if _fmt(fo[k]) != _fmt(fn[k]):
                lines.append(f"changed: {k}: {_fmt(fo[k])} -> {_fmt(fn[k])}")
        elif k in fo:
            lines.append(f"removed: {k}: {_fmt(fo[k])}")
        else:
            lines.append(f"added: {k}: {_fmt(fn[k])}")
    return lines


