"""Chunk files, manifest, resume: the ``SweepStore`` of one sweep in one output folder."""
from __future__ import annotations

import bisect
import datetime as _dt
import fnmatch
import hashlib
import json
import os
import socket
import zipfile
from pathlib import Path
from typing import Mapping, Optional

import numpy as np

from ._base import (CHUNK_DIR, CONFIG_NAME, CORRUPT_DIR, EXIT_INPUT, EXIT_IO, FORMAT, LOCK_NAME,
                    MANIFEST_NAME, PROVENANCE_NAME, TMP_PATTERN, YAML_NAME, IncompleteSweepError,
                    StoreError, _CHUNK_RE, _Corrupt, _IDX_KEY, _META_KEY, _NO_SPACE, _PROBE_PREFIX,
                    _RESERVED, _ZIP_TIME, _atomic_write_bytes, _dumps, _fsync_dir, _reason,
                    _utc_now, config_diff, log)
from .lock import _LockMixin
from .netcdf import _NetcdfMixin


def chunk_digest(sweep_id: str, g0: int, g1: int, arrays: Mapping[str, np.ndarray]) -> str:
    """sha256 over (format, sweep_id, g0, g1) and, by sorted name, each array's name, dtype,
    shape and C-order bytes. ``arrays`` includes ``idx`` (not ``__meta__``)."""
    h = hashlib.sha256()
    h.update(_dumps({"format": FORMAT, "sweep_id": sweep_id, "g0": int(g0),
                     "g1": int(g1)}).encode())
    for name in sorted(arrays):
        a = np.require(np.asarray(arrays[name]), requirements="C")
        h.update(json.dumps([name, a.dtype.str, list(a.shape)]).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def read_manifest(path) -> list[dict]:
    """The records of ``manifest.jsonl``. A torn last line (no trailing newline) is ignored, as
    in Optuna's journal storage; an unparseable complete line is skipped with a warning."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return []
    lines = data.split(b"\n")
    if lines and lines[-1]:
        log.debug("manifest %s: ignoring torn last line", path)
    records = []
    for i, line in enumerate(lines[:-1]):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except ValueError:
            log.warning("manifest %s: line %d is not JSON; skipped", path, i + 1)
    return records


def _chunk_name(g0: int, g1: int) -> str:
    return f"chunk_{g0:09d}_{g1:09d}.npz"


def _write_npz(fh, payload: Mapping[str, np.ndarray]) -> None:
    """An .npz that ``np.load`` reads, with fixed member timestamps (deterministic bytes)."""
    with zipfile.ZipFile(fh, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, arr in payload.items():
            info = zipfile.ZipInfo(name + ".npy", date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_STORED
            info.external_attr = 0o644 << 16
            with zf.open(info, mode="w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asarray(arr), allow_pickle=False)


def _fill_missing(a: np.ndarray) -> None:
    k = a.dtype.kind
    if k in "fc":
        a.fill(np.nan)
    elif k == "i":
        a.fill(np.iinfo(a.dtype).min)
    elif k == "u":
        a.fill(np.iinfo(a.dtype).max)
    else:
        a.fill(0)



# ------------------------------------------------------------------------------------ store

class SweepStore(_LockMixin, _NetcdfMixin):
    """Chunk files of one sweep in one output folder. See the module docstring for the layout.

    ``n_chunks`` must equal ceil(n_total / chunk_size) (the current chunk grid); chunk files
    written with another chunk size are reused by index coverage.
    """

    def __init__(self, out_dir, sweep_id: str, n_chunks: int, chunk_size: int, n_total: int):
        if not isinstance(sweep_id, str) or not sweep_id:
            raise ValueError("sweep_id must be a non-empty string")
        n_total, chunk_size, n_chunks = int(n_total), int(chunk_size), int(n_chunks)
        if n_total < 1 or chunk_size < 1:
            raise ValueError(f"n_total ({n_total}) and chunk_size ({chunk_size}) must be >= 1")
        if n_chunks != -(-n_total // chunk_size):
            raise ValueError(f"n_chunks {n_chunks} != ceil(n_total {n_total} / chunk_size "
                             f"{chunk_size})")
        self.out_dir = Path(out_dir)
        self.sweep_id = sweep_id
        self.n_total, self.chunk_size, self.n_chunks = n_total, chunk_size, n_chunks
        self._mode: Optional[str] = None          # None | "write" | "read"
        self._lock_fd: Optional[int] = None
        self._starts: list[int] = []               # accepted ranges, sorted, non-overlapping
        self._ends: list[int] = []
        self._files: dict[tuple[int, int], Path] = {}
        self.chunks_written = 0                    # by this process since open
        self.corrupt: list[tuple[str, str]] = []   # (file name, reason) found by scans
        self.previous_provenance: list[dict] = []  # earlier runs of this sweep (resumes)
        self._provenance: dict = {}

    # paths
    @property
    def chunks_dir(self) -> Path:
        return self.out_dir / CHUNK_DIR

    @property
    def lock_path(self) -> Path:
        return self.out_dir / LOCK_NAME

    @property
    def manifest_path(self) -> Path:
        return self.out_dir / MANIFEST_NAME

    @property
    def config_path(self) -> Path:
        return self.out_dir / CONFIG_NAME

    @property
    def provenance_path(self) -> Path:
        return self.out_dir / PROVENANCE_NAME

    @property
    def is_open(self) -> bool:
        return self._mode is not None

    def __repr__(self):
        return (f"SweepStore({str(self.out_dir)!r}, sweep_id={self.sweep_id!r}, "
                f"n_total={self.n_total}, chunk_size={self.chunk_size}, mode={self._mode})")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    # ---------------------------------------------------------------------------- open/close

    def open(self, resolved_config_yaml: str, config_dict: Mapping, provenance: Mapping,
             overwrite: bool = False) -> "SweepStore":
        """Probe, lock, check the folder's sweep identity, clean up, write the config and
        provenance files, verify the existing chunk files. Returns ``self``.

        Raises StoreError: exit 3 if the folder is not writable (before anything else), 75 if
        another process holds the lock, 2 if the folder holds another sweep (with a key-level
        diff of the configs) unless ``overwrite`` (then the old contents are moved into
        ``.trash-<timestamp>/``).
        """
        if self._mode is not None:
            raise RuntimeError("store is already open")
        self._probe_writable()
        self._acquire_lock()
        try:
            try:
                self._check_existing(config_dict, overwrite)
                self._remove_stale_tmp()
                self._repair_manifest()
                prov = dict(provenance)
                if self.previous_provenance:
                    prov["previous_runs"] = self.previous_provenance
                self._provenance = prov
                _atomic_write_bytes(self.out_dir / YAML_NAME, resolved_config_yaml.encode())
                _atomic_write_bytes(self.config_path, (_dumps(
                    {"format": FORMAT, "sweep_id": self.sweep_id, "n_total": self.n_total,
                     "config": config_dict}, indent=1) + "\n").encode())
                _atomic_write_bytes(self.provenance_path, (_dumps(prov, indent=1) + "\n").encode())
                self.chunks_dir.mkdir(exist_ok=True)
            except OSError as exc:
                raise StoreError(f"cannot prepare output folder {self.out_dir}: {_reason(exc)}",
                                 EXIT_IO) from exc
            self._mode = "write"
            self._scan(quarantine=True)
            self._append_manifest({
                "event": "open", "sweep_id": self.sweep_id, "n_total": self.n_total,
                "chunk_size": self.chunk_size, "n_chunks": self.n_chunks,
                "runs_done": self.completed_count(), "verified_files": len(self._files),
                "resumed": bool(self.previous_provenance), "host": socket.gethostname()})
        except BaseException:
            self._mode = None
            self._release_lock()
            raise
        log.info("opened %s: %d/%d runs already done", self.out_dir, self.completed_count(),
                 self.n_total)
        return self

    def open_readonly(self) -> "SweepStore":
        """Attach without the lock and without writing anything: for aggregation or
        inspection, also while a run is going on. Corrupt chunk files are ignored with a
        warning (not moved). StoreError exit 2 if the folder holds no sweep or another one."""
        if self._mode is not None:
            raise RuntimeError("store is already open")
        try:
            stored = json.loads(self.config_path.read_text())
        except FileNotFoundError:
            raise StoreError(f"{self.out_dir} holds no sweep (no {CONFIG_NAME})", EXIT_INPUT)
        except (OSError, ValueError) as exc:
            raise StoreError(f"cannot read {self.config_path}: {_reason(exc)}", EXIT_INPUT)
        if stored.get("sweep_id") != self.sweep_id:
            raise StoreError(f"{self.out_dir} holds sweep {stored.get('sweep_id')}, not "
                             f"{self.sweep_id}", EXIT_INPUT)
        if stored.get("n_total") != self.n_total:
            raise StoreError(f"{self.out_dir}: stored n_total {stored.get('n_total')} != "
                             f"{self.n_total}", EXIT_INPUT)
        self._mode = "read"
        try:
            self._scan(quarantine=False)
        except BaseException:
            self._mode = None
            raise
        return self

    def open_worker(self) -> "SweepStore":
        """Attach as a multi-host worker (a ``jax.distributed`` process other than 0): process
        0 holds the lock and wrote the config; a worker only writes its own chunks (atomically,
        disjoint ranges) and never touches config, provenance or the lock."""
        self.open_readonly()
        self._mode = "write"
        return self

    def close(self) -> None:
        """Log the close in the manifest and release the lock. Idempotent."""
        if self._mode == "write":
            try:
                self._append_manifest({"event": "close", "chunks_written": self.chunks_written,
                                       "runs_done": self.completed_count()})
            except StoreError as exc:
                log.warning("%s", exc)
            log.info("chunks_written=%d runs_done=%d/%d", self.chunks_written,
                     self.completed_count(), self.n_total)
        self._mode = None
        self._release_lock()

    def _require_open(self, write: bool = False) -> None:
        if self._mode is None or (write and self._mode != "write"):
            raise RuntimeError("store is not open" + (" for writing" if write else ""))

    def _probe_writable(self) -> None:
        out = self.out_dir
        try:
            out.mkdir(parents=True, exist_ok=True)
            probe = out / f"{_PROBE_PREFIX}{os.getpid()}-{os.urandom(4).hex()}"
            with open(probe, "xb") as fh:
                fh.write(b"probe")
                fh.flush()
                os.fsync(fh.fileno())
            os.unlink(probe)
        except FileExistsError as exc:
            raise StoreError(f"output folder {out} is not writable: {_reason(exc)} (exists and "
                             f"is not a folder)", EXIT_IO) from exc
        except OSError as exc:
            raise StoreError(f"output folder {out} is not writable: {_reason(exc)}",
                             EXIT_IO) from exc

    def _sweep_entries(self) -> list[Path]:
        """Everything in the folder that belongs to a sweep (all but lock, probes, trash)."""
        keep = (LOCK_NAME,)
        return sorted(p for p in self.out_dir.iterdir()
                      if p.name not in keep and not p.name.startswith((".trash-", _PROBE_PREFIX)))

    def _check_existing(self, config_dict: Mapping, overwrite: bool) -> None:
        self.previous_provenance = []
        stored = None
        if self.config_path.exists():
            try:
                stored = json.loads(self.config_path.read_text())
                if not isinstance(stored, dict):
                    raise ValueError("not a JSON object")
            except ValueError as exc:
                if not overwrite:
                    raise StoreError(f"{self.config_path} is unreadable ({exc}); pass overwrite "
                                     f"(--overwrite) to start afresh", EXIT_INPUT) from exc
                stored = {}
        has_chunks = False
        if self.chunks_dir.is_dir():
            with os.scandir(self.chunks_dir) as it:
                has_chunks = any(_CHUNK_RE.match(e.name) for e in it)
        if stored is None and not has_chunks and not self.manifest_path.exists():
            return                                          # a fresh folder
        if overwrite:
            self._move_to_trash()
            return
        if stored is None:
            raise StoreError(f"{self.out_dir} holds chunk files but no {CONFIG_NAME}; pass "
                             f"overwrite (--overwrite) to move them aside", EXIT_INPUT)
        old_id = stored.get("sweep_id")
        if old_id != self.sweep_id:
            diff = config_diff(stored.get("config", {}), config_dict)
            shown = diff[:8] + ([f"(+{len(diff) - 8} more)"] if len(diff) > 8 else [])
            what = "; ".join(shown) if diff else "configs equal key by key"
            raise StoreError(
                f"{self.out_dir} holds sweep {old_id}, not {self.sweep_id} ({what}); pass "
                f"overwrite (--overwrite) to move the old results aside, or choose another "
                f"output folder", EXIT_INPUT)
        if stored.get("n_total") != self.n_total:
            raise StoreError(f"{self.out_dir}: stored n_total {stored.get('n_total')} != "
                             f"{self.n_total} for the same sweep_id", EXIT_INPUT)
        try:
            old = json.loads(self.provenance_path.read_text())
            if isinstance(old, dict):
                hist = old.pop("previous_runs", [])
                self.previous_provenance = (hist if isinstance(hist, list) else []) + [old]
        except (OSError, ValueError):
            log.warning("%s unreadable; earlier provenance not kept", self.provenance_path)

    def _move_to_trash(self) -> None:
        entries = self._sweep_entries()
        if not entries:
            return
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        trash = self.out_dir / f".trash-{stamp}-{os.getpid()}"
        i = 0
        while trash.exists():
            i += 1
            trash = self.out_dir / f".trash-{stamp}-{os.getpid()}-{i}"
        trash.mkdir()
        for p in entries:
            os.replace(p, trash / p.name)
        _fsync_dir(self.out_dir)
        log.warning("overwrite: moved the previous contents of %s to %s", self.out_dir, trash)

    def _remove_stale_tmp(self) -> None:
        for d in (self.out_dir, self.chunks_dir):
            if not d.is_dir():
                continue
            with os.scandir(d) as it:
                stale = [e.path for e in it if e.is_file(follow_symlinks=False)
                         and fnmatch.fnmatch(e.name, TMP_PATTERN)]
            for path in stale:
                os.unlink(path)
                log.info("removed stale temp file %s", path)

    def _repair_manifest(self) -> None:
        """Cut a torn last line (no newline) so that appends start on a fresh line."""
        p = self.manifest_path
        if not p.exists():
            return
        with open(p, "r+b") as fh:
            size = fh.seek(0, os.SEEK_END)
            if size == 0:
                return
            fh.seek(size - 1)
            if fh.read(1) == b"\n":
                return
            pos, block, cut = size, 65536, 0
            while pos > 0:
                start = max(0, pos - block)
                fh.seek(start)
                buf = fh.read(pos - start)
                k = buf.rfind(b"\n")
                if k >= 0:
                    cut = start + k + 1
                    break
                pos = start
            fh.truncate(cut)
            fh.flush()
            os.fsync(fh.fileno())
        log.warning("manifest %s: removed a torn last line (%d bytes)", p, size - cut)

    def _append_manifest(self, record: dict) -> None:
        rec = {"time": _utc_now(), "pid": os.getpid(), **record}
        line = (_dumps(rec) + "\n").encode()
        try:
            fd = os.open(self.manifest_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        except OSError as exc:
            raise StoreError(f"cannot append to {self.manifest_path}: {_reason(exc)}",
                             EXIT_IO) from exc
        try:
            size = os.fstat(fd).st_size
            try:
                view = memoryview(line)
                while view:
                    n = os.write(fd, view)
                    view = view[n:]
                os.fsync(fd)
            except OSError as exc:
                try:
                    os.ftruncate(fd, size)
                except OSError:
                    pass
                raise StoreError(f"cannot append to {self.manifest_path}: {_reason(exc)}",
                                 EXIT_IO) from exc
        finally:
            os.close(fd)

    def update_provenance(self, extra: Mapping) -> None:
        """Merge ``extra`` (e.g. final status counts, end time) into provenance.json,
        atomically."""
        self._require_open(write=True)
        self._provenance.update(extra)
        try:
            _atomic_write_bytes(self.provenance_path,
                                (_dumps(self._provenance, indent=1) + "\n").encode())
        except OSError as exc:
            raise StoreError(f"cannot write {self.provenance_path}: {_reason(exc)}",
                             EXIT_IO) from exc

    # ---------------------------------------------------------------------------- coverage

    def _overlaps(self, g0: int, g1: int) -> Optional[tuple[int, int]]:
        i = bisect.bisect_right(self._starts, g0) - 1
        if i >= 0 and self._ends[i] > g0:
            return self._starts[i], self._ends[i]
        if i + 1 < len(self._starts) and self._starts[i + 1] < g1:
            return self._starts[i + 1], self._ends[i + 1]
        return None

    def _accept(self, g0: int, g1: int, path: Path) -> None:
        i = bisect.bisect_left(self._starts, g0)
        self._starts.insert(i, g0)
        self._ends.insert(i, g1)
        self._files[(g0, g1)] = path

    def _gaps(self) -> list[tuple[int, int]]:
        gaps, pos = [], 0
        for s, e in zip(self._starts, self._ends):
            if s > pos:
                gaps.append((pos, s))
            pos = e
        if pos < self.n_total:
            gaps.append((pos, self.n_total))
        return gaps

    def pending(self) -> list[tuple[int, int]]:
        """The [g0, g1) ranges still to compute, in index order. Each lies inside one chunk of
        the current grid [k*chunk_size, (k+1)*chunk_size), so g1 - g0 <= chunk_size; a chunk
        with a hole gives only the uncovered part(s)."""
        self._require_open()
        out, cs = [], self.chunk_size
        for a, b in self._gaps():
            s = a
            while s < b:
                e = min(b, (s // cs + 1) * cs)
                out.append((s, e))
                s = e
        return out

    def completed_count(self) -> int:
        """Number of global indices covered by verified chunk files."""
        return sum(e - s for s, e in zip(self._starts, self._ends))

    def completed_chunks(self) -> int:
        """Chunks of the current grid whose indices are all covered."""
        self._require_open()
        return self.n_chunks - len({g0 // self.chunk_size for g0, _ in self.pending()})

    @property
    def complete(self) -> bool:
        return self.completed_count() == self.n_total

    def chunk_files(self) -> dict[tuple[int, int], Path]:
        """The verified chunk files by range, in index order."""
        return dict(sorted(self._files.items()))

    # ---------------------------------------------------------------------------- chunks

    def _read_chunk(self, path: Path, g0: int, g1: int) -> tuple[dict, dict]:
        """Load and verify one chunk file: (arrays without idx/meta, meta); raises _Corrupt."""
        try:
            if path.stat().st_size == 0:
                raise _Corrupt("zero length")
            with np.load(path, allow_pickle=False) as z:
                names = list(z.files)
                if _META_KEY not in names:
                    raise _Corrupt("no metadata")
                meta = json.loads(bytes(z[_META_KEY]).decode())
                arrays = {n: z[n] for n in names if n != _META_KEY}
        except _Corrupt:
            raise
        except PermissionError as exc:
            raise StoreError(f"cannot read chunk file {path}: {_reason(exc)}", EXIT_IO) from exc
        except Exception as exc:   # BadZipFile, EOFError, ValueError, zlib/CRC errors, ...
            raise _Corrupt(f"unreadable: {type(exc).__name__}: {exc}") from exc
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            fmt = meta.get("format") if isinstance(meta, dict) else meta
            raise _Corrupt(f"unknown format {fmt}")
        if meta.get("sweep_id") != self.sweep_id:
            raise _Corrupt(f"belongs to sweep {meta.get('sweep_id')}, not {self.sweep_id}")
        if meta.get("n_total") != self.n_total:
            raise _Corrupt(f"n_total {meta.get('n_total')} != {self.n_total}")
        if (meta.get("g0"), meta.get("g1")) != (g0, g1):
            raise _Corrupt(f"range {meta.get('g0')}..{meta.get('g1')} does not match its name")
        n = g1 - g0
        idx = arrays.get(_IDX_KEY)
        if idx is None or idx.shape != (n,) or idx.dtype != np.int64:
            raise _Corrupt(f"idx has shape {None if idx is None else idx.shape}, "
                           f"expected ({n},) int64")
        if not np.array_equal(idx, np.arange(g0, g1, dtype=np.int64)):
            raise _Corrupt("idx is not arange(g0, g1)")
        data_names = meta.get("names")
        if not isinstance(data_names, list) or set(data_names) | {_IDX_KEY} != set(arrays):
            raise _Corrupt("array names do not match the metadata")
        for name, a in arrays.items():
            if a.ndim < 1 or a.shape[0] != n:
                raise _Corrupt(f"array {name} has shape {a.shape}, expected leading {n}")
        if chunk_digest(self.sweep_id, g0, g1, arrays) != meta.get("sha256"):
            raise _Corrupt("checksum mismatch")
        del arrays[_IDX_KEY]
        return {k: arrays[k] for k in data_names}, meta

    def _reject(self, path: Path, reason: str, quarantine: bool) -> None:
        self.corrupt.append((path.name, reason))
        if not quarantine:
            log.warning("chunk file %s is not usable (%s); ignored", path, reason)
            return
        dest_dir = self.out_dir / CORRUPT_DIR
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        dest = dest_dir / f"{path.name}.{stamp}"
        i = 0
        while dest.exists():
            i += 1
            dest = dest_dir / f"{path.name}.{stamp}.{i}"
        try:
            dest_dir.mkdir(exist_ok=True)
            os.replace(path, dest)
            where = f"moved to {dest}"
        except OSError:
            try:
                os.unlink(path)
                where = "deleted"
            except OSError as exc:
                raise StoreError(f"cannot remove corrupt chunk file {path}: {_reason(exc)}",
                                 EXIT_IO) from exc
        log.warning("corrupt chunk file %s (%s): %s; its range will be recomputed", path,
                    reason, where)
        self._append_manifest({"event": "corrupt", "file": path.name, "reason": reason,
                               "action": where})

    def _scan(self, quarantine: bool) -> None:
        self._starts, self._ends, self._files = [], [], {}
        if not self.chunks_dir.is_dir():
            return
        cands = []
        with os.scandir(self.chunks_dir) as it:
            for e in it:
                m = _CHUNK_RE.match(e.name)
                if m and e.is_file(follow_symlinks=False):
                    cands.append((int(m.group(1)), int(m.group(2)), Path(e.path)))
        good = []
        for g0, g1, p in sorted(cands):
            if not 0 <= g0 < g1 <= self.n_total:
                self._reject(p, f"range {g0}..{g1} outside 0..{self.n_total}", quarantine)
                continue
            try:
                self._read_chunk(p, g0, g1)
            except _Corrupt as exc:
                self._reject(p, str(exc), quarantine)
                continue
            good.append((g0, g1, p))
        # Overlaps cannot come from this store's own writes; keep the largest ranges first.
        for g0, g1, p in sorted(good, key=lambda t: (t[0] - t[1], t[0])):
            other = self._overlaps(g0, g1)
            if other is not None:
                self._reject(p, f"overlaps verified chunk {other[0]}..{other[1]}", quarantine)
                continue
            self._accept(g0, g1, p)

    def rescan(self) -> None:
        """Re-verify every chunk file in the folder (corrupt ones handled as at open)."""
        self._require_open()
        self._scan(quarantine=self._mode == "write")

    def _write_error(self, g0: int, g1: int, exc: OSError) -> StoreError:
        k = g0 // self.chunk_size
        where = f"chunk {k} (runs {g0}..{g1}) to {self.chunks_dir}"
        if exc.errno in _NO_SPACE:
            return StoreError(f"no space left writing {where}: {_reason(exc)}", EXIT_IO)
        return StoreError(f"cannot write {where}: {_reason(exc)}", EXIT_IO)

    def write_chunk(self, g0: int, arrays: Mapping[str, np.ndarray]) -> tuple[int, int]:
        """Write the results of global indices [g0, g0 + n) atomically; n is the common
        leading length of ``arrays`` (padded rows already dropped). Returns (g0, g1).

        ValueError for a programming error (bad shapes, reserved names, range overlapping
        verified chunks); StoreError exit 3 on an OSError (disk full, unwritable), after the
        temp file is removed: nothing written before is touched.
        """
        self._require_open(write=True)
        g0 = int(g0)
        if not arrays:
            raise ValueError("write_chunk: no arrays")
        payload, n = {}, None
        for name, a in arrays.items():
            if not isinstance(name, str) or not name or name in _RESERVED or "/" in name:
                raise ValueError(f"write_chunk: bad or reserved array name {name!r}")
            a = np.asarray(a)
            if a.dtype.kind in "OVUSMm":
                raise ValueError(f"write_chunk: array {name} has unsupported dtype {a.dtype}")
            if a.ndim < 1:
                raise ValueError(f"write_chunk: array {name} is 0-d")
            if n is None:
                n = a.shape[0]
            elif a.shape[0] != n:
                raise ValueError(f"write_chunk: array {name} has leading length {a.shape[0]}, "
                                 f"others {n}")
            payload[name] = np.require(a, requirements="C")
        g1 = g0 + n
        if n < 1 or g0 < 0 or g1 > self.n_total:
            raise ValueError(f"write_chunk: range {g0}..{g1} not inside 0..{self.n_total}")
        other = self._overlaps(g0, g1)
        if other is not None:
            raise ValueError(f"write_chunk: range {g0}..{g1} overlaps verified chunk "
                             f"{other[0]}..{other[1]}")
        names = list(payload)
        payload[_IDX_KEY] = np.arange(g0, g1, dtype=np.int64)
        digest = chunk_digest(self.sweep_id, g0, g1, payload)
        meta = {"format": FORMAT, "sweep_id": self.sweep_id, "n_total": self.n_total,
                "g0": g0, "g1": g1, "names": names, "sha256": digest}
        payload[_META_KEY] = np.frombuffer(_dumps(meta).encode(), dtype=np.uint8)
        final = self.chunks_dir / _chunk_name(g0, g1)
        try:
            _atomic_write_bytes(final, lambda fh: _write_npz(fh, payload))
        except OSError as exc:
            raise self._write_error(g0, g1, exc) from exc
        self._accept(g0, g1, final)
        self.chunks_written += 1
        self._append_manifest({"event": "chunk", "g0": g0, "g1": g1, "sha256": digest,
                               "chunk_size": self.chunk_size})
        return g0, g1

    # ---------------------------------------------------------------------------- loading

    def _load_flat(self) -> tuple[dict, np.ndarray]:
        covered = np.zeros(self.n_total, dtype=bool)
        out: dict[str, np.ndarray] = {}
        schema = None
        for (g0, g1), path in sorted(self._files.items()):
            try:
                arrays, _ = self._read_chunk(path, g0, g1)
            except _Corrupt as exc:
                raise StoreError(f"chunk file {path} changed since it was verified ({exc}); "
                                 f"rerun the sweep to recompute it", EXIT_IO) from exc
            except FileNotFoundError as exc:
                raise StoreError(f"chunk file {path} disappeared; rerun the sweep to recompute "
                                 f"it", EXIT_IO) from exc
            sch = [(k, a.dtype.str, a.shape[1:]) for k, a in arrays.items()]
            if schema is None:
                schema = sch
                for k, a in arrays.items():
                    out[k] = np.empty((self.n_total,) + a.shape[1:], dtype=a.dtype)
                    _fill_missing(out[k])
            elif sch != schema:
                raise StoreError(f"chunk files disagree on their arrays: {path.name} has {sch}, "
                                 f"others {schema}", EXIT_INPUT)
            for k, a in arrays.items():
                out[k][g0:g1] = a
            covered[g0:g1] = True
        return out, covered

    def _incomplete(self, what: str) -> IncompleteSweepError:
        done, cdone = self.completed_count(), self.completed_chunks()
        return IncompleteSweepError(
            f"{what}: sweep {self.sweep_id} in {self.out_dir} is incomplete: {cdone}/"
            f"{self.n_chunks} chunks ({done}/{self.n_total} runs); resume the sweep first",
            done, self.n_total, cdone, self.n_chunks)

    def load_all(self) -> dict[str, np.ndarray]:
        """Every array, length n_total, placed by global index (independent of the order in
        which chunks were written). IncompleteSweepError if any index is missing."""
        self._require_open()
        if not self.complete:
            raise self._incomplete("load_all")
        return self._load_flat()[0]

    def load_partial(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """(arrays, covered) for a possibly incomplete sweep. Rows not covered hold
        placeholders only (NaN for floats, the dtype minimum for signed ints, the maximum for
        unsigned, False for bool): always use ``covered``."""
        self._require_open()
        return self._load_flat()
