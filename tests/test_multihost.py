"""jaxsync.sweep.multihost: the key-value protocol of a multi-host sweep, in-process.

A fake key-value client (conftest.FakeKeyValueClient: the three calls the protocol uses, with
jax.distributed's semantics) and a toy store stand in for jax.distributed and the engine; the
subprocess tests of test_sweep_engine.py run the real thing with two processes.
"""
import io
import json

import jax
import numpy as np
import pytest

from jaxsync.codes import EXIT_INPUT, EXIT_IO
from jaxsync.sweep import multihost as mh
from jaxsync.sweep.store import StoreError, SweepStore

SID = "toy-sweep-0001"
N, C = 12, 4                   # 3 chunks
CFG = {"name": "toy"}


class Stop:
    requested = False


def as_process(monkeypatch, k, n=2):
    monkeypatch.setattr(jax, "process_count", lambda: n)
    monkeypatch.setattr(jax, "process_index", lambda: k)


@pytest.fixture
def client(fake_kv, monkeypatch):
    """The fake store (conftest); this test process is process 0 of 2 unless a test says
    otherwise."""
    as_process(monkeypatch, 0)
    return fake_kv


def toy_rows(g0, g1):
    g = np.arange(g0, g1)
    return {"status": (g % 3).astype(np.uint8), "x": g.astype(np.float64)}


