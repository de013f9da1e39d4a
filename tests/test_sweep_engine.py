"""The sweep engine end to end (tests B7, B12, C1-C4, C9, C14, E1, E2 of docs/reliability.md, "Test
catalogue", and the CLI exit codes of docs/reliability.md#exit-codes), on a tiny sweep
(tests/data/sweep_tiny.yaml: 3 x 3 (mu1, mu2) gain sets x 4 ICs, T = 1 s, dt = 2 ms, fixed
substeps).

Cost control (CI: 2 cores, this file <= 4 min): few distinct compiled chunk programs.
- In-process runs use one device (jax is imported by conftest before any XLA_FLAGS) and chunk
  size 7 (the fixture's ``engine.chunk_size``), except the E1 chunk sizes 1 and 64. Axis values
  and the RK4 substep count are traced, so every in-process run with the fixture's IC family
  and horizon reuses the one chunk-7 executable (persistent cache).
- Subprocess runs (``python -m jaxsync sweep``) use ``--chunk-size 7`` and
  ``--xla_force_host_platform_device_count=1``: the device-count flag is not part of jax's
  persistent-cache key, so they load the in-process executable. E2's 4-device run (chunk 7
  rounded up to 8 by the engine) is the only other chunk program. E2 runs the fixture itself
  (with its rule-v2 confirmations); kills and signals run the KILL variant: 6 x 2 gain sets x
  4 ICs = 48 runs at 8 substeps (7 chunks of ~0.3 s, slow enough to land a kill between
  chunks; no confirmations).

Bitwise contract: results are bitwise identical across chunk sizes (1, 7, 64) and across
device counts (1 vs 4), finer-step confirmations included (E1, E2).
What makes it hold: the sweep kernel is elementwise (the component backend of jaxsync.backend, jaxsync._trig; the
spectral-radius estimate sums in a fixed order), so no reduction or matmul whose order XLA
picks per batch shape is left; and every device runs a batch of at least
a multiple of 8 rows (engine.ROW_BLOCK_BYTES: one 512-bit vector of float64 per row), because
rows that XLA's vectorised loop leaves to a scalar remainder (one row per device, or the 5th of
5) are computed by code that rounds differently (XLA:CPU contracts a*b + c into FMAs per
fusion, and the fusions differ); and
everything the elements share (problem, gains, key, thresholds, dt) is a traced argument,
because XLA constant-folds closure constants differently in the 1-device and the multi-device
program. The same scalar-code effect makes a loop of UNBATCHED single runs differ from a chunk
by a few ulps that grow along the trajectory (B7, <= 2e-10 relative on chaotic rows; bitwise
with FMA off, --xla_cpu_max_isa=AVX, measured 20 % slower): test_b7 checks statuses exactly and
floats to LAYOUT_RTOL, and a strict xfail pins the bitwise B7 claim so that it flips if XLA's
codegen changes.
"""
from __future__ import annotations

import io
import json
import logging
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsync.build import build
from jaxsync.cli import main
from jaxsync.codes import RESULT_FIELDS, Status
from jaxsync.runtime import with_loop_flags
from jaxsync.sweep import engine as E
from jaxsync.sweep import spec as S
from jaxsync.sweep.engine import compute_chunk, element_gains, make_chunk_program
from jaxsync.sweep.store import StoreError, SweepStore, open_results, read_manifest

ROOT = Path(__file__).resolve().parents[1]
SWEEP = ROOT / "tests" / "data" / "sweep_tiny.yaml"
BASE = ROOT / "configs" / "pelican_pair.yaml"

REF_CHUNK = 7                      # the fixture's engine.chunk_size: the one in-process shape
N_REF = 36                         # 3 x 3 gain sets x 4 ICs -> 6 chunks of 7, the last 1 row
SUB_CHUNK = REF_CHUNK              # shares the in-process executable (1 device)
KILL_OV = ["axes.gains.mu1.geomspace=[10,100,6]", "axes.gains.mu2.list=[1000,1.0e+5]",
           "engine.substeps=8"]
