"""The multi-host protocol of a sweep: how the ``jax.distributed`` processes of one job agree on
the work and tell each other when they stop.

Every process runs the same command on the same (shared) output folder. Process 0 owns the
folder (lock, config, provenance, results.nc); process k computes the chunks whose index is
k mod N and writes them atomically into the folder. The processes talk only through
``jax.distributed``'s key-value store (on the coordinator, process 0), under one namespace per
job (a job runs one sweep):

``grid``        process 0, once its store is open: ``{"sweep_id", "chunk_size", "n_chunks"}``,
                or ``{"error", "code"}`` if it stopped before that. Workers wait for it and
                refuse another sweep or another chunk grid (chunks would be skipped or done
                twice).
``failed/<k>``  process k stopped early: ``"<exit code>|<reason>"``. Process 0 stops waiting
                for a worker that failed; workers stop after their chunk in flight when
                process 0 failed.
``done/<k>``    worker k wrote its whole share (the number of chunk files). When every worker
                is done and chunk files are still missing from process 0's view of the folder,
                the folder is not shared (or not yet visible): after a grace period process 0
                stops with that diagnosis instead of waiting forever.

A process that dies without a word is caught by ``jax.distributed``'s heartbeat (the
coordinator aborts the job after its heartbeat timeout, 100 s by default).
"""
from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path

log = logging.getLogger("jaxsync.sweep")

#: key-value namespace of a sweep inside one jax.distributed job. Not the sweep fingerprint:
#: a process started with another sweep file must still find process 0's keys (and be told).
KV = "jaxsync/sweep"
#: how long a worker waits for process 0 to open the folder (verifying a large sweep's chunk
#: files on resume reads every one of them).
ATTACH_WAIT_S = 600.0
#: how long process 0 waits for the chunk files of workers that say they are done before it
#: concludes that the folder is not shared (NFS-like attribute caching takes seconds).
SHARED_GRACE_S = 60.0


def kv_client():
    """jax.distributed's key-value client, or None (one process, or a jax without it). jax
    exposes it only under ``jax._src``; its own compiler uses it the same way to share
    executables and profiles between processes."""
    try:
        from jax._src import distributed
        return distributed.global_state.client
    except (ImportError, AttributeError):
        return None


def _one_line(text: str, limit: int = 500) -> str:
    return " ".join(str(text).split())[:limit]


def _dir_get(client, prefix: str) -> dict:
    """{k: value} of the keys ``KV/prefix/<k>``; {} when there are none yet. The runtime's
    own error (the coordinator going away) is left to its heartbeat handling, which aborts
    the process: a poll that fails is treated as 'nothing yet'."""
    try:
        items = client.key_value_dir_get(f"{KV}/{prefix}/")
    except Exception:  # noqa: BLE001 - the runtime's own error type
        return {}
    return {key.rstrip("/").rsplit("/", 1)[-1]: val for key, val in items}


def _set(client, key: str, value: str) -> None:
    """Best effort: the process is usually stopping when it reports."""
    try:
        client.key_value_set(f"{KV}/{key}", value)
    except Exception as exc:  # noqa: BLE001 - the runtime's own error type
        log.warning("could not tell the other processes (%s): %s", key, _one_line(exc, 200))


def report_stop(code: int, message: str, announced: bool) -> None:
    """This process stops early (error or signal) with exit ``code``. Process 0 that has not
    announced its grid yet answers the workers' wait with the error; any process leaves
    ``failed/<k>`` for the others. Nothing to do on one process."""
    import jax
    if jax.process_count() <= 1:
        return
    client = kv_client()
    if client is None:
        return
    k = jax.process_index()
    if k == 0 and not announced:
        _set(client, "grid", json.dumps({"error": _one_line(message), "code": int(code)}))
    _set(client, f"failed/{k}", f"{int(code)}|{_one_line(message)}")


def report_done(n_chunks_written: int) -> None:
    """A worker wrote its whole share."""
    import jax
    client = kv_client()
    if client is not None and jax.process_count() > 1:
        _set(client, f"done/{jax.process_index()}", str(int(n_chunks_written)))


def announce(sweep_id: str, chunk_size: int, n_chunks: int) -> None:
    """Process 0, its store open (lock held, config and provenance written, corrupt chunks
    quarantined): the workers may attach, with this sweep and chunk grid."""
    client = kv_client()
    if client is not None:
        _set(client, "grid", json.dumps({"sweep_id": sweep_id, "chunk_size": int(chunk_size),
                                         "n_chunks": int(n_chunks)}))


