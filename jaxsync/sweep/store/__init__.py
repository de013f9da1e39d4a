"""Persistence layer of the sweep engine: atomic chunk files, manifest, lock, resume, assembly.

Modules: ``chunks`` (SweepStore: chunk I/O, manifest, resume, coverage), ``lock`` (flock),
``netcdf`` (results.nc encoding and reading), ``signals`` (GracefulInterrupt), ``_base``
(constants, errors, atomic writes, config diffs).

Pure Python + numpy (xarray is imported lazily, only to assemble ``results.nc``); nothing here
knows what is computed. The contract (storage, lock, signals, exit codes) is docs/reliability.md.

On-disk layout of an output folder ``out/``::

    out/.jaxsync.lock          fcntl.flock target; content JSON {pid, host, start, sweep_id}
    out/resolved_config.yaml   the canonical resolved config (written before any chunk)
    out/config.json            {"format", "sweep_id", "n_total", "config": <config dict>}
    out/provenance.json        provenance of the current run; earlier runs of the same sweep
                               (resumes) under "previous_runs" (oldest first)
    out/manifest.jsonl         append-only, fsynced JSON-per-line log for people (not the truth):
                               events open / chunk / corrupt / close; a torn last line is ignored
    out/chunks/chunk_<g0>_<g1>.npz   one file per computed global-index range [g0, g1)
                               (g0, g1 zero-padded to 9 digits), holding the caller's arrays
                               (leading length g1 - g0), ``idx`` = arange(g0, g1) (int64) and
                               ``__meta__`` (uint8 JSON: format, sweep_id, n_total, g0, g1,
                               names, sha256). Member timestamps are fixed, so a chunk's bytes
                               depend only on its contents.
    out/.corrupt/              chunk files that failed verification, moved aside
    out/.trash-<timestamp>/    an older sweep moved aside by ``open(..., overwrite=True)``
    out/results.nc             written by ``assemble_netcdf`` (any path may be used)

Truth is the set of *verified* chunk files: a file counts only if it loads, its sha256 (over
sweep_id, g0, g1 and every array's name, dtype, shape and bytes) matches, its sweep_id,
n_total, idx and leading lengths are right. Completion is index coverage, not chunk ids, so a
resume with another chunk size reuses every verified range and gives bitwise-identical results
(docs/reliability.md). Writes go to a temp file in the same folder, then flush, fsync,
``os.replace``, fsync of the folder.

API::

    StoreError(message, exit_code=3)            .exit_code: 2 input/mismatch, 3 I/O, 75 locked
    IncompleteSweepError(StoreError)            exit 2; .runs_done .n_total .chunks_done .n_chunks
    SweepStore(out_dir, sweep_id, n_chunks, chunk_size, n_total)
        .open(resolved_config_yaml, config_dict, provenance, overwrite=False) -> self
        .open_readonly() -> self                no lock, writes nothing (aggregation/inspection)
        .pending() -> list[(g0, g1)]            uncovered ranges, each inside one chunk of the
                                                current grid (so g1 - g0 <= chunk_size)
        .write_chunk(g0, arrays) -> (g0, g1)
        .completed_count() -> int               runs (global indices) covered
        .completed_chunks() -> int              chunks of the current grid fully covered
        .load_all() -> dict[str, ndarray]       length n_total; IncompleteSweepError if partial
        .load_partial() -> (dict, covered_mask)
        .assemble_netcdf(path, dims, shape, coords, per_gain, attrs, partial=False, var_attrs=None)
        .update_provenance(extra)               merge keys into provenance.json (final counts)
        .rescan()                               re-verify the chunk folder
        .close()                                also a context manager
    GracefulInterrupt()                         SIGINT/SIGTERM -> .requested, .signum, .exit_code
    open_results(path) -> xarray.Dataset        read results.nc, original dtypes restored
    config_diff(old, new) -> list[str]          key-level diff ("changed: a.b: x -> y")
    read_manifest(path) -> list[dict]           torn last line ignored
    chunk_digest(sweep_id, g0, g1, arrays) -> str

Not thread-safe; one SweepStore per process and folder. The lock is ``flock``, which the kernel
releases on kill -9; it is not reliable on NFS.
"""
_LAZY = {
    "SweepStore": "chunks", "_write_npz": "chunks", "chunk_digest": "chunks",
    "read_manifest": "chunks", "open_results": "netcdf", "GracefulInterrupt": "signals",
    "InterruptedBySignal": "signals", "TerminatedBySignal": "signals",
    **{n: "_base" for n in ("CHUNK_DIR", "CONFIG_NAME", "CORRUPT_DIR", "EXIT_INPUT", "EXIT_IO",
                            "EXIT_LOCKED", "FORMAT", "LOCK_NAME", "MANIFEST_NAME",
                            "PROVENANCE_NAME", "TMP_PATTERN", "YAML_NAME", "IncompleteSweepError",
                            "StoreError", "_atomic_write_bytes", "_dumps", "config_diff")},
}
_SUBMODULES = ("_base", "chunks", "lock", "netcdf", "signals")

__all__ = ["CHUNK_DIR", "CONFIG_NAME", "CORRUPT_DIR", "EXIT_INPUT", "EXIT_IO", "EXIT_LOCKED",
           "FORMAT", "LOCK_NAME", "MANIFEST_NAME", "PROVENANCE_NAME", "TMP_PATTERN", "YAML_NAME",
           "GracefulInterrupt", "IncompleteSweepError", "StoreError", "SweepStore",
           "_atomic_write_bytes", "_dumps", "_write_npz", "chunk_digest", "config_diff",
           "open_results", "read_manifest", "InterruptedBySignal", "TerminatedBySignal"]


def __getattr__(name):
    """numpy-free import of the package (``signals`` is imported by the CLI before anything
    else): every name loads its module on first use."""
    import importlib
    if name in _SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{mod}"), name)
