"""jaxsync.sweep.store: atomic chunks, resume, kill -9, corruption, lock, disk full, assembly.

The store contract of docs/reliability.md. A toy "compute" (numpy, arrays = f(global index))
stands in for the engine; the kill tests run it in a subprocess that imports the store from
this checkout (no jax import).
"""
import errno
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jaxsync.sweep import store as st
from jaxsync.sweep.store import (GracefulInterrupt, IncompleteSweepError, StoreError, SweepStore,
                                 config_diff, open_results, read_manifest)

TOY_SRC = r'''
import numpy as np

def toy(g):
    """Deterministic per-index results of several dtypes and a trailing dim."""
    g = np.asarray(g, dtype=np.int64)
    x = g.astype(np.float64)
    return {
        "status": (g % 7).astype(np.uint8),
        "peak": np.sin(0.37 * x) * np.exp(-x / 1000.0) + 1e-300 * x,
        "vec": np.stack([np.cos(x * (k + 1) / 7.0) for k in range(3)], axis=1),
        "t_fail": np.where(g % 5 == 0, np.nan, x / 3.0).astype(np.float32),
        "flag": (g % 3 == 0),
        "count": (g * 2654435761 % 1000).astype(np.int32),
    }
'''
exec(TOY_SRC)  # defines toy() here exactly as in the subprocess runner

SID = "sha256:toy-sweep-0001"
YAML = "name: toy\ngains:\n  mu1: {geomspace: [10, 1.0e+4, 64]}\n"
CFG = {"name": "toy", "gains": {"mu1": {"geomspace": [10, 1e4, 64]}, "mu2": 100.0}}
PROV = {"argv": ["jaxsync", "sweep", "toy.yaml"], "seed": 0, "versions": {"numpy": np.__version__}}
STORE_PY = str(Path(st.__file__).resolve())   # the store package's __init__.py