N_KILL = 48                        # 6 x 2 gain sets x 4 ICs -> 7 chunks of 7 (the last 6)
N_KILL_CHUNKS = -(-N_KILL // SUB_CHUNK)

#: per-run fields that are codes/counts: always compared exactly.
EXACT_FIELDS = ("status", "confirmed", "substeps")
#: relative tolerance for float results of a loop of unbatched single runs against a chunk
#: (B7), which are not bitwise: the scalar program rounds differently by an ulp here and there
#: and the trajectory amplifies it with the number of RK4 steps. Measured on the 2-core CPU
#: with the unrolled kernel: <= 2e-10 relative (final ||s_c|| of chaotic rows after 500 steps).
#: 1e-9 leaves a 5x margin and is 1e7 below rule v2's METRIC_RTOL (1 %).
LAYOUT_RTOL = 1e-9
#: absolute floor for values that are ~0 (decay_rate differences near 0, last_above at 0).
LAYOUT_ATOL = 1e-300


# ------------------------------------------------------------------------------ helpers

class _ListHandler(logging.Handler):
    def __init__(self):
        super().__init__(logging.DEBUG)
        self.messages: list[str] = []

    def emit(self, record):
        self.messages.append(record.getMessage())


def run_cli(*args):
    """In-process ``jaxsync sweep ...``: (exit code, stdout, stderr)."""
    so, se = io.StringIO(), io.StringIO()
    with redirect_stdout(so), redirect_stderr(se):
        rc = main(["sweep", *(str(a) for a in args)])
    return rc, so.getvalue(), se.getvalue()


def per_run(out) -> dict:
    """The per-run arrays of out/results.nc, flattened to global-index order (g = a n_ic + c;
    the (axes..., ic) layout is C order over the same lexicographic index)."""
    ds = open_results(Path(out) / "results.nc")
    return {k: np.asarray(ds[k].values).reshape(-1) for k in RESULT_FIELDS}


def assert_bitwise(a: dict, b: dict, fields=RESULT_FIELDS):
    bad = [k for k in fields if a[k].dtype != b[k].dtype or a[k].tobytes() != b[k].tobytes()]
    assert not bad, f"not bitwise equal: {bad}"


def assert_layout_close(a: dict, b: dict, fields=RESULT_FIELDS, rtol=LAYOUT_RTOL):
    """Codes exactly; floats to ``rtol`` with NaN/inf in the same places."""
    for k in fields:
        if k in EXACT_FIELDS:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        else:
            np.testing.assert_allclose(a[k], b[k], rtol=rtol, atol=LAYOUT_ATOL, equal_nan=True,
                                       err_msg=k)


def sub_env(n_devices: int) -> dict:
    env = dict(os.environ)
    env.pop("JAXSYNC_DEVICES", None)
    env["XLA_FLAGS"] = with_loop_flags(f"--xla_force_host_platform_device_count={n_devices}")
    return env


def sub_cmd(out, overrides=KILL_OV):
    return [sys.executable, "-m", "jaxsync", "sweep", str(SWEEP), *overrides, "-o", str(out),
            "--chunk-size", str(SUB_CHUNK), "--no-plot"]


def run_sub(out, n_devices, overrides=KILL_OV, n_runs=N_KILL):
    """An uninterrupted subprocess run: its per-run arrays."""
    p = subprocess.run(sub_cmd(out, overrides), env=sub_env(n_devices), cwd=ROOT,
                       capture_output=True, text=True, timeout=400)
    assert p.returncode == 0, p.stderr[-3000:]
    assert f"{n_runs} runs" in p.stderr and f"{n_devices} device(s)" in p.stderr, p.stderr
    prov = json.loads((Path(out) / "provenance.json").read_text())
    # the chunk grid is the requested size on any device count; the compiled batch is rounded
    # up to a multiple of 8 rows per device (7 -> 8 on 1 device, 32 on 4; padding rows are
    # never written)
    assert prov["device_count"] == n_devices
    assert prov["chunk_size"] == SUB_CHUNK
    assert prov["batch_per_call"] == E.padded_batch(SUB_CHUNK, n_devices, 8) == 8 * n_devices
    return per_run(out)


def chunk_files(out) -> list[Path]:
    d = Path(out) / "chunks"
    return sorted(d.glob("chunk_*.npz")) if d.is_dir() else []


def wait_for_new_chunk(p, out, n_before: int, timeout: float = 120.0):
    """Poll out/chunks until more than ``n_before`` chunk files exist (or the process ends)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        if len(chunk_files(out)) > n_before:
            return True
        if p.poll() is not None:
            return False
        time.sleep(0.005)
    raise AssertionError("no chunk file appeared in time")


def covered_idx(out) -> np.ndarray:
    idx = []
    for f in chunk_files(out):
        with np.load(f) as z:
            idx.append(z["idx"])
    return np.sort(np.concatenate(idx)) if idx else np.zeros(0, np.int64)


def chunk_events(out):
    return [(r["g0"], r["g1"]) for r in read_manifest(Path(out) / "manifest.jsonl")
            if r.get("event") == "chunk"]


def engine_inputs(cfg):
    """What run_sweep builds before make_chunk_program (same closure -> same executable): the
    builder's coupling pattern and friction time scale."""
    built = build(cfg.base)
    paths = tuple(a.path for a in cfg.axes)
    key = S.ic_root_key(cfg.initial)
    return SimpleNamespace(built=built, pattern=built.pattern, paths=paths, key=key,
                           rho_fric=built.rho_fric)


# ------------------------------------------------------------------------------ fixtures

@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    """The in-process reference run (chunk 7, 1 device), with the chunk program's compile log
    captured (C14)."""
    out = tmp_path_factory.mktemp("ref") / "out"
    h = _ListHandler()
    loggers = [logging.getLogger(n) for n in ("jax._src.interpreters.pxla", "jax._src.dispatch")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.addHandler(h)
        lg.setLevel(logging.DEBUG)
    try:
        rc, _, err = run_cli(SWEEP, "-o", out, "--chunk-size", REF_CHUNK, "--no-plot")
    finally:
        for lg, lv in zip(loggers, levels):
            lg.removeHandler(h)
            lg.setLevel(lv)
    assert rc == 0, err
    return SimpleNamespace(out=out, arrays=per_run(out), log=h.messages, stderr=err,
                           ds=open_results(out / "results.nc"))


@pytest.fixture(scope="module")
def devices(tmp_path_factory):
    """E2: the fixture sweep (with its confirmations) in subprocesses on 1 and 4 devices."""
    d = tmp_path_factory.mktemp("devices")
    return {n: run_sub(d / f"dev{n}", n, overrides=(), n_runs=N_REF) for n in (1, 4)}


@pytest.fixture(scope="module")
def kill_ref(tmp_path_factory):
    """The uninterrupted KILL-variant run (1 device, chunk 7): reference of C1-C3."""
    return run_sub(tmp_path_factory.mktemp("kill_ref") / "out", 1)


@pytest.fixture(scope="module")
def layouts(ref, tmp_path_factory):
    """E1: the reference sweep again with chunk sizes 1 and 64 (in-process, 1 device)."""
    res = {REF_CHUNK: ref.arrays}
    for cs in (1, 64):
        out = tmp_path_factory.mktemp(f"cs{cs}") / "out"
        rc, _, err = run_cli(SWEEP, "-o", out, "--chunk-size", cs, "--no-plot")
        assert rc == 0, err
        # chunk size 1: 36 chunks of one run, each computed in a padded batch of 8
        assert f"{-(-N_REF // cs)} of {-(-N_REF // cs)} chunks to compute" in err
        res[cs] = per_run(out)
    return res


@pytest.fixture(scope="module")
def loop_runs(ref):
    """B7: every reference row recomputed as a single (unbatched) run, one by one.

    The single run is the engine's per-element computation (element_gains, sample_ic,
    run_element with a traced substep count and the engine's traced shared constants) under
    one jit, without vmap: so only batching differs. (Eager ``sample_ic`` rounds differently
    from the fused one, so ``simulate_jit`` on eager initial states would test more than
    B7's vmap-vs-loop claim; measured: it differs by ~1 ulp in s_c0.)"""
    cfg = S.load_sweep_config(SWEEP)
    ei = engine_inputs(cfg)
    b = ei.built
    consts = E.element_consts(b, ei.pattern, ei.key, ei.rho_fric)

    @jax.jit
    def single(v, c, substeps, k):
        gains = element_gains(k["base"], k["pattern"], dict(zip(ei.paths, v)))
        xi, radius = S.sample_ic(cfg.initial, k["key"], c, b.p, b.n, b.dtype)
        return E.run_element(k, gains, xi, radius, substeps, family=cfg.initial.family,
                             n_steps=b.n_steps, controller=b.controller)

    n_ic = S.n_ic(cfg)
    rows = []
    for g in range(N_REF):
        a, c = divmod(g, n_ic)
        vals = S.gain_values(cfg, np.array([a]))
        v = jnp.asarray([vals[p][0] for p in ei.paths], b.dtype)
        # the substeps the stored metrics were computed with (confirmed rows: h1/2)
        sub = jnp.int32(ref.arrays["substeps"][g])
        rows.append({k: np.asarray(x) for k, x in single(v, jnp.int32(c), sub, consts).items()})
    return {k: np.stack([r[k] for r in rows]).astype(RESULT_FIELDS[k]) for k in rows[0]
            if k in RESULT_FIELDS}


# ------------------------------------------------------------------------------ B7

B7_FIELDS = ("peak_s_c", "final_s_c", "s_c0", "window_max", "decay_rate", "ise", "peak_tau",
             "final_e", "peak_e_pair", "t_fail", "last_above")


def test_b7_chunk_equals_loop_of_single_runs(ref, loop_runs):
    r, lp = ref.arrays, loop_runs
    unconfirmed = r["confirmed"] == 0
    assert unconfirmed.any() and (~unconfirmed).any()        # both kinds of rows are checked
    # Status: exactly equal where the stored status is the main run's own (confirmed rows
    # store the rule-v2 verdict of three runs; their metrics are those of the h1/2 run).
    np.testing.assert_array_equal(r["status"][unconfirmed], lp["status"][unconfirmed])
    # Floats: LAYOUT_RTOL (not bitwise: see test_b7_bitwise and the module docstring).
    assert_layout_close(r, lp, B7_FIELDS)


@pytest.mark.xfail(strict=True, reason=(
    "B7 (docs/reliability.md) bitwise (vmap(sim)(batch) == [sim(x) for x in batch]) fails on "
    "CPU: an "
    "unbatched jit(element) is fused differently from the vectorised program, and XLA:CPU always "
    "lets LLVM contract a*b + c into FMAs inside a fusion, so the two round differently "
    "(identical after 1 RK4 step, ~1 ulp apart after 5, <= 2e-10 rel after 500 on chaotic "
    "rows); statuses and s_c0 agree. Measured: with XLA_FLAGS=--xla_cpu_max_isa=AVX (no FMA "
    "instructions) this test passes, at -20 % engine throughput, so FMA stays on. Batched "
    "layouts ARE bitwise equal (E1, E2)"))
def test_b7_bitwise(ref, loop_runs):
    assert_bitwise(ref.arrays, loop_runs, B7_FIELDS)


# ------------------------------------------------------------------------------ E1 / E2

def test_e1_same_layout_in_process_and_subprocess(layouts, devices):
    assert_bitwise(layouts[REF_CHUNK], devices[1])


@pytest.mark.parametrize("cs", [1, 64])
def test_e1_bitwise(layouts, cs):
    """E1: bitwise identical for chunk sizes 1, 7 and 64 (chunk size 1 runs as a padded
    per-device batch of 8 rows)."""
    assert_bitwise(layouts[REF_CHUNK], layouts[cs])


def test_e2_one_vs_four_devices(devices):
    a, b = devices[1], devices[4]
    assert (a["confirmed"] == 1).any()                          # the confirmation path too
    assert_bitwise(a, b)


#: chunk sizes of the layout-range test (E1): per-device batches of 1 to 13 rows before the
#: engine's padding, remainders 1..7 of the vector width included (5 rows per device was the
#: layout that differed: its 5th row ran in the vectoriser's scalar remainder loop).
LAYOUT_CHUNKS = (2, 3, 5, 6, 9, 11, 13)
#: (device count, chunk sizes) of the subprocess part: 5 and 10 rows per device on 2 devices,
#: 2, 3 and 4 rows on 3 devices.
DEVICE_LAYOUTS = ((2, (9, 10)), (3, (5, 8, 11)))

LAYOUT_SCRIPT = r"""
import json, sys
import numpy as np
import jax
jax.config.update("jax_enable_x64", True)
from jaxsync.build import build
from jaxsync.sweep import engine as E, spec as S
cfg = S.load_sweep_config(sys.argv[1])
out = sys.argv[2]
built = build(cfg.base)
paths, pattern, key, rho_fric, sub = E.sweep_inputs(cfg, built)
N, nic = S.n_total(cfg), S.n_ic(cfg)
g = np.arange(N)
vals = S.gain_values(cfg, g // nic)
V = np.stack([vals[p] for p in paths], -1)
c = (g % nic).astype(np.int32)
res = {}
for cs in json.loads(sys.argv[3]):
    prog = E.make_chunk_program(built, pattern, paths, cfg.initial, key, rho_fric, cs)
    outs = [E.compute_chunk(prog, V[a:a + cs], c[a:a + cs], sub, built.dt, built.dtype)
            for a in range(0, N, cs)]
    for k in E.RESULT_FIELDS:
        res[f"{cs}:{k}"] = np.concatenate([o[k] for o in outs]).astype(E.RESULT_FIELDS[k])
    res[f"{cs}:batch"] = np.asarray([prog.chunk_size, prog.n_devices])
np.savez(out, **res)
"""


def _layout_arrays(cfg, cs, devices=None):
    """Every row of the fixture computed chunk by chunk at chunk size ``cs`` (compute_chunk:
    main run and rule-v2 confirmations), as the per-run fields."""
    ei = engine_inputs(cfg)
    b = ei.built
    sub = E.sweep_inputs(cfg, b)[4]
    nic = S.n_ic(cfg)
    g = np.arange(N_REF)
    vals = S.gain_values(cfg, g // nic)
    V = np.stack([vals[p] for p in ei.paths], -1)
    c = (g % nic).astype(np.int32)
    prog = make_chunk_program(b, ei.pattern, ei.paths, cfg.initial, ei.key, ei.rho_fric, cs,
                              devices)
    outs = [compute_chunk(prog, V[a:a + cs], c[a:a + cs], sub, b.dt, b.dtype)
            for a in range(0, N_REF, cs)]
    return {k: np.concatenate([o[k] for o in outs]).astype(RESULT_FIELDS[k])
            for k in RESULT_FIELDS}


#: the automatic substep count's rates from the chunk program's rate function vs from the
#: standalone jit(vmap) of the same closed-loop rate (closure constants vs traced constants:
#: XLA may fold the former differently), so round-off: a few ulps of rho (~1e3 1/s here)
AUTO_RATE_RTOL = 1e-13


def test_auto_substeps_from_the_chunk_programs_rates(monkeypatch):
    """engine.substeps = auto: the substep count the sweep takes from its chunk program's own
    rate function (run index g n_ic = IC 0 of gain point g, padded batches of the compiled
    size) is the one the standalone rate program gives, from the same 90 % quantile of rho."""
    import jaxsync.integrate as I
    cfg = S.load_sweep_config(SWEEP, ["engine.substeps=auto"])
    ei = engine_inputs(cfg)
    assert ei.built.substeps_auto
    seen = []
    real = I.choose_substeps
    monkeypatch.setattr(I, "choose_substeps", lambda dt, rho, *a: seen.append(rho) or real(
        dt, rho, *a))
    args = (cfg, ei.built, ei.pattern, ei.paths, ei.key, cfg.initial, ei.rho_fric)
    alone = E._choose_substeps(*args)
    prog = make_chunk_program(ei.built, ei.pattern, ei.paths, cfg.initial, ei.key, ei.rho_fric,
                              4)   # 8 rows compiled: 9 gain points take two padded batches
    via_prog = E._choose_substeps(*args, prog)
    assert via_prog == alone and alone > 1
    assert seen[1] == pytest.approx(seen[0], rel=AUTO_RATE_RTOL)


def test_e1_bitwise_over_a_range_of_chunk_sizes(ref):
    """E1 over many per-device batch sizes (not only 1/7/64), finer-step confirmations
    included: every chunk size gives the reference run's bits (1 device, in-process)."""
    cfg = S.load_sweep_config(SWEEP)
    bad = {}
    for cs in LAYOUT_CHUNKS:
        got = _layout_arrays(cfg, cs)
        diff = [k for k in RESULT_FIELDS if got[k].tobytes() != ref.arrays[k].tobytes()]
        if diff:
            bad[cs] = diff
    assert not bad, f"chunk sizes whose results differ from chunk {REF_CHUNK}: {bad}"


@pytest.mark.parametrize("n_devices,sizes", DEVICE_LAYOUTS)
def test_e2_bitwise_over_device_counts_and_chunk_sizes(ref, tmp_path, n_devices, sizes):
    """E2 over device counts 2 and 3 with several chunk sizes each (2..10 rows per device):
    the reference run's bits (subprocess: the device count is fixed when jax starts)."""
    out = tmp_path / "layouts.npz"
    p = subprocess.run([sys.executable, "-c", LAYOUT_SCRIPT, str(SWEEP), str(out),
                        json.dumps(list(sizes))], env=sub_env(n_devices), cwd=ROOT,
                       capture_output=True, text=True, timeout=400)
    assert p.returncode == 0, p.stderr[-3000:]
    bad = {}
    with np.load(out) as z:
        for cs in sizes:
            assert z[f"{cs}:batch"][1] == n_devices
            diff = [k for k in RESULT_FIELDS
                    if z[f"{cs}:{k}"].tobytes() != ref.arrays[k].tobytes()]
            if diff:
                bad[cs] = diff
    assert not bad, f"{n_devices} devices: chunk sizes that differ from the reference: {bad}"


def _free_port() -> int:
    import socket
    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        return sock.getsockname()[1]


def mh_cmd(out, i, port, *extra, overrides=()):
    """Process i of a 2-process job (one CPU device each, coordinator on localhost). The
    connection timeout (120 s, default 300 s) is below run_job's, so that a process that
    cannot connect ends with jax.distributed's own message instead of a test timeout."""
    return [*sub_cmd(out, overrides), *extra, "--init-timeout", "120",
            "--coordinator", f"localhost:{port}", "--num-processes", "2", "--process-id", str(i)]


def run_job(cmds, logs_dir, timeout=300.0):
    """Start every process of a multi-host job at once and wait for all of them: (exit codes,
    outputs). Output goes to files, not pipes, so that no process blocks on an undrained pipe
    while the test waits for another; on timeout every process is killed and the test fails
    with every process's output, so that a hang is diagnosable."""
    logs = [Path(logs_dir) / f"process{i}.log" for i in range(len(cmds))]
    procs = []
    for cmd, log_path in zip(cmds, logs):
        with open(log_path, "w") as fh:
            procs.append(subprocess.Popen(cmd, env=sub_env(1), cwd=ROOT, stdout=fh,
                                          stderr=subprocess.STDOUT, text=True))
    deadline = time.monotonic() + timeout
    while any(p.poll() is None for p in procs) and time.monotonic() < deadline:
        time.sleep(0.2)
    hung = [i for i, p in enumerate(procs) if p.poll() is None]
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait()
    outs = [log_path.read_text() for log_path in logs]
    assert not hung, (f"process(es) {hung} still running after {timeout:g} s\n" + "\n".join(
        f"--- process {i} (rc {p.returncode}):\n{o[-4000:]}"
        for i, (p, o) in enumerate(zip(procs, outs))))
    return [p.returncode for p in procs], outs


def last_line(text: str) -> str:
    return text.strip().splitlines()[-1]


def test_multihost_two_processes_bitwise(devices, tmp_path):
    """Multi-host (docs/reliability.md#multi-host-sweeps): two jax.distributed processes (one CPU
    device each, coordinator on localhost) on one output folder split the chunks by index, process 0
    waits for the other's chunks and assembles results.nc once; every result equals the 1-process
    run bitwise and each chunk was written exactly once."""
    out = tmp_path / "out"
    port = _free_port()
    codes, outs = run_job([mh_cmd(out, i, port) for i in (0, 1)], tmp_path)
    assert codes == [0, 0], [o[-3000:] for o in outs]
    assert "process 1 of 2 finished its chunks" in outs[1]
    assert "wrote" in outs[0] and "results.nc" in outs[0]
    opens = [r for r in read_manifest(out / "manifest.jsonl") if r.get("event") == "open"]
    assert len(opens) == 1                                    # only process 0 opens (lock, config)
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["process_count"] == 2
    ev = chunk_events(out)
    assert sorted(ev) == [(g, min(g + SUB_CHUNK, N_REF)) for g in range(0, N_REF, SUB_CHUNK)]
    pids = {r["pid"] for r in read_manifest(out / "manifest.jsonl") if r.get("event") == "chunk"}
    assert len(pids) == 2                                     # both processes did chunks
    assert_bitwise(devices[1], per_run(out))


def test_multihost_mismatched_command_stops_every_process(tmp_path):
    """A process started with another --chunk-size (another chunk grid: chunks would be skipped
    or done twice) refuses to attach, and tells process 0, which stops after its chunk in
    flight: both exit 2 with one line, nothing is assembled, process 0's finished chunks (of
    its own share only) stay."""
    out = tmp_path / "out"
    port = _free_port()
    codes, outs = run_job([mh_cmd(out, i, port, "--chunk-size", str(SUB_CHUNK + i))
                           for i in (0, 1)], tmp_path)          # the last --chunk-size wins
    assert codes == [2, 2], [o[-2000:] for o in outs]
    last = [last_line(o) for o in outs]
    assert re.search(r"process 0 runs chunks of 7, this process 8", last[1]), last[1]
    assert re.search(r"^jaxsync: error: process 1 stopped: process 0 runs chunks of 7.*rerun "
                     r"the same commands to resume", last[0]), last[0]
    assert not (out / "results.nc").exists()
    done = {g0 // SUB_CHUNK for g0, _ in chunk_events(out)}
    # process 0's share only; usually not all of it (it stops after the chunk in flight once
    # told; when it is told is scheduling: the early stop itself is test_a_peers_stop_...)
    assert done <= {0, 2, 4}, done
    assert covered_idx(out).size == sum(min(SUB_CHUNK, N_REF - k * SUB_CHUNK) for k in done)


def test_multihost_process_0_refusal_reaches_the_workers(tmp_path):
    """Process 0 refuses the folder (it holds another sweep) before it announces the chunk
    grid: the worker is told at once (process 0's reason and exit code), instead of waiting
    out its attach timeout; nothing is computed."""
    out = tmp_path / "out"
    SweepStore(out, "another-sweep", 1, 7, 7).open("name: other\n", {"name": "other"},
                                                   {}).close()
    before = sorted(p.name for p in out.iterdir())
    port = _free_port()
    t0 = time.monotonic()
    codes, outs = run_job([mh_cmd(out, i, port) for i in (0, 1)], tmp_path)
    assert codes == [2, 2], [o[-2000:] for o in outs]
    last = [last_line(o) for o in outs]
    assert re.search(r"^jaxsync: error: .* holds sweep another-sweep", last[0]), last[0]
    assert re.search(r"^jaxsync: error: process 0 stopped: .* holds sweep another-sweep",
                     last[1]), last[1]
    assert time.monotonic() - t0 < 120                      # not the 600 s attach timeout
    assert sorted(p.name for p in out.iterdir()) == before   # the other sweep is untouched
    assert chunk_files(out) == []


def test_multihost_folder_not_shared_is_diagnosed(tmp_path):
    """A worker whose output folder is not process 0's (another host's local copy of the same
    sweep) writes its chunks there; process 0 must not wait for them forever: once every
    worker says it is done and its chunks stay missing for the grace period, process 0 exits 3
    naming the first missing runs; both folders keep what was written."""
    cfg = S.load_sweep_config(SWEEP, [])
    a, b = tmp_path / "a", tmp_path / "b"
    n_chunks = -(-N_REF // SUB_CHUNK)
    SweepStore(b, S.sweep_fingerprint(cfg), n_chunks, SUB_CHUNK, N_REF).open(
        S.dump_sweep_yaml(cfg), S.config_dict(cfg), {"chunk_size": SUB_CHUNK}).close()
    port = _free_port()
    codes, outs = run_job([mh_cmd(a, 0, port, "--shared-grace", "1"), mh_cmd(b, 1, port)],
                          tmp_path)
    assert codes == [3, 0], [o[-2000:] for o in outs]
    assert re.search(r"^jaxsync: error: every process finished its chunks, but 3 chunk "
                     r"file\(s\) \(runs 7..13 first\) are not in .*a/chunks after 1 s: is the "
                     r"output folder one shared folder on every host\?", last_line(outs[0])), outs[0]
    assert {g0 // SUB_CHUNK for g0, _ in chunk_events(a)} == {0, 2, 4}
    assert {g0 // SUB_CHUNK for g0, _ in chunk_events(b)} == {1, 3, 5}
    assert not (a / "results.nc").exists()


@pytest.mark.parametrize("me", [0, 1])
def test_a_peers_stop_stops_this_process_between_chunks(tmp_path, monkeypatch, fake_kv, me):
    """Every process checks between chunks whether another one stopped early: interrupted ->
    it stops with the same exit code and prints the resume command; failed -> that error,
    reported in turn. In-process, as process 0 (which opens the folder and announces the grid)
    or as worker 1, with a fake key-value store holding the other process's stop; nothing is
    computed (the check comes before the first chunk)."""
    from jaxsync.sweep import multihost
    cfg = S.load_sweep_config(SWEEP, [])
    sid = S.sweep_fingerprint(cfg)
    out = tmp_path / "out"
    kv = fake_kv.kv
    job = {}                        # what the key-value store holds when this process starts
    if me == 1:                                              # process 0's part, done already
        SweepStore(out, sid, -(-N_REF // SUB_CHUNK), SUB_CHUNK, N_REF).open(
            S.dump_sweep_yaml(cfg), S.config_dict(cfg), {"chunk_size": SUB_CHUNK}).close()
        job[f"{multihost.KV}/grid"] = json.dumps({"sweep_id": sid, "chunk_size": SUB_CHUNK})
    monkeypatch.setattr(jax, "process_count", lambda: 2)
    monkeypatch.setattr(jax, "process_index", lambda: me)
    peer = 1 - me
    saved = "this process saved 0/15 runs of its share" if me else "0/36 runs are saved"
    for val, want in (("130|interrupted", 130), ("3|disk full", None)):
        kv.clear()                  # each run is a new job: a new, empty key-value store
        kv.update(job)
        kv[f"{multihost.KV}/failed/{peer}"] = val
        err = io.StringIO()
        if want is None:
            with pytest.raises(StoreError, match=rf"^process {peer} stopped: disk full \(the "
                                                 r"chunks written so far are kept; rerun the"):
                E.run_sweep(cfg, out, argv=["sweep", "x"], chunk_size=SUB_CHUNK, plot=False,
                            stream=err)
        else:
            assert E.run_sweep(cfg, out, argv=["sweep", "x"], chunk_size=SUB_CHUNK,
                               plot=False, stream=err) == want
            assert re.search(rf"another process was interrupted; {saved}\. Resume with: "
                             r"jaxsync sweep x", err.getvalue()), err.getvalue()
            assert kv[f"{multihost.KV}/failed/{me}"] == "130|interrupted"
    assert chunk_files(out) == []                            # stopped before its first chunk
    # ... and told the others in turn (process 0 that had announced keeps its grid)
    assert kv[f"{multihost.KV}/failed/{me}"].startswith(f"3|process {peer} stopped: disk full")
    if me == 0:
        assert json.loads(kv[f"{multihost.KV}/grid"])["sweep_id"] == sid


# ------------------------------------------------------------------------------ C14

def test_c14_one_compile_padded_last_chunk_and_confirmations(ref):
    compiles = [m for m in ref.log if m.startswith("Compiling jit(element)")]
    finished = [m for m in ref.log if m.startswith("Finished XLA compilation of jit(element)")]
    # 6 chunks (5 x 7 rows and a last one of 1 row, each padded to the compiled batch of 8
    # rows, engine.padded_batch) and confirmation batches with other substep counts (mu2 = 1e5
    # and 4e6 rows): one lowering and one compilation (a persistent-cache hit or not) for the
    # whole sweep.
    assert len(compiles) == 1, compiles
    assert len(finished) == 1, finished
    assert E.padded_batch(REF_CHUNK, 1, 8) == 8
    assert "[8,2]" in compiles[0]                              # (batch, n_axes) swept values
    r = ref.arrays
    assert r["confirmed"].sum() > 0 and set(np.unique(r["substeps"])) > {1}
    # padded rows never appear: the dataset has exactly the grid, the last chunk file the
    # remaining row, and the chunk files cover 0..35 once.
    ds = ref.ds
    assert ds.attrs["n_runs"] == N_REF and ds.attrs["complete"] == 1
    assert ds["status"].shape == (3, 3, 4)
    files = chunk_files(ref.out)
    assert len(files) == 6 and files[-1].name == "chunk_000000035_000000036.npz"
    with np.load(files[-1]) as z:
        assert all(z[k].shape == (1,) for k in RESULT_FIELDS) and z["idx"].tolist() == [35]
    assert np.array_equal(covered_idx(ref.out), np.arange(N_REF))
    assert sum(json.loads(ds.attrs["status_counts"]).values()) == N_REF


# ------------------------------------------------------------------------------ B12

#: B12 fault rows (mu1, mu2) and the status each must get. h = dt = 2 ms, 1 substep.
FAULTS = {
    # NaN gain: bad data, contained, never confirmed
    (np.nan, 1000.0): Status.NONFINITE_INPUT,
    (10.0, np.inf): Status.NONFINITE_INPUT,
    # destabilising observer gain: s^2 - 20 s + 1000 has Re(lambda) = +10 /s at every h
    (-20.0, 1000.0): Status.DIVERGED,
    # stable controller, step too large: h sqrt(mu2) = 4 > 2.83 (RK4 limit on the imaginary
    # axis) -> blow-up at h, bounded at both finer steps: INTEGRATOR_UNSTABLE, never DIVERGED
    (30.0, 4.0e6): Status.INTEGRATOR_UNSTABLE,
    # B8's overdamped case (mu1, mu2, dt) = (2000, 1e4, 2e-3): h mu1 = 4 > 2.79
    (2000.0, 1.0e4): Status.INTEGRATOR_UNSTABLE,
    # h rho = 2.75: inside RK4's stability region, outside its accuracy regime; peak ||s_c||
    # changes by more than METRIC_RTOL = 1 % at the finer steps
    (30.0, 1.5e6): Status.UNDER_RESOLVED,
    # blows up at h and would need > MAX_CONFIRM_SUBSTEPS to confirm: UNDECIDED, not DIVERGED
    (30.0, 1.0e12): Status.UNDECIDED,
}
CLEAN = [(10.0, 1000.0), (31.6, 1.0e5), (100.0, 1000.0), (10.0, 1.0e5), (100.0, 1.0e5),
         (31.6, 1000.0), (56.0, 3000.0)]


def test_b12_containment_of_injected_faults():
    cfg = S.load_sweep_config(SWEEP)
    ei = engine_inputs(cfg)
    b = ei.built
    prog = make_chunk_program(b, ei.pattern, ei.paths, cfg.initial, ei.key, ei.rho_fric,
                              REF_CHUNK)
    faults = list(FAULTS.items())
    # two chunks of 7 rows: faults at fixed positions, clean rows elsewhere
    n = 2 * REF_CHUNK
    fault_pos = [1, 3, 5, 6, 7, 9, 12]
    vals = np.array([CLEAN[k % len(CLEAN)] for k in range(n)], float)
    clean_vals = vals.copy()
    for pos, (v, _) in zip(fault_pos, faults):
        vals[pos] = v
    c = (np.arange(n) % S.n_ic(cfg)).astype(np.int32)

    def run(V):
        outs = [compute_chunk(prog, V[s:s + REF_CHUNK], c[s:s + REF_CHUNK], b.substeps, b.dt,
                              b.dtype) for s in range(0, n, REF_CHUNK)]
        return {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}

    dirty, clean = run(vals), run(clean_vals)
    is_fault = np.zeros(n, bool)
    is_fault[fault_pos] = True
    # (ii) each injected row gets its code (docs/status.md, "Finer-step confirmation: rule v2")
    got = [(k, Status(int(dirty["status"][p])).name) for p, (k, _) in zip(fault_pos, faults)]
    want = [(k, st.name) for k, st in faults]
    assert got == want, got
    for pos, (_, st) in zip(fault_pos, faults):
        t_fail = dirty["t_fail"][pos]
        if st == Status.DIVERGED:
            assert 0 < t_fail < cfg.base.simulation.T           # when it blew up (h1/2 run)
        if st == Status.NONFINITE_INPUT:
            assert dirty["confirmed"][pos] == 0                # bad data is never rerun
        if st in (Status.INTEGRATOR_UNSTABLE, Status.UNDER_RESOLVED):
            assert dirty["confirmed"][pos] == 1 and np.isinf(t_fail)  # h1/2 run is bounded
    # (ii) the clean rows are not flagged as anything bad (at this short horizon the slow
    # mu1 = 10 rows are still converging) ...
    assert np.all(np.isin(clean["status"], (Status.CONVERGED, Status.BOUNDED,
                                            Status.STILL_CONVERGING)))
    # (i) ... and every other row is bitwise identical to the clean batch (shared chunks and
    # shared confirmation batches included)
    for k in list(RESULT_FIELDS) + ["rho"]:
        a, bb = dirty[k][~is_fault], clean[k][~is_fault]
        assert a.tobytes() == bb.tobytes(), k
    # padded rows are never returned
    assert all(len(v) == n for v in dirty.values())


# ------------------------------------------------------------------------------ C3 / E4

def test_c3_kill9_twice_then_resume_bitwise(kill_ref, tmp_path):
    rng = random.Random(20260213)
    out = tmp_path / "out"
    done_after = []
    for _ in range(2):
        n0 = len(chunk_files(out))
        p = subprocess.Popen(sub_cmd(out), env=sub_env(1), cwd=ROOT, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
        try:
            # A random moment inside the chunk after the next one: a fraction of the measured
            # chunk period (a fixed delay outlasted all the remaining chunks on a fast machine,
            # whose 7-row chunks take ~27 ms), so on any machine chunks remain when it lands.
            assert wait_for_new_chunk(p, out, n0), p.communicate()[1][-2000:]
            t1 = time.monotonic()
            assert wait_for_new_chunk(p, out, n0 + 1), p.communicate()[1][-2000:]
            time.sleep(rng.uniform(0.0, 0.9 * (time.monotonic() - t1)))
            p.kill()
        finally:
            p.communicate(timeout=60)
        assert p.returncode == -signal.SIGKILL     # it was still running
        done_after.append(len(covered_idx(out)))
    assert 0 < done_after[0] < N_KILL               # the first kill landed between chunks
    assert not (out / "results.nc").exists()
    p = subprocess.run(sub_cmd(out), env=sub_env(1), cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    # no chunk lost or duplicated; verified chunks never recomputed
    assert np.array_equal(covered_idx(out), np.arange(N_KILL))
    ev = chunk_events(out)
    assert len(ev) == len(set(ev)) and len(ev) <= N_KILL_CHUNKS, ev
    with SweepStore(out, json.loads((out / "config.json").read_text())["sweep_id"],
                    N_KILL_CHUNKS, SUB_CHUNK, N_KILL).open_readonly() as st:
        assert st.complete and not st.corrupt
        flat = st.load_all()
    assert not [f for f in out.rglob("*") if ".tmp" in f.name]
    # bitwise equal to the uninterrupted run (same layout: 1 device, chunk 7)
    assert_bitwise(per_run(out), kill_ref)
    assert_bitwise({k: flat[k] for k in RESULT_FIELDS}, kill_ref)


# ------------------------------------------------------------------------------ C1 / C2

def _interrupt_after_a_new_chunk(out, sig):
    """Start a KILL-variant run, send ``sig`` once a new chunk file appears; (exit code, stderr,
    seconds from the signal to the exit)."""
    n0 = len(chunk_files(out))
    p = subprocess.Popen(sub_cmd(out), env=sub_env(1), cwd=ROOT, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for_new_chunk(p, out, n0), "the run ended before a new chunk appeared"
        t0 = time.time()
        p.send_signal(sig)
        _, err = p.communicate(timeout=60)
        return p.returncode, err, time.time() - t0
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()


def test_c1_c2_sigint_then_sigterm_then_resume(kill_ref, tmp_path):
    """SIGINT (130), then a resumed run SIGTERMed (143), then a run to completion."""
    out = tmp_path / "out"
    done = [0]
    for sig, code in ((signal.SIGINT, 130), (signal.SIGTERM, 143)):
        rc, err, dt = _interrupt_after_a_new_chunk(out, sig)
        assert rc == code, err[-3000:]
        # the stop waits for the chunk in flight only (~0.3 s here; the bound is CI slack)
        assert dt < 10
        assert "interrupted after the chunk in flight" in err
        assert f"Resume with: jaxsync sweep {SWEEP} " in err
        n = len(covered_idx(out))
        assert done[-1] < n < N_KILL                              # progress, and it stopped
        done.append(n)
        assert not (out / "results.nc").exists()
        assert not [f for f in out.rglob("*") if ".tmp" in f.name]   # no partial chunk
        assert [r["event"] for r in read_manifest(out / "manifest.jsonl")][-1] == "close"
    # resume in-process (same executable as the subprocesses): completes, bitwise equal to
    # the uninterrupted run (E4)
    rc, _, err = run_cli(SWEEP, *KILL_OV, "-o", out, "--chunk-size", SUB_CHUNK, "--no-plot")
    assert rc == 0, err
    assert f"{N_KILL_CHUNKS - done[-1] // SUB_CHUNK} of {N_KILL_CHUNKS} chunks" in err
    assert np.array_equal(covered_idx(out), np.arange(N_KILL))
    ev = chunk_events(out)
    assert len(ev) == len(set(ev)) == N_KILL_CHUNKS              # nothing computed twice
    assert_bitwise(per_run(out), kill_ref)


#: moments [s after the start] of the early-signal test: during the config loading and the
#: first imports, during jax's import and set-up, and at the engine's build / first compile.
#: Not earlier than 0.3 s: before the interpreter has run jaxsync.cli.main (~0.1 s on a loaded
#: CI machine) no handler of ours can exist.
EARLY_SIGNAL_TIMES = (0.3, 0.8, 1.5)


def _signal_run(out, schedule, timeout=120):
    """Start the KILL-variant sweep in a subprocess and send ``schedule`` = [(when, signal)]:
    ``when`` a number of seconds after the previous event (the start, or the signal before),
    "running" (the engine printed its start line) or "chunk" (its first chunk file exists).
    Returns (exit code, stderr)."""
    import threading
    p = subprocess.Popen(sub_cmd(out), env=sub_env(1), cwd=ROOT, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True)
    lines, started = [], threading.Event()

    def reader():
        for line in p.stderr:
            lines.append(line)
            if "chunks to compute" in line:
                started.set()
    th = threading.Thread(target=reader, daemon=True)
    th.start()
    t_prev = time.monotonic()
    try:
        for when, sig in schedule:
            if when == "running":
                started.wait(timeout)
            elif when == "chunk":
                deadline = time.monotonic() + timeout
                while not chunk_files(out) and p.poll() is None and time.monotonic() < deadline:
                    time.sleep(0.005)
            else:
                time.sleep(max(0.0, t_prev + when - time.monotonic()))
            if p.poll() is None:
                p.send_signal(sig)
            t_prev = time.monotonic()
        p.wait(timeout=timeout)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    th.join(10)
    return p.returncode, "".join(lines)


def _assert_interrupted(rc, err, out, code):
    assert rc == code, err[-3000:]
    assert "Traceback" not in err and "Exception ignored" not in err, err[-3000:]
    said = [ln for ln in err.splitlines() if "interrupted" in ln]
    assert len(said) == 1, err[-3000:]
    if out.is_dir():     # the folder exists: the one line says how to resume
        assert f"Resume with: jaxsync sweep {SWEEP} " in said[0], said[0]
    assert not [f for f in out.rglob("*") if ".tmp" in f.name] if out.is_dir() else True


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_early_signal_any_time_exits_with_one_line(tmp_path, sig, code):
    """SIGINT/SIGTERM in the first seconds (imports, jax set-up, build, compile): always
    130/143 and one line, with the resume command once the folder exists (it used to be a
    silent kill, an ignored KeyboardInterrupt or no resume command)."""
    for i, t in enumerate(EARLY_SIGNAL_TIMES):
        out = tmp_path / f"out{i}"
        rc, err = _signal_run(out, [(t, sig)])
        _assert_interrupted(rc, err, out, code)


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_double_signal_gives_the_resume_command(tmp_path, sig, code):
    """A second signal stops at once; the resume command is printed for both signals (a
    second SIGINT said only "interrupted", a second SIGTERM nothing at all). Twice: the second
    signal inside the chunk after the first one (~0.3 s each), and just after the engine's
    graceful stop (during the process's exit)."""
    out = tmp_path / "out"
    for first in ("chunk", "running"):
        rc, err = _signal_run(out, [(first, sig), (0.05, sig)])
        _assert_interrupted(rc, err, out, code)
        assert out.is_dir()
    # and the folder resumes to the full, bitwise-equal sweep
    rc, _, err = run_cli(SWEEP, *KILL_OV, "-o", out, "--chunk-size", SUB_CHUNK, "--no-plot")
    assert rc == 0, err


def test_unresolvable_gain_in_a_sweep_is_contained(tmp_path):
    """mu2 = 1e50 (rho ~ 1e25) used to raise OverflowError in compute_chunk (2^75 confirmation
    substeps into an int64): now every run is labelled, none CONVERGED, exit 0."""
    out = tmp_path / "out"
    rc, _, err = run_cli(SWEEP, "axes.gains.mu2={list: [1.0e+50]}", "-o", out, "--chunk-size",
                         REF_CHUNK, "--no-plot")
    assert rc == 0, err
    a = per_run(out)
    assert np.all(np.isin(a["status"], (Status.UNDECIDED, Status.UNDER_RESOLVED))), a["status"]
    assert np.all(a["confirmed"] == 0) and np.all(a["h_rho"] > 1e10)


# ------------------------------------------------------------------------------ C4

def test_c4_flipped_byte_detected_and_recomputed(ref, tmp_path, caplog):
    out = tmp_path / "out"
    shutil.copytree(ref.out, out)
    victim = out / "chunks" / "chunk_000000007_000000014.npz"
    # Flip a byte inside the peak_s_c payload (a flip in a zip header field zipfile ignores,
    # e.g. a member's local mod date, leaves the data intact: test_store covers that case).
    data = bytearray(victim.read_bytes())
    with np.load(victim) as z:
        payload = z["peak_s_c"].tobytes()
    off = bytes(data).find(payload)
    assert off > 0 and bytes(data).count(payload) == 1
    data[off + len(payload) // 2] ^= 0x5A
    victim.write_bytes(bytes(data))
    (out / "results.nc").unlink()
    caplog.set_level(logging.INFO, logger="jaxsync")
    rc, _, err = run_cli(SWEEP, "-o", out, "--no-plot")          # engine.chunk_size = 7
    assert rc == 0, err
    assert "1 of 6 chunks to compute" in err
    assert any("corrupt chunk file" in r.getMessage() and victim.name in r.getMessage()
               and r.levelno == logging.WARNING for r in caplog.records)
    assert any(r.getMessage() == "chunks_computed=1" for r in caplog.records)
    assert [f.name.split(".npz")[0] for f in (out / ".corrupt").iterdir()] == [victim.stem]
    assert any(r.get("event") == "corrupt" for r in read_manifest(out / "manifest.jsonl"))
    assert_bitwise(per_run(out), ref.arrays)


# ------------------------------------------------------------------------------ C9

HOLDER = r"""
import json, sys, time
from pathlib import Path
from jaxsync.sweep.store import SweepStore
out = Path(sys.argv[1])
cfg = json.loads((out / "config.json").read_text())
n, cs = cfg["n_total"], int(sys.argv[2])
st = SweepStore(out, cfg["sweep_id"], -(-n // cs), cs, n)
st.open((out / "resolved_config.yaml").read_text(), cfg["config"], {"holder": True})
print("HOLDING", flush=True)
time.sleep(300)
"""


def test_c9_second_run_on_locked_folder_exits_75(ref, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(ref.out, out)
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(out), str(REF_CHUNK)],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline().strip() == "HOLDING", holder.stderr.read()
        rc, _, err = run_cli(SWEEP, "-o", out, "--no-plot")
        assert rc == 75, err
        line = err.strip()
        assert "\n" not in line and "Traceback" not in line
        assert f"locked by pid {holder.pid}" in line and "since" in line
    finally:
        holder.kill()
        holder.communicate(timeout=30)
    # kill -9 of the holder frees the flock: the rerun assembles the finished sweep
    (out / "results.nc").unlink()
    rc, _, err = run_cli(SWEEP, "-o", out, "--no-plot")
    assert rc == 0, err
    assert "0 of 6 chunks to compute" in err
    assert_bitwise(per_run(out), ref.arrays)


# ------------------------------------------------------------------------------ C7 changed config

def test_changed_axis_refused_with_diff_then_overwrite(ref, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(ref.out, out)
    new_axis = "axes.gains.mu1={list: [10, 20]}"
    rc, _, err = run_cli(SWEEP, new_axis, "-o", out, "--no-plot")
    assert rc == 2, err
    line = err.strip()
    assert "\n" not in line and line.startswith("jaxsync: error:")
    assert "changed: axes:" in line and '"gains.mu1"' in line and "20.0" in line, line
    assert "--overwrite" in line
    assert_bitwise(per_run(out), ref.arrays)                    # untouched
    rc, _, err = run_cli(SWEEP, new_axis, "-o", out, "--no-plot", "--overwrite")
    assert rc == 0, err
    assert len(list(out.glob(".trash-*"))) == 1
    ds = open_results(out / "results.nc")
    assert ds["mu1"].values.tolist() == [10.0, 20.0] and ds.attrs["n_runs"] == 24
    # a gain set's results do not depend on the grid around it: the mu1 = 10 rows are
    # bitwise those of the reference (same gains, ICs, compiled program)
    for k in RESULT_FIELDS:
        assert ds[k].values[0].tobytes() == ref.ds[k].values[0].tobytes(), k


def test_sweep_level_statuses_and_counts(ref):
    """B10 (c) / B12 at sweep level: mu2 = 4e6 at h = 2 ms is a stable controller with too
    large a step (h sqrt(mu2) = 4 > 2.83) -> INTEGRATOR_UNSTABLE in every row, never DIVERGED;
    the other rows are CONVERGED, or (the slow mu1 = 10 row at this short horizon) still
    converging; the status counts are reported."""
    st = ref.ds["status"].values                                 # (mu1, mu2, ic)
    assert np.all(st[:, 2, :] == Status.INTEGRATOR_UNSTABLE), st
    assert np.all(ref.ds["confirmed"].values[:, 2, :] == 1)
    assert np.all(np.isin(st[:, :2, :], (Status.CONVERGED, Status.STILL_CONVERGING)))
    assert {Status.CONVERGED, Status.STILL_CONVERGING} <= set(np.unique(st[:, :2, :]).tolist())
    counts = json.loads(ref.ds.attrs["status_counts"])
    names, n = np.unique(st, return_counts=True)
    assert counts == {Status(int(k)).name: int(v) for k, v in zip(names, n)}
    prov = json.loads((ref.out / "provenance.json").read_text())
    assert prov["status_counts"] == counts


# ------------------------------------------------------------------------------ A: bad sweep files

BAD_FILE = f"""\
name: bad
base: {BASE}
set:
  simulation.T: 1.0
axes:
  gains.mu1: {{geomspace: [10, 100, 3]}}
  gains.K_q: {{list: [1, 2]}}
"""


@pytest.mark.parametrize("overrides,pattern", [
    (["axes.gains.mu3.list=[1,2]"], r"axes\.gains\.mu3.*unknown sweep axis"),
    (["axes.gains.mu1.geomspace=[10,100,0]"], r"axis gains\.mu1 has 0 points"),
    (["combine=zip", "axes.gains.mu1.list=[10,20]"],
     r"combine: zip needs axes of the same length.*gains\.mu1 has 2.*gains\.mu2 has 3"),
])
def test_cli_bad_sweep_overrides_exit_2_one_line(tmp_path, overrides, pattern):
    out = tmp_path / "out"
    rc, so, err = run_cli(SWEEP, *overrides, "-o", out, "--no-plot")
    assert rc == 2
    line = err.strip()
    assert "\n" not in line and "Traceback" not in line and line.startswith("jaxsync: error:")
    assert re.search(pattern, line), line
    assert not out.exists()                                     # refused before any output


@pytest.mark.parametrize("opts,pattern", [
    (["--coordinator", "localhost:1"], r"--coordinator, --num-processes and --process-id go together"),
    (["--coordinator", "localhost:1", "--num-processes", "2", "--process-id", "2"],
     r"--process-id 2 is not in 0\.\.1"),
    (["--coordinator", "localhost", "--num-processes", "2", "--process-id", "1"],
     r"--coordinator 'localhost' is not HOST:PORT"),
    # a worker whose coordinator is not there: a one-line error, not JAX's C++ abort
    (["--coordinator", "localhost:1", "--num-processes", "2", "--process-id", "1",
      "--init-timeout", "1"], r"localhost:1: not reachable within 1 s.*is process 0 running"),
])
def test_cli_bad_multihost_options_exit_2_one_line(tmp_path, opts, pattern):
    out = tmp_path / "out"
    rc, _, err = run_cli(SWEEP, "-o", out, "--no-plot", *opts)
    line = err.strip()
    assert rc == 2 and "\n" not in line and re.search(pattern, line), line
    assert not chunk_files(out) and not (out / "config.json").exists()


def test_cli_bad_sweep_file_names_key_and_line(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text(BAD_FILE)
    rc, _, err = run_cli(f, "-o", tmp_path / "out", "--no-plot")
    assert rc == 2
    line = err.strip()
    assert "\n" not in line
    assert re.search(r"bad\.yaml:7.*axes\.gains\.K_q.*unknown sweep axis.*did you mean "
                     r"gains\.K_p", line), line