def open_store(out, chunks=()):
    s = SweepStore(out, SID, -(-N // C), C, N)
    s.open("name: toy\n", CFG, {"seed": 0})
    for k in chunks:
        s.write_chunk(k * C, toy_rows(k * C, min(N, (k + 1) * C)))
    return s


# ------------------------------------------------------------------------- the handshake

def test_attach_checks_sweep_and_grid_then_opens(tmp_path, client):
    open_store(tmp_path / "o").close()
    mh.announce(SID, C, 3)
    assert json.loads(client.kv[f"{mh.KV}/grid"]) == {"sweep_id": SID, "chunk_size": C,
                                                       "n_chunks": 3}
    w = SweepStore(tmp_path / "o", SID, 3, C, N)
    mh.attach_worker(w, tmp_path / "o", SID, C, wait_s=0.01)
    w.write_chunk(4, toy_rows(4, 8))                          # attached for writing
    assert w.chunks_written == 1
    w.close()


@pytest.mark.parametrize("grid, exit_code, message", [
    ({"sweep_id": "other-sweep", "chunk_size": C}, EXIT_INPUT,
     r"process 0 runs sweep other-sweep, this process sweep toy-sweep-0001 \(another sweep "
     r"file or override\)"),
    ({"sweep_id": SID, "chunk_size": 7}, EXIT_INPUT,
     r"process 0 runs chunks of 7, this process 4: .*--chunk-size included"),
    # process 0 stopped before it opened the folder: its reason and exit code, not a timeout
    ({"error": "output folder o is locked by pid 1", "code": 75}, 75,
     r"^process 0 stopped: output folder o is locked by pid 1$"),
])
def test_attach_refuses(tmp_path, client, grid, exit_code, message):
    client.kv[f"{mh.KV}/grid"] = json.dumps(grid)
    with pytest.raises(StoreError, match=message) as e:
        mh.attach_worker(SweepStore(tmp_path / "o", SID, 3, C, N), tmp_path / "o", SID, C,
                         wait_s=0.01)
    assert e.value.exit_code == exit_code
    assert not (tmp_path / "o").exists()                      # nothing written


def test_attach_times_out_with_one_line(tmp_path, client):
    with pytest.raises(StoreError, match=r"process 0 did not open .* within 0.01 s") as e:
        mh.attach_worker(SweepStore(tmp_path / "o", SID, 3, C, N), tmp_path / "o", SID, C,
                         wait_s=0.01)
    assert e.value.exit_code == EXIT_INPUT and "\n" not in str(e.value)


def test_report_stop_before_and_after_announce(monkeypatch, client):
    as_process(monkeypatch, 0)
    mh.report_stop(75, "locked\nby pid 1", announced=False)   # answers the workers' wait
    assert json.loads(client.kv[f"{mh.KV}/grid"]) == {"error": "locked by pid 1", "code": 75}
    assert client.kv[f"{mh.KV}/failed/0"] == "75|locked by pid 1"
    assert mh.peer_stopped() is None                          # its own report is not a peer's
    as_process(monkeypatch, 1)
    assert mh.peer_stopped() == (0, 75, "locked by pid 1")    # what a worker sees
    client.kv.clear()
    as_process(monkeypatch, 0)
    mh.report_stop(130, "interrupted", announced=True)        # the grid stays as announced
    assert f"{mh.KV}/grid" not in client.kv
    as_process(monkeypatch, 1)
    assert mh.peer_stopped() == (0, 130, "interrupted")
    mh.report_stop(2, "bad", announced=False)                 # a worker never writes the grid
    assert f"{mh.KV}/grid" not in client.kv and client.kv[f"{mh.KV}/failed/1"] == "2|bad"
    as_process(monkeypatch, 2, n=3)                           # the lowest-numbered peer first
    assert mh.peer_stopped() == (0, 130, "interrupted")


def test_one_process_reports_nothing(monkeypatch, client):
    as_process(monkeypatch, 0, n=1)
    mh.report_stop(2, "x", announced=False)
    mh.report_done(3)
    assert client.kv == {} and mh.peer_stopped() is None


# ------------------------------------------------------------ process 0 waits for workers

def test_wait_returns_when_the_workers_chunks_arrive(tmp_path, client):
    s = open_store(tmp_path / "o", chunks=(0, 2))
    w = SweepStore(tmp_path / "o", SID, 3, C, N).open_worker()
    w.write_chunk(4, toy_rows(4, 8))                          # the worker's chunk 1
    assert mh.wait_for_workers(s, Stop(), 2, io.StringIO(), poll_s=0.0, grace_s=0.0) == 0
    assert s.complete
    s.close()


@pytest.mark.parametrize("code, exit_code", [(130, 130), (143, 143)])
def test_wait_stops_when_a_worker_was_interrupted(tmp_path, client, code, exit_code):
    s = open_store(tmp_path / "o", chunks=(0, 2))
    client.kv[f"{mh.KV}/failed/1"] = f"{code}|interrupted"
    out = io.StringIO()
    assert mh.wait_for_workers(s, Stop(), 2, out, poll_s=0.0) == exit_code
    assert "process 1 was interrupted" in out.getvalue()
    s.close()


def test_wait_raises_a_workers_error(tmp_path, client):
    s = open_store(tmp_path / "o", chunks=(0, 2))
    client.kv[f"{mh.KV}/failed/0"] = "2|process 0's own report is not a worker's"
    client.kv[f"{mh.KV}/failed/1"] = "3|disk full"
    with pytest.raises(StoreError, match=r"^process 1 stopped: disk full \(the chunks written "
                                         r"so far are kept") as e:
        mh.wait_for_workers(s, Stop(), 2, io.StringIO(), poll_s=0.0)
    assert e.value.exit_code == 3
    s.close()


def test_wait_diagnoses_a_folder_that_is_not_shared(tmp_path, client):
    """Every worker is done, but its chunk files never appear in process 0's folder: exit 3
    after the grace period, naming the first missing runs, instead of waiting forever."""
    s = open_store(tmp_path / "o", chunks=(0, 2))
    client.kv[f"{mh.KV}/done/1"] = "1"
    with pytest.raises(StoreError, match=r"every process finished its chunks, but 1 chunk "
                       r"file\(s\) \(runs 4..7 first\) are not in .* after 0 s: is the output "
                       r"folder one shared folder on every host\?") as e:
        mh.wait_for_workers(s, Stop(), 2, io.StringIO(), poll_s=0.0, grace_s=0.0)
    assert e.value.exit_code == EXIT_IO
    assert s.completed_count() == 8                           # process 0's chunks are kept
    s.close()


def test_wait_gives_done_workers_files_the_grace_period(tmp_path, client):
    """A worker's 'done' can be seen before its last file (attribute caching of a shared
    file system): within the grace period process 0 keeps looking."""
    s = open_store(tmp_path / "o", chunks=(0, 2))
    client.kv[f"{mh.KV}/done/1"] = "1"
    polls = []

    def late_file(_):
        polls.append(1)
        if len(polls) == 3:                                   # the file shows up late
            SweepStore(tmp_path / "o", SID, 3, C, N).open_worker().write_chunk(4, toy_rows(4, 8))

    assert mh.wait_for_workers(s, Stop(), 2, io.StringIO(), poll_s=0.0, grace_s=30.0,
                               sleep=late_file) == 0
    assert s.complete and len(polls) == 3
    s.close()


def test_wait_stops_on_a_signal(tmp_path, client):
    s = open_store(tmp_path / "o", chunks=(0,))
    stop = Stop()
    stop.requested = True
    assert mh.wait_for_workers(s, stop, 2, io.StringIO(), poll_s=0.0) == 0   # caller: 130/143
    s.close()


def test_attach_without_a_key_value_client_reads_process_0s_files(tmp_path, monkeypatch):
    """No key-value client (a jax without it): process 0's provenance is the announcement."""
    monkeypatch.setattr(mh, "kv_client", lambda: None)
    with pytest.raises(StoreError, match=r"process 0 wrote no sweep within 0.01 s \(is the "
                                         r"output folder shared by every process\?\)"):
        mh.attach_worker(SweepStore(tmp_path / "o", SID, 3, C, N), tmp_path / "o", SID, C,
                         wait_s=0.01)
    s = SweepStore(tmp_path / "o", SID, 3, C, N)
    s.open("name: toy\n", CFG, {"sweep_id": SID, "chunk_size": C})
    s.close()
    with pytest.raises(StoreError, match=r"process 0 runs chunks of 4, this process 6"):
        mh.attach_worker(SweepStore(tmp_path / "o", SID, 2, 6, N), tmp_path / "o", SID, 6,
                         wait_s=0.01)
    w = SweepStore(tmp_path / "o", SID, 3, C, N)
    mh.attach_worker(w, tmp_path / "o", SID, C, wait_s=0.01)
    w.close()