def make(out, cs, n=64, sweep_id=SID):
    return SweepStore(out, sweep_id, -(-n // cs), cs, n)


def run(out, cs, n=64, sweep_id=SID, stop_after=None, shuffle_seed=None, cfg=CFG,
        overwrite=False):
    """The in-process toy runner; returns the number of chunks written."""
    with make(out, cs, n, sweep_id) as s:
        s.open(YAML, cfg, PROV, overwrite=overwrite)
        todo = s.pending()
        if shuffle_seed is not None:
            random.Random(shuffle_seed).shuffle(todo)
        for k, (g0, g1) in enumerate(todo):
            if stop_after is not None and k >= stop_after:
                break
            s.write_chunk(g0, toy(np.arange(g0, g1)))
        return s.chunks_written


def load(out, cs=64, n=64, sweep_id=SID):
    with make(out, cs, n, sweep_id).open_readonly() as s:
        return s.load_all()


def assert_bitwise(a, b):
    assert list(a) == list(b)
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        assert a[k].tobytes() == b[k].tobytes(), k


def expected(n=64):
    return toy(np.arange(n))


def chunk_events(out):
    return [(r["g0"], r["g1"]) for r in read_manifest(Path(out) / "manifest.jsonl")
            if r.get("event") == "chunk"]


def tmp_files(out):
    return [p for p in Path(out).rglob("*") if p.is_file() and ".tmp" in p.name]


def covered_exactly_once(out, n):
    idx = []
    for p in sorted((Path(out) / "chunks").glob("chunk_*.npz")):
        with np.load(p) as z:
            idx.append(z["idx"])
    idx = np.sort(np.concatenate(idx))
    return np.array_equal(idx, np.arange(n))


# ------------------------------------------------------------------------ subprocess runner

RUNNER = TOY_SRC + r'''
import importlib, json, os, resource, sys, time
from pathlib import Path
sys.path.insert(0, str(Path(sys.argv[1]).parents[3]))   # the checkout that holds the store
st = importlib.import_module("jaxsync.sweep.store")
assert "jax" not in sys.modules

out, cs, n, sid, delay, mode = sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5], \
    float(sys.argv[6]), sys.argv[7]
if delay:
    _fsync = os.fsync      # widen the write window so that kills land inside writes
    def _slow_fsync(fd):
        time.sleep(delay / 4)
        return _fsync(fd)
    os.fsync = _slow_fsync
store = st.SweepStore(out, sid, -(-n // cs), cs, n)
try:
    with st.GracefulInterrupt() as gi:
        store.open("name: toy\n", {"toy": {"n": n}}, {"argv": sys.argv, "pid": os.getpid()})
        print("READY", flush=True)
        if mode == "hold":
            time.sleep(600)
        for k, (g0, g1) in enumerate(store.pending()):
            if gi.requested:
                break
            if mode.startswith("rlimit") and k == 2:
                soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
                resource.setrlimit(resource.RLIMIT_FSIZE, (int(mode.split(":")[1]), hard))
            arrays = toy(np.arange(g0, g1))
            time.sleep(delay)
            store.write_chunk(g0, arrays)
        print(json.dumps({"written": store.chunks_written, "done": store.completed_count()}),
              flush=True)
        store.close()
        if gi.requested:
            print(f"interrupted; resume with the same command", file=sys.stderr, flush=True)
            sys.exit(gi.exit_code)
except st.StoreError as e:
    print(f"ERROR {e}", file=sys.stderr, flush=True)
    store.close()
    sys.exit(e.exit_code)
'''


def start_runner(out, cs, n, delay=0.0, mode="run", sweep_id=SID):
    return subprocess.Popen([sys.executable, "-c", RUNNER, STORE_PY, str(out), str(cs), str(n),
                             sweep_id, str(delay), mode],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


# ---------------------------------------------------------------- write / resume (C7, E1, E4, E6)

def test_complete_run_equals_direct_computation(tmp_path):
    out = tmp_path / "out"
    assert run(out, 7) == 10
    assert_bitwise(load(out), expected())
    names = sorted(p.name for p in (out / "chunks").iterdir())
    assert names[0] == "chunk_000000000_000000007.npz" and names[-1].endswith("63_000000064.npz")
    assert covered_exactly_once(out, 64)


@pytest.mark.parametrize("cs", [1, 7, 64])
def test_chunk_size_does_not_change_results(tmp_path, cs):
    out = tmp_path / f"cs{cs}"
    run(out, cs)
    assert_bitwise(load(out, cs), expected())


def test_completion_order_does_not_matter(tmp_path):
    run(tmp_path / "a", 7, shuffle_seed=3)
    run(tmp_path / "b", 7)
    assert_bitwise(load(tmp_path / "a"), load(tmp_path / "b"))
    # chunk files have deterministic bytes (fixed zip timestamps)
    fa = sorted((tmp_path / "a" / "chunks").glob("chunk_*.npz"))
    fb = sorted((tmp_path / "b" / "chunks").glob("chunk_*.npz"))
    assert [p.read_bytes() for p in fa] == [p.read_bytes() for p in fb]


def test_resume_with_other_chunk_size(tmp_path):
    out = tmp_path / "out"
    assert run(out, 7, stop_after=3) == 3                      # covers 0..21
    with make(out, 64) as s:
        s.open(YAML, CFG, PROV)
        assert s.completed_count() == 21 and s.completed_chunks() == 0
        assert s.pending() == [(21, 64)]                        # only the hole, inside one chunk
    with make(out, 5) as s:
        s.open(YAML, CFG, PROV)
        assert s.pending()[:2] == [(21, 25), (25, 30)]
        assert s.completed_chunks() == 4                       # 0..20 fully covered
        for g0, g1 in s.pending()[:4]:
            s.write_chunk(g0, toy(np.arange(g0, g1)))
    assert run(out, 16) == 2                                   # 40..48 and 48..64
    assert_bitwise(load(out), expected())
    assert covered_exactly_once(out, 64)
    ev = chunk_events(out)
    assert len(ev) == len(set(ev))


def test_load_all_refuses_incomplete_and_overlap_is_a_bug(tmp_path):
    out = tmp_path / "out"
    run(out, 8, stop_after=2)
    with make(out, 8) as s:
        s.open(YAML, CFG, PROV)
        with pytest.raises(IncompleteSweepError) as ei:
            s.load_all()
        assert ei.value.exit_code == 2 and "2/8 chunks (16/64 runs)" in str(ei.value)
        with pytest.raises(ValueError, match="overlaps"):
            s.write_chunk(4, toy(np.arange(4, 10)))
        with pytest.raises(ValueError, match="reserved"):
            s.write_chunk(16, {"idx": np.arange(16, 24)})
        arrays, covered = s.load_partial()
        assert covered.sum() == 16 and not covered[16:].any()
        assert np.isnan(arrays["peak"][16:]).all()
        assert (arrays["status"][16:] == 255).all()             # placeholders, not zeros


def test_provenance_and_config_written_before_first_chunk(tmp_path):
    out = tmp_path / "out"
    with make(out, 8) as s:
        s.open(YAML, CFG, PROV)
        assert (out / "resolved_config.yaml").read_text() == YAML
        stored = json.loads((out / "config.json").read_text())
        assert stored["sweep_id"] == SID and stored["config"] == json.loads(json.dumps(CFG))
        assert json.loads((out / "provenance.json").read_text())["argv"] == PROV["argv"]
        assert not list((out / "chunks").iterdir())
        s.write_chunk(0, toy(np.arange(8)))
    with make(out, 8) as s:                                    # resume keeps the history
        s.open(YAML, CFG, {**PROV, "seed": 1})
        s.update_provenance({"status_counts": {"OK": 64}})
        prov = json.loads((out / "provenance.json").read_text())
        assert prov["seed"] == 1 and prov["status_counts"] == {"OK": 64}
        assert [p["seed"] for p in prov["previous_runs"]] == [0]
        assert s.previous_provenance[0]["argv"] == PROV["argv"]


# ------------------------------------------------------------------------ kill -9 (C3, E4)

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kill9_three_times_then_resume(tmp_path, seed):
    rng = random.Random(seed)
    out, n, cs, delay = tmp_path / "out", 400, 8, 0.02
    killed_mid = 0
    for _ in range(3):
        p = start_runner(out, cs, n, delay)
        time.sleep(rng.uniform(0.15, 0.6))
        p.kill()
        p.wait()
        killed_mid += p.returncode == -signal.SIGKILL
    p = start_runner(out, cs, n, 0.0)
    so, se = p.communicate(timeout=60)
    assert p.returncode == 0, se
    assert killed_mid == 3                                      # every kill landed in a run
    assert_bitwise(load(out, cs, n), expected(n))
    assert covered_exactly_once(out, n)
    ev = chunk_events(out)
    assert len(ev) == len(set(ev)), "a verified chunk was recomputed"
    assert len(ev) <= n // cs
    assert not tmp_files(out)


def test_naive_writer_would_be_caught(tmp_path):
    """Harness check: a chunk truncated in place is not trusted."""
    out = tmp_path / "out"
    run(out, 8)
    f = out / "chunks" / "chunk_000000008_000000016.npz"
    f.write_bytes(f.read_bytes()[:100])                       # what a killed naive write leaves
    with make(out, 8) as s:
        s.open(YAML, CFG, PROV)
        assert s.pending() == [(8, 16)]


@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_graceful_signal_in_subprocess(tmp_path, sig, code):
    out, n, cs = tmp_path / "out", 200, 8
    p = start_runner(out, cs, n, delay=0.02)
    deadline = time.time() + 20
    while time.time() < deadline and len(list((out / "chunks").glob("chunk_*.npz"))
                                         if (out / "chunks").is_dir() else []) < 2:
        time.sleep(0.01)
    t0 = time.time()
    p.send_signal(sig)
    so, se = p.communicate(timeout=20)
    assert p.returncode == code, se
    assert time.time() - t0 < 5
    assert "resume" in se
    assert not tmp_files(out)
    done = json.loads(so.strip().splitlines()[-1])["done"]
    assert 0 < done < n
    with make(out, cs, n) as s:                                 # lock is free, state consistent
        s.open(YAML, CFG, PROV)
        assert s.completed_count() == done
        assert [r["event"] for r in read_manifest(out / "manifest.jsonl")][-2] == "close"
    assert run(out, cs, n) == n // cs - done // cs
    assert_bitwise(load(out, cs, n), expected(n))


# ------------------------------------------------------------------------ corruption (C4, C5, C6)

def _rewrite_with(path, g0, g1, sweep_id=SID, idx=None):
    arrays = dict(toy(np.arange(g0, g1)))
    payload = dict(arrays)
    payload["idx"] = np.arange(g0, g1, dtype=np.int64) if idx is None else idx
    meta = {"format": st.FORMAT, "sweep_id": sweep_id, "n_total": 64, "g0": g0, "g1": g1,
            "names": list(arrays), "sha256": st.chunk_digest(sweep_id, g0, g1, payload)}
    payload["__meta__"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    with open(path, "wb") as fh:
        st._write_npz(fh, payload)


def _corrupt(path, kind):
    data = path.read_bytes()
    if kind == "truncate":
        path.write_bytes(data[: len(data) * 2 // 3])
    elif kind == "flip":                                       # one bit inside peak's data
        import struct
        import zipfile
        info = zipfile.ZipFile(path).getinfo("peak.npy")
        o = info.header_offset
        name_len, extra_len = struct.unpack("<HH", data[o + 26:o + 30])
        b = bytearray(data)
        b[o + 30 + name_len + extra_len + info.file_size - 5] ^= 0x10
        path.write_bytes(bytes(b))
    elif kind == "zero":
        path.write_bytes(b"")
    elif kind == "sweep_id":
        _rewrite_with(path, 16, 24, sweep_id="sha256:another-sweep")
    elif kind == "idx_shape":
        _rewrite_with(path, 16, 24, idx=np.arange(16, 24, dtype=np.int64).reshape(8, 1))
    elif kind == "idx_values":
        _rewrite_with(path, 16, 24, idx=np.arange(16, 24, dtype=np.int64)[::-1].copy())
    elif kind == "wrong_name":
        os.replace(path, path.with_name("chunk_000000016_000000023.npz"))
    elif kind == "garbage":
        path.write_bytes(os.urandom(len(data)))


@pytest.mark.parametrize("kind", ["truncate", "flip", "zero", "sweep_id", "idx_shape",
                                  "idx_values", "wrong_name", "garbage"])
def test_corrupt_chunk_detected_and_recomputed(tmp_path, caplog, kind):
    out = tmp_path / "out"
    run(out, 8)
    f = out / "chunks" / "chunk_000000016_000000024.npz"
    _corrupt(f, kind)
    with caplog.at_level("WARNING", logger="jaxsync.sweep.store"):
        with make(out, 8) as s:
            s.open(YAML, CFG, PROV)
            assert s.pending() == [(16, 24)]
            assert len(s.corrupt) == 1
            s.write_chunk(16, toy(np.arange(16, 24)))
    assert any("corrupt chunk file" in r.getMessage() for r in caplog.records)
    assert len(list((out / ".corrupt").iterdir())) == 1
    assert any(r["event"] == "corrupt" for r in read_manifest(out / "manifest.jsonl"))
    assert_bitwise(load(out), expected())


def test_random_byte_flips_never_pass_silently(tmp_path):
    """Any single flipped byte is either detected or leaves the data intact (zip header
    fields such as timestamps carry no data)."""
    out = tmp_path / "out"
    run(out, 64)
    f = out / "chunks" / "chunk_000000000_000000064.npz"
    good = f.read_bytes()
    rng = np.random.default_rng(0)
    detected = 0
    for off in rng.integers(0, len(good), 40):
        b = bytearray(good)
        b[off] ^= 1 << int(rng.integers(8))
        f.write_bytes(bytes(b))
        s = make(out, 64).open_readonly()
        if s.pending():
            detected += 1
        else:
            assert_bitwise(s.load_all(), expected())
        s.close()
    assert detected >= 30


def test_stale_tmp_files_removed(tmp_path):
    out = tmp_path / "out"
    run(out, 8, stop_after=2)
    stale = [out / "chunks" / ".chunk_000000016_000000024.npz.abc123.tmp",
             out / ".config.json.x1y2.tmp", out / "chunks" / "half.tmp7"]
    for p in stale:
        p.write_bytes(b"partial")
    keep = out / "notes.txt"
    keep.write_text("mine")
    with make(out, 8) as s:
        s.open(YAML, CFG, PROV)
        assert s.completed_count() == 16
    assert not any(p.exists() for p in stale) and keep.exists()


def test_torn_manifest_line_ignored_and_repaired(tmp_path):
    out = tmp_path / "out"
    run(out, 8, stop_after=2)
    m = out / "manifest.jsonl"
    n_before = len(read_manifest(m))
    with open(m, "ab") as fh:
        fh.write(b'{"event": "chunk", "g0": 16, "g1"')
    assert len(read_manifest(m)) == n_before                   # torn line ignored on read
    run(out, 8)
    lines = m.read_bytes().split(b"\n")
    assert lines[-1] == b""
    recs = [json.loads(x) for x in lines[:-1]]                 # every line is whole JSON again
    assert len(recs) == len(read_manifest(m))
    assert sorted(chunk_events(out)) == [(g, g + 8) for g in range(0, 64, 8)]
    assert_bitwise(load(out), expected())


# ------------------------------------------------------------------------ lock (C9)

def test_second_open_is_refused_naming_the_holder(tmp_path):
    out = tmp_path / "out"
    p = start_runner(out, 8, 64, mode="hold")
    try:
        assert p.stdout.readline().strip() == "READY"
        with pytest.raises(StoreError) as ei:
            make(out, 8).open(YAML, CFG, PROV)
        e = ei.value
        assert e.exit_code == 75
        assert f"pid {p.pid}" in str(e) and "host" in str(e) and "since 20" in str(e)
        assert "\n" not in str(e)
    finally:
        p.kill()
        p.wait()
    with make(out, 8) as s:                                    # kernel released the flock
        s.open(YAML, CFG, PROV)


def test_same_process_double_open_and_release(tmp_path):
    out = tmp_path / "out"
    a = make(out, 8).open(YAML, CFG, PROV)
    with pytest.raises(StoreError) as ei:
        make(out, 8).open(YAML, CFG, PROV)
    assert ei.value.exit_code == 75 and f"pid {os.getpid()}" in str(ei.value)
    a.close()
    a.close()                                                  # idempotent
    with make(out, 8) as b:
        b.open(YAML, CFG, PROV)


def test_two_runners_started_together(tmp_path):
    for rep in range(4):
        out = tmp_path / f"out{rep}"
        ps = [start_runner(out, 8, 64, delay=0.005) for _ in range(2)]
        rcs = []
        for p in ps:
            p.communicate(timeout=60)
            rcs.append(p.returncode)
        assert set(rcs) <= {0, 75} and 0 in rcs, rcs           # 75: the other one held it
        ev = chunk_events(out)
        assert len(ev) == len(set(ev)) == 8                    # one content per chunk name
        assert_bitwise(load(out, 8), expected())


# ------------------------------------------------------------------------ identity (C7)

def test_changed_sweep_refused_with_diff_then_overwrite(tmp_path):
    out = tmp_path / "out"
    run(out, 8, stop_after=3)
    cfg2 = {"name": "toy", "gains": {"mu1": {"geomspace": [10, 1e4, 32]}, "mu3": 1.0}}
    with pytest.raises(StoreError) as ei:
        run(out, 8, sweep_id="sha256:other", cfg=cfg2)
    msg = str(ei.value)
    assert ei.value.exit_code == 2 and "\n" not in msg
    assert "changed: gains.mu1.geomspace: [10, 10000.0, 64] -> [10, 10000.0, 32]" in msg
    assert "removed: gains.mu2: 100.0" in msg and "added: gains.mu3: 1.0" in msg
    assert SID in msg and "overwrite" in msg
    assert len(list((out / "chunks").glob("chunk_*"))) == 3   # nothing touched
    assert run(out, 8, sweep_id="sha256:other", cfg=cfg2, overwrite=True) == 8
    trash = list(out.glob(".trash-*"))
    assert len(trash) == 1 and len(list((trash[0] / "chunks").glob("chunk_*"))) == 3
    assert json.loads((out / "config.json").read_text())["sweep_id"] == "sha256:other"
    assert_bitwise(load(out, sweep_id="sha256:other"), expected())


def test_config_diff_helper():
    assert config_diff({"a": {"b": 1, "c": [1, 2]}}, {"a": {"b": 1, "c": (1, 2)}}) == []
    assert config_diff({"a": {"b": 1}}, {"a": {"b": 2}, "d": None}) == [
        "changed: a.b: 1 -> 2", "added: d: null"]


def test_n_total_mismatch_refused(tmp_path):
    out = tmp_path / "out"
    run(out, 8, stop_after=1)
    with pytest.raises(StoreError) as ei:
        make(out, 8, n=72).open(YAML, CFG, PROV)
    assert ei.value.exit_code == 2 and "n_total" in str(ei.value)


# ---------------------------------------------------------------- disk full, unwritable (C10, C11)

def _chunk_names(out):
    return sorted(p.name for p in (out / "chunks").glob("chunk_*.npz"))


@pytest.mark.parametrize("where", ["replace", "write"])
def test_disk_full_at_chunk_k_then_resume(tmp_path, monkeypatch, where):
    out, k = tmp_path / "out", 3
    calls = {"n": 0}
    if where == "replace":
        real = os.replace

        def fake_replace(src, dst, *a, **kw):
            if Path(dst).name.startswith("chunk_"):
                calls["n"] += 1
                if calls["n"] == k + 1:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(dst))
            return real(src, dst, *a, **kw)
        monkeypatch.setattr(os, "replace", fake_replace)
    else:
        real = st.chunks._write_npz

        def fake_write(fh, payload):
            calls["n"] += 1
            if calls["n"] == k + 1:
                fh.write(b"PK\x03\x04 half a chunk")
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return real(fh, payload)
        monkeypatch.setattr(st.chunks, "_write_npz", fake_write)
    with pytest.raises(StoreError) as ei:
        run(out, 8)
    e = ei.value
    assert e.exit_code == 3 and "no space left writing chunk 3 (runs 24..32)" in str(e)
    assert _chunk_names(out) == [f"chunk_{g:09d}_{g + 8:09d}.npz" for g in (0, 8, 16)]
    assert not tmp_files(out)
    monkeypatch.undo()
    assert run(out, 8) == 5
    assert_bitwise(load(out), expected())


def test_readonly_mid_run_is_exit_3(tmp_path, monkeypatch):
    out = tmp_path / "out"
    s = make(out, 8).open(YAML, CFG, PROV)
    s.write_chunk(0, toy(np.arange(8)))
    import jaxsync.runtime as runtime
    real = runtime._create_temp

    def ro_create(path):       # the temp file of an atomic write cannot be created
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path.parent))
    monkeypatch.setattr(runtime, "_create_temp", ro_create)
    with pytest.raises(StoreError) as ei:
        s.write_chunk(8, toy(np.arange(8, 16)))
    assert ei.value.exit_code == 3 and "cannot write chunk 1 (runs 8..16)" in str(ei.value)
    assert "Read-only file system" in str(ei.value)
    monkeypatch.setattr(runtime, "_create_temp", real)
    s.close()
    assert run(out, 8) == 7
    assert_bitwise(load(out), expected())


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores file permissions")
def test_chmod_readonly_mid_run_is_exit_3(tmp_path):
    out = tmp_path / "out"
    s = make(out, 8).open(YAML, CFG, PROV)
    s.write_chunk(0, toy(np.arange(8)))
    os.chmod(out / "chunks", 0o555)
    try:
        with pytest.raises(StoreError) as ei:
            s.write_chunk(8, toy(np.arange(8, 16)))
        assert ei.value.exit_code == 3
    finally:
        os.chmod(out / "chunks", 0o755)
        s.close()


def test_rlimit_fsize_efbig_in_subprocess(tmp_path):
    out, n, cs = tmp_path / "out", 64, 8
    p = start_runner(out, cs, n, mode="rlimit:256")
    so, se = p.communicate(timeout=60)
    assert p.returncode == 3, se
    assert "no space left writing chunk 2 (runs 16..24)" in se and "too large" in se
    assert _chunk_names(out) == ["chunk_000000000_000000008.npz", "chunk_000000008_000000016.npz"]
    assert not tmp_files(out)
    assert run(out, cs, n) == 6                                # limit lifted: resume completes
    assert_bitwise(load(out, cs, n), expected(n))


@pytest.mark.parametrize("case", ["under_file", "is_file"])
def test_unwritable_folder_exit_3_at_open(tmp_path, case):
    f = tmp_path / "afile"
    f.write_text("x")
    out = f / "out" if case == "under_file" else f
    s = make(out, 8)
    with pytest.raises(StoreError) as ei:
        s.open(YAML, CFG, PROV)
    assert ei.value.exit_code == 3 and "not writable" in str(ei.value)
    assert not s.is_open and f.read_text() == "x"


# ------------------------------------------------------------------------ assembly (C13, E6)

DIMS, SHAPE = ["mu1", "mu2", "ic"], (4, 3, 5)
N_ASM = 60


def _assemble(out, path, partial=False, cs=7):
    rng = np.random.default_rng(1)
    coords = {"mu1": (("mu1",), np.geomspace(10, 1e4, 4), {"path": "gains.mu1",
                                                           "spacing": "geomspace"}),
              "mu2": np.linspace(1.0, 3.0, 3), "ic": np.arange(5),
              "ic_radius": (("ic",), np.linspace(0.1, 0.5, 5))}
    per_gain = {"thm3_margin": rng.standard_normal((4, 3)),
                "thm3_binding": rng.integers(-1, 3, (4, 3)).astype(np.int8),
                "outside_thm3": rng.random((4, 3)) < 0.5}
    attrs = {"sweep_id": SID, "config_yaml": "gains:\n  μ1: 10  # unicode\n",
             "status_names": {0: "OK", 1: "CONTROLLER_DIVERGED"},
             "provenance": {"argv": ["x"], "t": "2026-01-01T00:00:00+00:00"},
             "base_gains": {"mu1": 1.0}, "ic_family": "ball", "thm3_variant": "a",
             "strict": True}
    with make(out, cs, N_ASM).open_readonly() as s:
        s.assemble_netcdf(path, DIMS, SHAPE, coords, per_gain, attrs, partial=partial,
                          var_attrs={"peak": {"units": "1"}})
    return per_gain


def test_assemble_idempotent_and_order_independent(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    run(a, 7, n=N_ASM, shuffle_seed=5)
    run(b, 64, n=N_ASM)
    per_gain = _assemble(a, a / "results.nc")
    first = (a / "results.nc").read_bytes()
    _assemble(a, a / "results.nc")
    assert (a / "results.nc").read_bytes() == first            # C13
    _assemble(b, b / "results.nc", cs=64)
    assert (b / "results.nc").read_bytes() == first            # E6 + chunk size
    assert not tmp_files(a)
    ds = open_results(a / "results.nc")
    exp = expected(N_ASM)
    for k, v in exp.items():
        got = ds[k].values
        assert got.dtype == v.dtype, k
        assert got.tobytes() == v.reshape(SHAPE + v.shape[1:]).tobytes(), k
    assert ds["vec"].dims == ("mu1", "mu2", "ic", "vec_d1")
    for k, v in per_gain.items():
        assert ds[k].dtype == v.dtype and np.array_equal(ds[k].values, v), k
    assert ds["mu1"].attrs == {"path": "gains.mu1", "spacing": "geomspace"}
    assert ds["ic"].dtype == np.int64 and ds["peak"].attrs["units"] == "1"
    assert ds.attrs["complete"] == 1 and "incomplete" not in ds.attrs
    assert json.loads(ds.attrs["status_names"]) == {"0": "OK", "1": "CONTROLLER_DIVERGED"}
    assert "μ1" in ds.attrs["config_yaml"] and ds.attrs["strict"] == 1
    assert "history" not in ds.attrs


def test_assemble_partial_refuses_or_marks(tmp_path):
    out = tmp_path / "out"
    run(out, 7, n=N_ASM, stop_after=4)                         # runs 0..28 of 60
    with pytest.raises(IncompleteSweepError) as ei:
        _assemble(out, out / "results.nc")
    assert ei.value.exit_code == 2 and "incomplete: 4/9 chunks (28/60 runs)" in str(ei.value)
    assert not (out / "results.nc").exists()
    _assemble(out, out / "results.nc", partial=True)
    first = (out / "results.nc").read_bytes()
    _assemble(out, out / "results.nc", partial=True)
    assert (out / "results.nc").read_bytes() == first
    ds = open_results(out / "results.nc")
    assert ds.attrs["complete"] == 0 and ds.attrs["incomplete"] == "4/9 chunks (28/60 runs)"
    done = ds["computed"].values.reshape(-1).astype(bool)
    assert done.sum() == 28 and done[:28].all()
    exp = expected(N_ASM)
    for k in ("status", "peak", "count", "flag"):
        v = ds[k].values.reshape(N_ASM, -1)
        assert np.isnan(v[~done]).all(), k                     # missing, never zeros
        assert np.array_equal(v[done].astype(exp[k].dtype).reshape(-1),
                              exp[k][done].reshape(-1)), k


# ------------------------------------------------------------------------ signals (C1, C2)

@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_graceful_interrupt_flag_and_restore(sig, code):
    prev = signal.getsignal(sig)
    with GracefulInterrupt() as gi:
        assert signal.getsignal(sig) == gi._handler
        os.kill(os.getpid(), sig)
        t0 = time.time()
        while not gi.requested and time.time() - t0 < 2:
            time.sleep(0.005)
        assert gi.requested and gi.signum == sig and gi.exit_code == code
    assert signal.getsignal(sig) is prev


def test_graceful_interrupt_second_signal_forces():
    prev = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        with GracefulInterrupt() as gi:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            assert gi.requested
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(2)
    assert signal.getsignal(signal.SIGINT) is prev


def _wait_for(cond, timeout=2.0):
    t0 = time.time()
    while not cond() and time.time() - t0 < timeout:
        time.sleep(0.005)
    return cond()


def test_signal_before_the_engine_is_adopted_by_graceful_interrupt():
    """The CLI installs the handlers first thing; a signal during the start-up is only
    recorded (never raised inside whatever C callback runs then) and the engine's
    GracefulInterrupt sees it, so the sweep stops before its first chunk."""
    from jaxsync.sweep.store import signals
    prev = signal.getsignal(signal.SIGTERM)
    assert signals.install()
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        assert _wait_for(lambda: signals.received() == signal.SIGTERM)
        with GracefulInterrupt() as gi:
            assert gi.requested and gi.exit_code == 143
        assert signals.installed()                   # still the CLI's handlers
    finally:
        signals.uninstall()
    assert signal.getsignal(signal.SIGTERM) is prev


def test_non_graceful_mode_stops_at_the_first_signal():
    """Commands without a chunk boundary (run, bounds, plot) stop at the first signal."""
    from jaxsync.sweep.store import TerminatedBySignal, signals
    signals.install()
    try:
        signals.set_graceful(False)
        with pytest.raises(TerminatedBySignal) as ei:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(2)
        assert ei.value.code == 143 and signals.received() == signal.SIGTERM
    finally:
        signals.uninstall()


_HARD_STOP_IN_A_WRITE = """
import os, signal, sys, threading, time
from pathlib import Path
from jaxsync.runtime import atomic_write
from jaxsync.sweep.store import signals
signals.install()
signals.set_hard_stop(lambda s: "stopped at once")
folder, in_thread = Path(sys.argv[1]), sys.argv[2] == "thread"
(folder / "old.bin").write_bytes(b"old")
inside = threading.Event()
def write(fh):                      # the write is cut short halfway
    fh.write(b"half")
    inside.set()
    if in_thread:
        time.sleep(30)
    else:                           # the handler runs between two bytecodes, here
        os.kill(os.getpid(), signal.SIGTERM); os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(30)
if in_thread:                       # a chunk written by another thread, the main one signalled
    threading.Thread(target=atomic_write, args=(folder / "old.bin", write), daemon=True).start()
    inside.wait(10)
    os.kill(os.getpid(), signal.SIGTERM); os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(30)
else:
    atomic_write(folder / "old.bin", write)
print("not stopped")
"""


@pytest.mark.parametrize("where", ["main", "thread"])
def test_a_stop_at_once_inside_a_write_leaves_no_temp_file(tmp_path, where):
    """A second signal ends a CLI run with os._exit, which runs no ``finally``: the temp file
    of a write in progress (a chunk, the provenance) was left in the output folder. Now the
    hard stop deletes it first, whether the write is in the main thread (where the handler
    runs, between two bytecodes of the write) or another; the target keeps its old content."""
    r = subprocess.run([sys.executable, "-c", _HARD_STOP_IN_A_WRITE, str(tmp_path), where],
                       capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, PYTHONPATH=str(Path(STORE_PY).parents[3])))
    assert r.returncode == 143 and r.stderr.strip() == "stopped at once", r.stderr[-2000:]
    assert r.stdout == ""
    assert sorted(f.name for f in tmp_path.iterdir()) == ["old.bin"]
    assert (tmp_path / "old.bin").read_bytes() == b"old"


def test_store_package_imports_without_numpy():
    """The CLI imports the signal module before anything else: no numpy, no jax."""
    code = ("import sys; import jaxsync.sweep.store.signals; "
            "print('numpy' in sys.modules, 'jax' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(Path(STORE_PY).parents[3])))
    assert r.stdout.split() == ["False", "False"], r.stderr


def test_assemble_cf_flags_and_extra_vars(tmp_path):
    """CF flag attributes are written in the stored variable's type (uint8 -> int16 on
    disk, back to uint8 on reading); extra_vars land on their own dims; a name given twice is
    refused."""
    out = tmp_path / "o"
    run(out, 7, n=N_ASM)
    flags = {"flag_values": [0, 1, 255], "flag_meanings": "a b c", "units": "1",
             "long_name": "s"}
    extra = {"e0": (("ic", "robot"), np.arange(10.0).reshape(5, 2), {"units": "rad"})}
    with make(out, 7, N_ASM).open_readonly() as s:
        s.assemble_netcdf(out / "r.nc", DIMS, SHAPE, {}, {}, {}, var_attrs={"status": flags},
                          extra_vars=extra)
        with pytest.raises(ValueError, match="given twice"):
            s.assemble_netcdf(out / "x.nc", DIMS, SHAPE, {}, {}, {},
                              extra_vars={"status": extra["e0"]})
    import xarray as xr
    with xr.open_dataset(out / "r.nc", engine="scipy") as raw:
        fv = np.asarray(raw["status"].attrs["flag_values"])
        assert fv.dtype.kind == "i" and fv.dtype.itemsize == raw["status"].dtype.itemsize
    ds = open_results(out / "r.nc")
    assert ds["status"].attrs["flag_values"].dtype == np.uint8
    assert ds["status"].attrs["flag_values"].tolist() == [0, 1, 255]
    assert ds["e0"].dims == ("ic", "robot") and ds["e0"].attrs["units"] == "rad"


def test_provenance_reads_versions_without_importing_the_packages():
    """A sweep's provenance names the installed scipy, optax, xarray and diffrax from their
    distribution metadata: the same version strings their modules report, without importing
    optax or diffrax into the sweep process (their imports cost about 1.5 s of every sweep's
    start; docs/performance.md)."""
    code = ("import json, sys; from jaxsync.sweep.engine import provenance; "
            "p = provenance('id', ['jaxsync'], 0, 'float64'); "
            "print(json.dumps([p['versions'], 'optax' in sys.modules, 'diffrax' in sys.modules]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    versions, optax_imported, diffrax_imported = json.loads(r.stdout)
    assert not optax_imported and not diffrax_imported
    import importlib
    for mod in ("scipy", "optax", "xarray", "diffrax"):
        try:
            want = importlib.import_module(mod).__version__
        except ImportError:
            want = None
        assert versions[mod] == want, mod