def attach_worker(store, out_dir: Path, sweep_id: str, chunk_size: int,
                  wait_s: float = ATTACH_WAIT_S) -> None:
    """A process other than 0: wait until process 0 has opened the folder, check that both run
    the same sweep on the same chunk grid, attach to the store (read its config, write only
    chunks). Raises StoreError (exit 2, or process 0's exit code when it stopped first)."""
    from ..codes import EXIT_INPUT
    from .store import StoreError
    client = kv_client()
    if client is not None:
        try:
            grid = json.loads(client.blocking_key_value_get(f"{KV}/grid", int(wait_s * 1000)))
        except Exception as exc:  # noqa: BLE001 - deadline exceeded (the runtime's own type)
            raise StoreError(f"process 0 did not open {out_dir} within {wait_s:g} s "
                             f"({_one_line(exc, 200)})", EXIT_INPUT)
    else:   # no key-value client: process 0's files are the signal
        grid = _grid_from_files(store, wait_s)
    if "error" in grid:
        raise StoreError(f"process 0 stopped: {grid['error']}", int(grid.get("code", EXIT_INPUT)))
    if grid.get("sweep_id") != sweep_id:
        raise StoreError(f"process 0 runs sweep {grid.get('sweep_id')}, this process sweep "
                         f"{sweep_id} (another sweep file or override): start every process "
                         f"with the same command", EXIT_INPUT)
    if grid.get("chunk_size") != chunk_size:
        raise StoreError(f"process 0 runs chunks of {grid.get('chunk_size')}, this process "
                         f"{chunk_size}: start every process with the same command "
                         f"(--chunk-size included)", EXIT_INPUT)
    store.open_worker()


def _grid_from_files(store, wait_s: float) -> dict:
    from ..codes import EXIT_INPUT
    from .store import StoreError
    deadline = time.monotonic() + wait_s
    cfg_p, prov_p = store.config_path, store.provenance_path
    while not (cfg_p.exists() and prov_p.exists()):
        if time.monotonic() >= deadline:
            raise StoreError(f"{store.out_dir}: process 0 wrote no sweep within {wait_s:g} s (is "
                             f"the output folder shared by every process?)", EXIT_INPUT)
        time.sleep(0.1)
    prov = json.loads(prov_p.read_text())
    return {"sweep_id": prov.get("sweep_id"), "chunk_size": prov.get("chunk_size")}


def peer_stopped() -> tuple[int, int, str] | None:
    """(process, exit code, reason) of the lowest-numbered other process that stopped early,
    or None. Every process checks this between chunks, so that one process's stop stops the
    job after the chunks in flight."""
    import jax
    client = kv_client()
    if client is None or jax.process_count() <= 1:
        return None
    me = jax.process_index()
    failed = {int(k): v for k, v in _dir_get(client, "failed").items()
              if k.isdigit() and int(k) != me}
    if not failed:
        return None
    k = min(failed)
    code_s, _, msg = failed[k].partition("|")       # written by report_stop: "<code>|<reason>"
    return k, int(code_s) if code_s.lstrip("-").isdigit() else 1, msg


def stopped_error(peer: tuple[int, int, str]):
    """The StoreError that a process raises for a peer that failed (not interrupted)."""
    from .store import StoreError
    k, code, msg = peer
    return StoreError(f"process {k} stopped: {msg} (the chunks written so far are kept; rerun "
                      f"the same commands to resume)", code)


def wait_for_workers(store, stop, n_proc: int, stream, poll_s: float = 0.5,
                     report_s: float = 30.0, grace_s: float = SHARED_GRACE_S,
                     sleep=time.sleep) -> int:
    """Process 0, its own share done: wait until every chunk file of the workers is in the
    folder and verified (written atomically, so a file that is there is whole); then return 0
    so that results.nc is assembled once. A worker that was interrupted returns its exit code
    (130/143; the caller prints the resume command); a worker that failed raises its
    StoreError; workers that are all done while chunks stay missing for ``grace_s`` raise
    StoreError (exit 3: the folder is not shared). SIGINT/SIGTERM here stop like anywhere."""
    from ..codes import EXIT_INTERRUPTED, EXIT_IO
    from .store import StoreError
    client = kv_client()
    t_report = time.monotonic()
    t_all_done = None
    seen = None
    while not stop.requested:
        # Re-verify (checksums of every chunk file) only when the listing changed: a poll is
        # then one directory read, not a read of the whole sweep every poll_s.
        d = store.chunks_dir
        names = frozenset(os.listdir(d)) if d.is_dir() else frozenset()
        if names != seen:
            seen = names
            store.rescan()
            if store.complete:
                return 0
        peer = peer_stopped()
        if peer is not None:
            if peer[1] in EXIT_INTERRUPTED:
                print(f"jaxsync sweep: process {peer[0]} was interrupted", file=stream,
                      flush=True)
                return peer[1]
            raise stopped_error(peer)
        done = _dir_get(client, "done") if client is not None else {}
        if len(done) >= n_proc - 1:
            t_all_done = t_all_done or time.monotonic()
            if time.monotonic() - t_all_done >= grace_s:
                store.rescan()
                if store.complete:
                    return 0
                missing = store.pending()
                raise StoreError(
                    f"every process finished its chunks, but {len(missing)} chunk file(s) "
                    f"(runs {missing[0][0]}..{missing[0][1] - 1} first) are not in "
                    f"{store.chunks_dir} after {grace_s:g} s: is the output folder one shared "
                    f"folder on every host? (the chunks that are there are kept)", EXIT_IO)
        if time.monotonic() - t_report >= report_s:
            t_report = time.monotonic()
            print(f"jaxsync sweep: waiting for the other {n_proc - 1} process(es): "
                  f"{store.completed_count()}/{store.n_total} runs in the folder",
                  file=stream, flush=True)
        sleep(poll_s)
    return 0
