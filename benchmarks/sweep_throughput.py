"""Benchmark: sweep throughput of the two-Pelican observer loop (5 s at 1 ms = 5000 RK4 steps).

Trajectory-steps per second (= trajectories x 5000 / run seconds) at batch 1, 10, 100, 1000
and 10 000 (the batch-efficiency curve), float64 and float32, side by side in one run:

- jaxsync engine kernel: ``jaxsync.sweep.engine.make_chunk_program`` + ``_call`` + ``_rates``,
  the sweep's production path (jit(shard_map(vmap(element))): per element the IC sampler,
  ``simulate`` (the component kernel) with its online metrics, the result fields copied to the
  host; and the per-row closed-loop rate program (jacfwd + spectral radius)), on the quickstart-like problem built from
  ``configs/pelican_pair.yaml`` with friction off (T = 5 s, dt = 1 ms, 1 substep, mu2 swept per
  element); rule-v2 confirmation runs are not part of it. Run with one host device per core
  (what ``jaxsync sweep`` sets on CPU: ``--xla_force_host_platform_device_count``) and with 1
  device, under jaxsync's XLA loop options (``jaxsync.runtime.LOOP_FLAGS``, unless XLA_FLAGS
  sets them); at most 1000 trajectories per device call (larger batches are chunked).
- the realistic loops (``REALISTIC``), the same production path at the same batches, T, dt, mu2
  axis and IC family, on the CLI device count, float64 (``--realistic-float32``: also float32):
  ``jaxsync_friction``: ``configs/pelican_pair.yaml`` as shipped, its friction (3) on and
  compensated (47), at the RK4 substeps per dt that ``engine.substeps: auto`` gives
  (``engine.sweep_inputs``: stiff friction needs several); ``jaxsync_sampled``: the sampled-data
  loop of docs/sampled.md with the keys of ``sweeps/noise_band.yaml`` (Ts = 1 ms, Euler observer,
  encoder noise 5e-5 rad, 65536 counts/rev, |tau| <= 50 / 15 N m, friction and (47) on), the
  plant by ROS2 at its ``auto`` steps per sample. Their rows give trajectory-steps/s at dt (as
  every row) and substeps/s (= trajectory-steps/s x substeps, the integrator's own steps), the
  substep count and integrator, and a table of their own beside the main one.
- scipy ``solve_ivp`` loop (RK45, rtol 1e-8, atol 1e-10) on the NumPy reference field, one
  trajectory after another, float64 only, at batch 1 and 100; capped by time (the number of
  trajectories actually run is reported; nothing is extrapolated).
- vectorised NumPy RK4 (``benchmarks/numpy_reference.rk4`` batched), float64 only (the
  reference promotes to float64), capped by time at the largest batch (the batch actually
  run is reported).
- diffrax ``diffeqsolve`` with classical RK4 (diffrax has no RK4 class: the classical Butcher
  tableau as an ``AbstractERK``), ``ConstantStepSize``, ``SaveAt(t1=True)``, under
  jit(vmap) over the whole batch, on ``jaxsync.closed_loop.estimated_state_field``; 1 device.
- the C loop ``benchmarks/c_loop.c``, built here with ``gcc -O3 -march=native -fopenmp`` into
  a temporary folder, 1 and 2 OpenMP threads; checked against numpy_reference first.
- the C ceiling, beside it (``C_BUILDS``): the same ``c_loop.c`` built with ``-ffast-math`` and
  glibc's vector libm ("C loop fast-math"), and ``benchmarks/c_loop_simd.c``, the same loop in
  structure-of-arrays form vectorised over blocks of trajectories ("C SIMD SoA"); each with its
  accuracy (relative deviation of the final states from numpy_reference and from the plain
  float64 build over the whole largest batch).

Every Python measurement runs in its own subprocess (one per implementation, precision and
device count; batches in increasing order): peak memory is that process's peak RSS (VmHWM;
ru_maxrss of a forked child would count the parent's pages) after the measurement, so it
includes the interpreter, jax and the compiled programs (the value after setup is reported
too); the C loop reports its own VmHWM. Compile time (AOT ``.lower().compile()``, or gcc) is reported
apart from the run time. Load average and the CPU time other processes used during each
measurement (/proc/stat minus our own) are recorded: the machine may be shared.

    python benchmarks/sweep_throughput.py [--quick] [--one-device-all] [--out FILE.json]

--quick: batches 1, 100, 1000 only (about 5-8 minutes); the full run, every row at batches 1 to
10 000, took 58 minutes on a 2-core AMD guest (2026-12-21, benchmarks/README.md), 11 of them the
friction row at batch 10 000 (13 RK4 substeps per dt). --one-device-all: also the 1-device
engine at batch 10 000 (+4 min).
--only C: the three C builds alone (a few minutes), written to benchmarks/results/c_ceiling.json.
--only jaxsync_friction,jaxsync_sampled: the realistic loops alone (the C build and its check
against numpy_reference still run first).
Prints a table and writes benchmarks/results/sweep_throughput.json.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

T, DT, N_STEPS = 5.0, 1e-3, 5000
BATCHES_FULL = (1, 10, 100, 1000, 10000)
BATCHES_QUICK = (1, 100, 1000)
SCIPY_BATCHES = (1, 100)
ENGINE_PER_DEVICE = 1000     # trajectories per device per call (larger batches are chunked):
#                              the issue's measured sweet spot for the per-device working set
MU1, KP, KD = 50.25, 10.0, 1.0
CFLAGS = ["-O3", "-march=native", "-fopenmp"]
#: trajectories per block of c_loop_simd.c (its -DW): two 256-bit vectors of float, four of double
SIMD_W = 16
#: the three C builds, measured side by side: impl -> (source, flags, libraries).
#: C: scalar, libm, no fast-math (the original reference row). C_fastmath: the same source with
#: -ffast-math and glibc's vector libm. C_simd: the structure-of-arrays source, vectorised over
#: blocks of SIMD_W trajectories; -mprefer-vector-width=256 because GCC tunes -march=native on
#: this machine (detected as znver1) for 128-bit vectors (see c_loop_simd.c).
C_BUILDS = {
    "C": ("c_loop.c", CFLAGS, ["-lm"]),
    "C_fastmath": ("c_loop.c", ["-O3", "-march=native", "-ffast-math", "-fopenmp"],
                   ["-lmvec", "-lm"]),
    "C_simd": ("c_loop_simd.c", ["-O3", "-march=native", "-mprefer-vector-width=256",
                                 "-ffast-math", "-fopenmp", f"-DW={SIMD_W}"], ["-lmvec", "-lm"]),
}
#: max |C - numpy_reference| of the plain -O3 float64 build (3 trajectories at T): the run stops
#: above it (the two implement the same RK4 on the same equations; their initial states agree to
#: a few ulps, see c_loop_simd.c's ic(), and the loop contracts, so only rounding differs)
C_F64_ABS_TOL = 1e-9
#: max relative deviation (max |C - ref| / max |ref|) of the fast-math float64 builds from
#: numpy_reference (3 trajectories) and from the plain float64 build (the whole largest batch): -ffast-math reassociates and uses libmvec's sin/cos (within 4 ulp),
#: rounding-level changes that the converging loop does not amplify; the run stops above it
C_FAST_F64_REL_TOL = 1e-9
#: repeat a measurement (median) when one run is shorter than this [s]
SHORT_RUN_S = 2.0

# ------------------------------------------------------------------ deterministic batch
#: ic() of c_loop.c (and c_loop_simd.c) in NumPy: the same initial states to a few ulps, not
#: bitwise (gcc contracts 0.5 + (i + 1) a into one fused multiply-add under -march=native; NumPy
#: rounds the product first): relative differences up to 3e-11 over the first 20 000 trajectories
_PRIMES = np.array([2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53, 59], float)
_FRAC = np.sqrt(_PRIMES) - np.floor(np.sqrt(_PRIMES))


def batch_ics(idx):
    """Initial states (N, 4, 2, 2) (q, q_dot, q_hat, v_hat) and mu2 (N,) of trajectories idx."""
    x = 0.5 + (np.asarray(idx, np.float64)[:, None] + 1.0) * _FRAC
    u = x - np.floor(x)
    xi = np.repeat([0.4, 0.5, 0.1, 2.0], 4) * (2.0 * u[:, :16] - 1.0)
    e, ed, qt, z = xi[:, 0:4], xi[:, 4:8], xi[:, 8:12], xi[:, 12:16]
    y0 = np.concatenate([e, ed, e - qt, ed - z], axis=1).reshape(-1, 4, 2, 2)
    return y0, 3000.0 + 7000.0 * u[:, 16]


def np_par(mu2):
    import numpy_reference as R
    K = np.ones((2, 2, 2))
    K[0, 0] = K[1, 1] = 0.0
    return dict(th=R.pelican_theta(), Kp=np.full(2, KP), Kd=np.full(2, KD), mu1=MU1,
                mu2=np.asarray(mu2, float), K=K, fc=0.0,
                F={k: np.zeros(2) for k in ("B_v", "B_f1", "w1", "B_f2", "w2")})


def reference_finals(idx):
    """numpy_reference.rk4 final states (N, 16) of trajectories idx, float64."""
    import numpy_reference as R
    y0, mu2 = batch_ics(idx)
    return R.rk4(y0, np_par(mu2), DT, N_STEPS).reshape(len(idx), 16)


# ------------------------------------------------------------------ machine load
def _cpu_busy_s():
    """Busy CPU seconds of the whole machine so far (/proc/stat), or nan."""
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
        return (v[0] + v[1] + v[2] + v[5] + v[6] + (v[7] if len(v) > 7 else 0)) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def _self_cpu_s():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


class Meter:
    """Wall time, own CPU time, other processes' CPU time and load average of one measurement."""

    def __init__(self, own_cpu=_self_cpu_s):
        self.own_cpu = own_cpu

    def __enter__(self):
        self.load0 = os.getloadavg()[0]
        self.busy0, self.cpu0 = _cpu_busy_s(), self.own_cpu()
        self.t0 = time.perf_counter()
        return self

    def stop(self, own_cpu_s=None):
        self.wall = time.perf_counter() - self.t0
        own = (self.own_cpu() - self.cpu0) if own_cpu_s is None else own_cpu_s
        busy = _cpu_busy_s() - self.busy0
        self.cpu_s = own
        self.cpu_util = own / self.wall if self.wall > 0 else float("nan")
        self.others_cores = max(0.0, (busy - own) / self.wall) if self.wall > 0 else float("nan")
        self.load = max(self.load0, os.getloadavg()[0])
        return self

    def __exit__(self, *exc):
        if not hasattr(self, "wall"):
            self.stop()
        return False

    def fields(self, n_traj=None):
        d = dict(cpu_util=self.cpu_util, others_cores=self.others_cores, load1=self.load)
        if n_traj:   # load-robust view: trajectory-steps per CPU-second of our own process
            d["steps_per_cpu_s"] = n_traj * N_STEPS / self.cpu_s if self.cpu_s > 0 else float("nan")
        return d


def _maxrss_mb():
    """Peak resident memory of this process [MB]: VmHWM (per address space; ru_maxrss of a
    forked child would include the parent's memory at fork time), else ru_maxrss."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _emit(rec):
    print("RESULT " + json.dumps(rec), flush=True)


def _timed(fn, min_s=SHORT_RUN_S, max_reps=3):
    """Run fn() once (more, median, when short); returns (run_s, [all], meter of the last)."""
    times, m = [], None
    while True:
        with Meter() as m:
            out = fn()
            m.stop()
        times.append(m.wall)
        if m.wall >= min_s or len(times) >= max_reps:
            return float(np.median(times)), times, m, out


# ------------------------------------------------------------------ workers (subprocesses)
def worker_numpy(a):
    import numpy_reference as R
    rss0 = _maxrss_mb()
    for B in a.batches:
        run_b = B
        if B > 100:   # time cap: a 50-step probe at the full batch predicts the run time
            y0, mu2 = batch_ics(range(B))
            t0 = time.perf_counter()
            R.rk4(y0, np_par(mu2), DT, 50)
            predicted = (time.perf_counter() - t0) * N_STEPS / 50
            if predicted > a.cap_s:
                run_b = min(B, max(100, int(0.85 * B * a.cap_s / predicted) // 100 * 100))
        y0, mu2 = batch_ics(range(run_b))
        par = np_par(mu2)
        run_s, times, m, _ = _timed(lambda: R.rk4(y0, par, DT, N_STEPS))
        traj_rate = run_b / run_s
        _emit(dict(impl="numpy", dtype="float64", devices=1, batch=B, run_batch=run_b,
                   computed=run_b, compile_s=0.0, run_s=run_s, runs=times,
                   steps_per_s=run_b * N_STEPS / run_s, rss_mb=_maxrss_mb(), rss_setup_mb=rss0,
                   **m.fields(run_b)))


def worker_scipy(a):
    from scipy.integrate import solve_ivp
    import numpy_reference as R
    rss0 = _maxrss_mb()
    for B in a.batches:
        y0, mu2 = batch_ics(range(B))
        finals, nfev = [], []
        with Meter() as m:
            for i in range(B):
                par = np_par(mu2[i])
                f = lambda t, v, par=par: R.field(t, v.reshape(4, 2, 2), par).ravel()
                sol = solve_ivp(f, (0.0, T), y0[i].ravel(), method="RK45", rtol=1e-8, atol=1e-10)
                finals.append(sol.y[:, -1])
                nfev.append(sol.nfev)
                if time.perf_counter() - m.t0 > a.cap_s:
                    break
            m.stop()
        n = len(finals)
        _emit(dict(impl="scipy", dtype="float64", devices=1, batch=B, run_batch=n, computed=n,
                   compile_s=0.0, run_s=m.wall, runs=[m.wall],
                   steps_per_s=n * N_STEPS / m.wall, rss_mb=_maxrss_mb(), rss_setup_mb=rss0,
                   nfev_mean=float(np.mean(nfev)), finals=[list(map(float, v)) for v in finals[:3]],
                   **m.fields(n)))


def _jax_setup(devices):
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split()
             if "xla_force_host_platform_device_count" not in f]
    flags.append(f"--xla_force_host_platform_device_count={devices}")
    # the loop options every jaxsync command runs with (unless XLA_FLAGS sets them itself)
    from jaxsync.runtime import with_loop_flags
    os.environ["XLA_FLAGS"] = with_loop_flags(" ".join(flags))
    import jax
    jax.config.update("jax_enable_x64", True)   # as the CLI; float32 runs use float32 arrays
    return jax


def _build_problem(precision):
    """The quickstart-like problem: configs/pelican_pair.yaml, friction off, T 5 s, dt 1 ms,
    1 substep, mu2 the swept axis, IC family full (radius 0.5, seed 0)."""
    from jaxsync.build import build
    from jaxsync.sweep import spec as S
    raw = dict(name="sweep_throughput", base="configs/pelican_pair.yaml",
               set={"simulation.T": T, "simulation.dt": DT, "robots.friction": None,
                    "simulation.precision": precision, "simulation.substeps": 1},
               axes={"gains.mu2": {"linspace": [3000.0, 10000.0, 16]}},
               initial=dict(family="full", radii=[0.5], count=max(BATCHES_FULL), seed=0),
               engine=dict(chunk_size=ENGINE_PER_DEVICE, substeps=1))
    cfg = S.sweep_from_mapping(raw, base_dir=str(ROOT))
    return cfg, build(cfg.base)


def _engine_batches(jax, cfg, built, substeps, batches):
    """The engine's production path at each batch B, shared by the jaxsync workers: the chunk
    program for min(B, ENGINE_PER_DEVICE per device) rows (AOT-compiled once per compiled
    shape, with the per-row rate program compiled by a first call and counted with it), then
    the timed run over the batch's chunks (_call + _rates, as compute_chunk). Yields per batch
    a dict: B, C (compiled rows per call), n_calls, compile_s, reused (compiled for an earlier
    batch), run_s, times, m (the _timed measurement), status and rho of the B rows."""
    import jax.numpy as jnp
    from jaxsync.sweep import spec as S
    from jaxsync.sweep.engine import _call, _pad, _rates, make_chunk_program

    paths = ("gains.mu2",)
    root_key = S.ic_root_key(cfg.initial)
    nd = len(jax.devices())
    progs = {}
    for B in batches:
        prog = make_chunk_program(built, built.pattern, paths, cfg.initial, root_key,
                                  built.rho_fric, min(B, ENGINE_PER_DEVICE * nd))
        C = prog.chunk_size
        if C not in progs:   # AOT compile (its executable serves the later jit calls)
            args = jax.device_put((jnp.zeros((C, 1), built.dtype), jnp.zeros((C,), jnp.int32)),
                                  prog.sharding)
            sub = jax.device_put(jnp.asarray(substeps, jnp.int32), prog.replicated)
            t0 = time.perf_counter()
            prog.fn.lower(*args, sub, prog.consts).compile()
            # the per-row rate program (rho, compute_chunk's second call): compiled by a
            # first call, counted with the compile time
            _rates(prog, np.full((C, 1), 5000.0), np.zeros(C, np.int32), built.dtype)
            prog.compile_s, prog.batch_first = time.perf_counter() - t0, B
            progs[C] = prog
            if C * built.n_steps * substeps < 2e6:   # a short program: one untimed warm-up call
                _call(prog, np.full((C, 1), 5000.0), np.zeros(C, np.int32), substeps,
                      built.dtype)
        prog = progs[C]
        _, mu2 = batch_ics(range(B))
        cidx = np.arange(B, dtype=np.int32)

        def run():
            status, rho = [], []
            for s0 in range(0, B, C):
                v, c = mu2[s0:s0 + C, None], cidx[s0:s0 + C]
                out = _call(prog, _pad(v, C), _pad(c, C), substeps, built.dtype)
                rho.append(_rates(prog, _pad(v, C), _pad(c, C), built.dtype)[:len(c)])
                status.append(out["status"][:len(c)])
            return np.concatenate(status), np.concatenate(rho)

        run_s, times, m, (status, rho) = _timed(run)
        yield dict(B=B, C=C, n_calls=-(-B // C), compile_s=prog.compile_s,
                   reused=prog.batch_first != B, run_s=run_s, times=times, m=m,
                   status=status, rho=rho)


def _status_counts(status) -> dict:
    return {int(k): int(v) for k, v in zip(*np.unique(status, return_counts=True))}


def worker_jaxsync(a):
    jax = _jax_setup(a.devices)
    cfg, built = _build_problem(a.dtype)
    assert built.n_steps == N_STEPS and built.substeps == 1
    nd = len(jax.devices())
    rss0 = _maxrss_mb()
    for r in _engine_batches(jax, cfg, built, 1, a.batches):
        B, C = r["B"], r["C"]
        _emit(dict(impl="jaxsync", dtype=a.dtype, devices=nd, batch=B, run_batch=B,
                   computed=r["n_calls"] * C, chunk=C, calls=r["n_calls"],
                   compile_s=r["compile_s"], compile_shared=r["reused"],
                   run_s=r["run_s"], runs=r["times"], steps_per_s=B * N_STEPS / r["run_s"],
                   rss_mb=_maxrss_mb(), rss_setup_mb=rss0,
                   status_counts=_status_counts(r["status"]), **r["m"].fields(B)))


def worker_diffrax(a):
    jax = _jax_setup(1)
    import diffrax as dfx
    import jax.numpy as jnp
    from jaxsync.closed_loop import estimated_state_field, make_context
    from jaxsync.sweep.engine import element_gains
    from jaxsync.types import State

    class RK4(dfx.AbstractERK):
        """Classical RK4 (diffrax ships no RK4 class; this is its Butcher tableau)."""
        # plain class attributes (no annotations: this module uses postponed annotations,
        # which equinox would take for fields)
        tableau = dfx.ButcherTableau(
            c=np.array([0.5, 0.5, 1.0]), b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
            b_error=np.zeros(4),
            a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])))
        interpolation_cls = dfx.ThirdOrderHermitePolynomialInterpolation.from_k

        def order(self, terms):
            return 4

    cfg, built = _build_problem(a.dtype)
    dtype = built.dtype
    term = dfx.ODETerm(lambda t, y, ctx: estimated_state_field(t, y, ctx)[0])
    pattern = built.pattern

    def one(mu2, y0):
        ctx = make_context(built.problem, element_gains(built.gains, pattern, {"gains.mu2": mu2}))
        sol = dfx.diffeqsolve(term, RK4(), t0=jnp.asarray(0.0, dtype), t1=jnp.asarray(T, dtype),
                              dt0=jnp.asarray(DT, dtype), y0=y0, args=ctx,
                              saveat=dfx.SaveAt(t1=True),
                              stepsize_controller=dfx.ConstantStepSize(),
                              max_steps=N_STEPS + 100)
        y = sol.ys
        return jnp.concatenate([y.q, y.q_dot, y.q_hat, y.v_hat], axis=0).reshape(-1, 16)[0], \
            sol.stats["num_steps"]

    rss0 = _maxrss_mb()
    for B in a.batches:
        y0n, mu2n = batch_ics(range(B))
        y0 = State(*(jnp.asarray(y0n[:, k], dtype) for k in range(4)))
        mu2 = jnp.asarray(mu2n, dtype)
        fn = jax.jit(jax.vmap(one))
        t0 = time.perf_counter()
        comp = fn.lower(mu2, y0).compile()
        compile_s = time.perf_counter() - t0

        def run():
            ys, ns = comp(mu2, y0)
            return np.asarray(ys), np.asarray(ns)

        if B * N_STEPS < 2e6:   # short: one untimed call for dispatch warm-up
            run()
        run_s, times, m, (ys, ns) = _timed(run)
        _emit(dict(impl="diffrax", dtype=a.dtype, devices=1, batch=B, run_batch=B, computed=B,
                   compile_s=compile_s, run_s=run_s, runs=times, steps_per_s=B * N_STEPS / run_s,
                   rss_mb=_maxrss_mb(), rss_setup_mb=rss0,
                   num_steps=sorted({int(x) for x in ns}),
                   finals=[list(map(float, v)) for v in ys[:3]], **m.fields(B)))


# ------------------------------------------------------------------ realistic loops
#: The loops users run, beside the frictionless one of ``_build_problem`` (--only names): impl ->
#: (case, ``set:`` entries on top of configs/pelican_pair.yaml as shipped). Both keep the
#: config's gains (K_p 10, K_d 1, mu1 50.25), friction (its tanh model, eq. (3)) and friction
#: compensation (47) (``gains.friction_compensation: true``), and take the same T, dt, mu2 axis
#: and IC family as the frictionless rows; ``simulation.substeps`` / ``engine.substeps`` stay
#: ``auto``, so the steps per dt are the ones ``jaxsync sweep`` would use (engine.sweep_inputs).
#:   friction: the continuous loop (14)-(16), (19), (47) with the plant's friction on; explicit
#:             RK4, substeps from the closed-loop rate and the friction time scale
#:             (engine._choose_substeps).
#:   sampled:  the sampled-data loop of docs/sampled.md with the keys of sweeps/noise_band.yaml:
#:             Ts = 1 ms (one sample per dt), forward-Euler observer, encoder noise
#:             sigma = 5e-5 rad, 65536 counts/rev, |tau| <= 50 / 15 N m; the plant by ROS2 at the
#:             ``auto`` steps per sample (build.ROS2_FRICTION_SUBSTEPS). noise_band's own gains
#:             (K_p 30, K_d 5), horizon and dt are not taken, so that only the loop differs
#:             from the frictionless rows.
REALISTIC = {
    "jaxsync_friction": ("friction", {}),
    "jaxsync_sampled": ("sampled", {
        "controller.sample_time": 1e-3,
        "controller.observer_discretization": "euler",
        "measurement.noise_std": 5e-5,
        "measurement.encoder_counts": 65536,
        "actuator.tau_max": [[50.0, 15.0], [50.0, 15.0]],
    }),
}


def _build_realistic(impl, precision, horizon=None):
    """One REALISTIC case as a sweep: configs/pelican_pair.yaml (friction and (47) on), T 5 s,
    dt 1 ms, substeps auto, mu2 the swept axis, IC family full (radius 0.5, seed 0), as
    ``_build_problem``. horizon: a shorter T [s] (tests only; the final window is then T / 2).
    Returns (cfg, built, substeps): substeps is what the sweep engine runs (sweep_inputs)."""
    from jaxsync.build import build
    from jaxsync.sweep import spec as S
    from jaxsync.sweep.engine import sweep_inputs
    T_run = T if horizon is None else float(horizon)
    sets = {"simulation.T": T_run, "simulation.dt": DT, "simulation.precision": precision,
            "simulation.substeps": "auto", **REALISTIC[impl][1]}
    if horizon is not None:
        sets["verdict.window"] = min(1.0, T_run / 2)
    raw = dict(name="sweep_throughput_" + REALISTIC[impl][0], base="configs/pelican_pair.yaml",
               set=sets, axes={"gains.mu2": {"linspace": [3000.0, 10000.0, 16]}},
               initial=dict(family="full", radii=[0.5], count=max(BATCHES_FULL), seed=0),
               engine=dict(chunk_size=ENGINE_PER_DEVICE, substeps="auto"))
    cfg = S.sweep_from_mapping(raw, base_dir=str(ROOT))
    built = build(cfg.base)
    return cfg, built, sweep_inputs(cfg, built)[4]


def _integrator(built):
    """What one substep is: 'RK4' (continuous loop) or 'ROS2' / 'RK4' (the sampled loop's
    plant step; the observer and controller run once per sample)."""
    smp = built.problem.sampling
    return "RK4" if smp is None else smp.plant.upper()


def _loop_summary(built):
    """What the built problem simulates, for the JSON rows: plant friction on, the (47)
    compensation factor, and the sampled-data settings (None for the continuous loop)."""
    smp = built.problem.sampling
    out = dict(friction_on=not built.problem.plant.frictionless,
               friction_compensation=float(built.gains.friction_comp), sampling=None)
    if smp is not None:
        out["sampling"] = dict(
            sample_time=built.dt / int(smp.k), observer=smp.observer, plant=smp.plant,
            noise_std=float(np.max(np.asarray(smp.noise_std))),
            enc_step=float(np.max(np.asarray(smp.enc_step))),
            tau_max=np.asarray(smp.tau_max, float).tolist(), noisy=bool(smp.noisy),
            quantized=bool(smp.quantized), saturated=bool(smp.saturated), delay=bool(smp.delay))
    return out


def worker_jaxsync_realistic(a):
    """A REALISTIC case through the production path (_engine_batches, as worker_jaxsync) at
    the substeps the engine chooses; rows as worker_jaxsync's plus the case, its substeps and
    integrator, and substeps_per_s = steps_per_s x substeps."""
    jax = _jax_setup(a.devices)
    from jaxsync.labels import needs_confirmation
    from jaxsync.sweep.engine import BAD_INPUT_CODES

    case = REALISTIC[a.worker][0]
    t0 = time.perf_counter()
    cfg, built, substeps = _build_realistic(a.worker, a.dtype, getattr(a, "horizon", None))
    choose_s = time.perf_counter() - t0   # build + the engine's substep choice (a rate jit)
    n_steps = built.n_steps
    integrator = _integrator(built)
    nd = len(jax.devices())
    rss0 = _maxrss_mb()
    for r in _engine_batches(jax, cfg, built, substeps, a.batches):
        B, C, m, status = r["B"], r["C"], r["m"], r["status"]
        # rows that rule v2 would run again at finer steps (not part of the timed work, as in
        # the frictionless rows): the cost that this table leaves out
        flag = (needs_confirmation(status, DT / substeps, r["rho"])
                & ~np.isin(status, BAD_INPUT_CODES))
        steps_per_s = B * n_steps / r["run_s"]
        _emit(dict(impl=a.worker, case=case, dtype=a.dtype, devices=nd, batch=B, run_batch=B,
                   computed=r["n_calls"] * C, chunk=C, calls=r["n_calls"],
                   compile_s=r["compile_s"], compile_shared=r["reused"], setup_s=choose_s,
                   T=n_steps * DT, n_steps=n_steps, substeps=int(substeps),
                   substeps_from="engine.substeps: auto (sweep_inputs)",
                   integrator=integrator, loop=_loop_summary(built), run_s=r["run_s"],
                   runs=r["times"], steps_per_s=steps_per_s,
                   substeps_per_s=steps_per_s * substeps, rss_mb=_maxrss_mb(),
                   rss_setup_mb=rss0, status_counts=_status_counts(status),
                   confirmations_flagged=int(np.sum(flag)),
                   steps_per_cpu_s=B * n_steps / m.cpu_s if m.cpu_s > 0 else float("nan"),
                   **m.fields()))


WORKERS = dict(numpy=worker_numpy, scipy=worker_scipy, jaxsync=worker_jaxsync,
               diffrax=worker_diffrax,
               **{impl: worker_jaxsync_realistic for impl in REALISTIC})


def spawn(impl, dtype, batches, devices=1, cap_s=60.0, timeout=1800):
    """Run one worker subprocess; returns its RESULT records."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", impl, "--dtype", dtype,
           "--devices", str(devices), "--batches", ",".join(map(str, batches)),
           "--cap-s", str(cap_s)]
    print(f"  [{time.strftime('%H:%M:%S')}] {impl} {dtype} devices={devices} batches={list(batches)}",
          flush=True)
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=str(ROOT))
    recs = [json.loads(l[7:]) for l in p.stdout.splitlines() if l.startswith("RESULT ")]
    if p.returncode:
        print(p.stdout[-3000:], p.stderr[-6000:], file=sys.stderr)
        raise RuntimeError(f"worker {impl} {dtype} failed (exit {p.returncode})")
    for r in recs:
        print(f"      batch {r['batch']:>6} (run at {r['run_batch']}): {r['steps_per_s']:.3g} "
              f"traj-steps/s, run {r['run_s']:.3g} s, compile {r['compile_s']:.3g} s, "
              f"others' cores {r['others_cores']:.2f}"
              + (f", {r['substeps']} x {r['integrator']} per dt: {r['substeps_per_s']:.3g} "
                 "substeps/s" if "substeps" in r else ""), flush=True)
    return recs


# ------------------------------------------------------------------ the C loop
def build_c(tmp: Path, impl="C"):
    """Build one of C_BUILDS into tmp: (executable, build seconds, the command as run (paths
    relative to benchmarks/), gcc version line)."""
    src, flags, libs = C_BUILDS[impl]
    name = {"C": "c_loop", "C_fastmath": "c_loop_fastmath", "C_simd": "c_loop_simd"}[impl]
    exe = tmp / name
    cmd = ["gcc", *flags, str(HERE / src), "-o", str(exe), *libs]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    gcc = subprocess.run(["gcc", "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    return exe, time.perf_counter() - t0, " ".join(["gcc", *flags, src, "-o", name, *libs]), gcc


def rel_dev(x, ref):
    """Max relative deviation of final states: max |x - ref| / max |ref| (max norm over every
    state number compared; a per-number ratio would blow up at states that end near 0)."""
    x, ref = np.asarray(x, float), np.asarray(ref, float)
    return float(np.max(np.abs(x - ref)) / np.max(np.abs(ref)))


def run_c(exe, dtype, batch, threads, n_dump=0):
    """One run of the C binary: (parsed JSON, maxrss MB, cpu s of the child)."""
    p = subprocess.Popen([str(exe), "f64" if dtype == "float64" else "f32", str(batch),
                          str(threads), str(N_STEPS), str(n_dump)], stdout=subprocess.PIPE, text=True)
    out = p.stdout.read()
    _, status, ru = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode:
        raise RuntimeError(f"c_loop exited {p.returncode}")
    res = json.loads(out)
    rss = res["vm_hwm_kb"] / 1024.0 if res.get("vm_hwm_kb", -1) > 0 else ru.ru_maxrss / 1024.0
    return res, rss, ru.ru_utime + ru.ru_stime


def measure_c(exe, dtype, batch, threads, compile_s, impl="C", n_dump=0):
    """Time one C build at one batch (median of up to 5 runs when short). n_dump > 0: the first
    run also prints the final states of the first n_dump trajectories (after its timed region),
    returned as the record's "final" (not for the JSON file)."""
    times, checks, rss, final = [], set(), 0.0, None
    while True:
        with Meter() as m:
            res, rss_i, cpu = run_c(exe, dtype, batch, threads, n_dump=n_dump if final is None else 0)
            m.stop(own_cpu_s=cpu)
        if final is None:
            final = res["final"]
        el = res["elapsed_s"]       # timed inside the program (omp_get_wtime)
        m.cpu_util = cpu / m.wall
        times.append(el)
        checks.add(res["checksum"])
        rss = max(rss, rss_i)
        if el >= SHORT_RUN_S or len(times) >= 5:
            break
    run_s = float(np.median(times))
    rec = dict(impl=impl, dtype=dtype, devices=threads, batch=batch, run_batch=batch,
               computed=batch, compile_s=compile_s, run_s=run_s, runs=times,
               steps_per_s=batch * N_STEPS / run_s, rss_mb=rss, checksum=sorted(checks),
               **m.fields(batch))
    if n_dump:
        rec["final"] = final
    return rec


# ------------------------------------------------------------------ report
LABEL = {"jaxsync": "jaxsync engine", "diffrax": "diffrax RK4 vmap", "numpy": "numpy RK4",
         "scipy": "scipy RK45 loop", "C": "C loop", "C_fastmath": "C loop fast-math",
         "C_simd": "C SIMD SoA", "jaxsync_friction": "jaxsync friction",
         "jaxsync_sampled": "jaxsync sampled"}


def _cfg_label(r):
    if r["impl"] in C_BUILDS:
        return f"{r['devices']} thr"
    if r["impl"] == "jaxsync" or r["impl"] in REALISTIC:
        return f"{r['devices']} dev"
    return "1 dev" if r["impl"] == "diffrax" else "-"


def _compile(r):
    """Compile seconds; '*': the program was compiled for a smaller batch (same chunk shape)."""
    return f"{r['compile_s']:.2f}" + ("*" if r.get("compile_shared") else "")


def print_table(rows):
    hdr = (f"{'implementation':18s} {'dtype':7s} {'conf':6s} {'batch':>6s} {'run at':>6s} "
           f"{'compile s':>9s} {'run s':>8s} {'traj-steps/s':>12s} {'per CPU-s':>10s} "
           f"{'peak MB':>8s} {'cpu':>5s} {'others':>6s}")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        print(f"{LABEL[r['impl']]:18s} {r['dtype']:7s} {_cfg_label(r):6s} {r['batch']:>6d} "
              f"{r['run_batch']:>6d} {_compile(r):>9s} {r['run_s']:8.3f} "
              f"{r['steps_per_s']:12.3g} {r.get('steps_per_cpu_s', float('nan')):10.3g} "
              f"{r['rss_mb']:8.0f} {r['cpu_util']:5.2f} "
              f"{r['others_cores']:6.2f}")


def markdown_table(rows):
    out = ["| implementation | dtype | conf | batch | run at | compile s | run s | traj-steps/s "
           "| per CPU-s | peak RSS MB | CPU util | others' cores |",
           "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        out.append(f"| {LABEL[r['impl']]} | {r['dtype']} | {_cfg_label(r)} | {r['batch']} | "
                   f"{r['run_batch']} | {_compile(r)} | {r['run_s']:.3f} | "
                   f"{r['steps_per_s']:.3g} | {r.get('steps_per_cpu_s', float('nan')):.3g} | "
                   f"{r['rss_mb']:.0f} | {r['cpu_util']:.2f} | "
                   f"{r['others_cores']:.2f} |")
    return "\n".join(out)


def realistic_table(rows):
    """Markdown: the REALISTIC rows with their substeps, per-substep rate and the cost against
    the frictionless engine row of the same dtype, device count and batch (when measured)."""
    from jaxsync.codes import Status
    out = ["| loop | dtype | conf | batch | substeps per dt | compile s | run s "
           "| traj-steps/s at dt | substeps/s | frictionless / this | statuses "
           "| confirmations flagged (not run) |",
           "|---|---|---|---:|---|---:|---:|---:|---:|---:|---|---:|"]
    for r in rows:
        if r["impl"] not in REALISTIC:
            continue
        base = _find(rows, "jaxsync", r["dtype"], r["batch"], r["devices"])
        cost = f"{base['steps_per_s'] / r['steps_per_s']:.3g}" if base else "-"
        st = ", ".join(f"{Status(int(k)).name} {v}" for k, v in sorted(r["status_counts"].items(),
                                                                     key=lambda kv: int(kv[0])))
        out.append(f"| {r['case']} | {r['dtype']} | {_cfg_label(r)} | {r['batch']} | "
                   f"{r['substeps']} x {r['integrator']} | {_compile(r)} | {r['run_s']:.3f} | "
                   f"{r['steps_per_s']:.3g} | {r['substeps_per_s']:.3g} | {cost} | {st} | "
                   f"{r['confirmations_flagged']} |")
    return "\n".join(out)


def c_accuracy_table(acc):
    """Markdown: every C build and precision, its speed at the largest batch and its accuracy."""
    out = ["| C build | dtype | traj-steps/s 2 thr | traj-steps/s 1 thr | rel. dev. vs numpy_reference "
           "| rel. dev. vs C f64 (whole batch) | build s |",
           "|---|---|---:|---:|---:|---:|---:|"]
    for a in acc:
        out.append(f"| {LABEL[a['impl']]} | {a['dtype']} | {a['steps_per_s_2thr']:.3g} | "
                   f"{a['steps_per_s_1thr']:.3g} | {a['rel_dev_numpy']:.2e} | "
                   f"{a['rel_dev_c_f64']:.2e} | {a['compile_s']:.2f} |")
    return "\n".join(out)


def _find(rows, impl, dtype, batch, devices=None):
    for r in rows:
        if r["impl"] == impl and r["dtype"] == dtype and r["batch"] == batch and \
                (devices is None or r["devices"] == devices):
            return r
    return None


def ratios(rows, cli_devices, batches, key="steps_per_s"):
    """jaxsync engine (CLI device count) over every other implementation, per batch/dtype.
    scipy: its per-trajectory loop rate as measured at the largest batch it was run at.
    key: steps_per_s (wall clock) or steps_per_cpu_s (per CPU-second, load-robust)."""
    out = []
    sc = [r for r in rows if r["impl"] == "scipy"]
    sc_best = max(sc, key=lambda r: r["run_batch"]) if sc else None
    for dtype in ("float64", "float32"):
        for B in batches:
            j = _find(rows, "jaxsync", dtype, B, cli_devices)
            if j is None:
                continue
            rec = dict(dtype=dtype, batch=B, jaxsync=j[key])
            others = {
                "scipy": _find(rows, "scipy", "float64", B) or sc_best,
                "numpy": _find(rows, "numpy", "float64", B),
                "diffrax": _find(rows, "diffrax", dtype, B),
                "jaxsync_1dev": _find(rows, "jaxsync", dtype, B, 1),
                "C_1thr": _find(rows, "C", dtype, B, 1),
                "C_2thr": _find(rows, "C", dtype, B, 2),
                "C_fastmath_2thr": _find(rows, "C_fastmath", dtype, B, 2),
                "C_simd_2thr": _find(rows, "C_simd", dtype, B, 2),
            }
            for k, r in others.items():
                if r is not None:
                    rec[k] = j[key] / r[key]
                    rec[k + "_run_at"] = r["run_batch"]
            out.append(rec)
    return out


def verdict(rows, cli_devices, batch):
    """The targets at one batch: jaxsync engine (CLI device count) >= factor x reference. Without
    a jaxsync row (e.g. --only C) a target with a measured reference still reports the rate it
    requires (met None)."""
    res = []

    def add(name, ref, factor, note="", dtype="float64"):
        j = _find(rows, "jaxsync", dtype, batch, cli_devices)
        if ref is None:
            res.append(dict(target=name, dtype=dtype, met=None, note="reference not measured"))
            return
        need = factor * ref["steps_per_s"]
        note = note or f"reference run at batch {ref['run_batch']}"
        if j is None:
            res.append(dict(target=name, dtype=dtype, required=need, met=None,
                            reference=ref["steps_per_s"], note="jaxsync not measured; " + note))
            return
        res.append(dict(target=name, dtype=dtype, required=need, jaxsync=j["steps_per_s"],
                        reference=ref["steps_per_s"], ratio=j["steps_per_s"] / ref["steps_per_s"],
                        met=j["steps_per_s"] >= need, note=note))

    sc = [r for r in rows if r["impl"] == "scipy"]
    add(">= 0.5 x C loop, 2 threads (f64)", _find(rows, "C", "float64", batch, 2), 0.5)
    add(">= 700 x scipy loop", max(sc, key=lambda r: r["run_batch"]) if sc else None, 700.0,
        "scipy loop rate per trajectory, measured at the batch it was run at")
    add(">= 18 x numpy RK4", _find(rows, "numpy", "float64", batch), 18.0)
    add(">= 10 x diffrax RK4", _find(rows, "diffrax", "float64", batch), 10.0)
    # the C ceiling: the vectorisable C builds at 2 threads
    add(">= 1.0 x C fast-math, 2 threads (f64)", _find(rows, "C_fastmath", "float64", batch, 2), 1.0)
    add(">= 0.7 x C SIMD SoA, 2 threads (f32)", _find(rows, "C_simd", "float32", batch, 2), 0.7,
        dtype="float32")
    return res


# ------------------------------------------------------------------ main
def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="batches 1, 100, 1000 only")
    ap.add_argument("--out", default=None,
                    help="JSON file (default results/sweep_throughput.json; with --only C "
                         "alone results/c_ceiling.json)")
    ap.add_argument("--only", default="C,numpy,scipy,diffrax,jaxsync,"
                    + ",".join(REALISTIC),
                    help="comma list of implementations to run")
    ap.add_argument("--cap-s", type=float, default=60.0,
                    help="time cap of one scipy / numpy measurement [s]")
    ap.add_argument("--scipy-cap-s", type=float, default=45.0,
                    help="time cap of the scipy loop at one batch [s]")
    ap.add_argument("--one-device-all", action="store_true",
                    help="also run the 1-device jaxsync engine at batch 10 000")
    ap.add_argument("--realistic-float32", action="store_true",
                    help="also run the realistic loops (jaxsync_friction, jaxsync_sampled) in "
                         "float32")
    # worker mode (internal)
    ap.add_argument("--worker", choices=sorted(WORKERS))
    ap.add_argument("--dtype", default="float64")
    ap.add_argument("--devices", type=int, default=1)
    ap.add_argument("--batches", default="1,10,100,1000,10000")
    ap.add_argument("--horizon", type=float, default=None, help=argparse.SUPPRESS)  # tests only
    args = ap.parse_args()
    if args.worker:
        args.batches = [int(b) for b in args.batches.split(",")]
        WORKERS[args.worker](args)
        return

    only = set(args.only.split(","))
    known = {"C", *WORKERS}
    if not only <= known:
        # a typo must not run nothing and then overwrite the stored results with an empty table
        print(f"sweep_throughput: --only: unknown implementation(s) "
              f"{', '.join(sorted(only - known))} (known: {', '.join(sorted(known))})",
              file=sys.stderr)
        raise SystemExit(2)
    if args.out is None:
        args.out = str(HERE / "results" / ("c_ceiling.json" if only == {"C"}
                                            else "sweep_throughput.json"))
    batches = BATCHES_QUICK if args.quick else BATCHES_FULL
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    load_start = os.getloadavg()
    print(f"sweep throughput: 2 Pelicans, observer-based, T = {T} s, dt = {DT} s "
          f"({N_STEPS} RK4 steps per trajectory); batches {list(batches)}; {cores} cores; "
          f"load average {load_start[0]:.2f} {load_start[1]:.2f} {load_start[2]:.2f}", flush=True)
    t_all = time.perf_counter()
    rows, checks = [], {}
    ref_idx = [0, 1, 2]
    ref = reference_finals(ref_idx)

    tmp = Path(tempfile.mkdtemp(prefix="c_loop_"))
    c_builds, c_acc = {}, []
    try:
        # the plain build first: it is checked against numpy_reference in every run
        c_impls = list(C_BUILDS) if "C" in only else ["C"]
        for impl in c_impls:
            exe, c_compile, c_cmd_i, gcc = build_c(tmp, impl)
            c_builds[impl] = dict(exe=exe, compile_s=c_compile, command=c_cmd_i)
            print(f"built {LABEL[impl]} in {c_compile:.2f} s: {c_cmd_i}", flush=True)
        c_cmd, c_compile = c_builds["C"]["command"], c_builds["C"]["compile_s"]
        # every C build vs numpy_reference, a few trajectories of the deterministic batch
        for impl, b in c_builds.items():
            for dtype in ("float64", "float32"):
                res, _, _ = run_c(b["exe"], dtype, 3, 1, n_dump=3)
                fin = np.asarray(res["final"])
                pre = "C" if impl == "C" else impl
                checks[f"{pre}_{dtype}_vs_numpy"] = float(np.max(np.abs(fin - ref)))
                checks[f"{pre}_{dtype}_vs_numpy_rel"] = rel_dev(fin, ref)
        c_ok = checks["C_float64_vs_numpy"] <= C_F64_ABS_TOL
        print(f"C loop ({c_cmd}; {gcc}): max |C - numpy_reference| over trajectories "
              f"{ref_idx} at T: f64 {checks['C_float64_vs_numpy']:.2e} "
              f"({'ok' if c_ok else 'FAILED'}, tol {C_F64_ABS_TOL:g}), "
              f"f32 {checks['C_float32_vs_numpy']:.2e}", flush=True)
        if not c_ok:
            raise SystemExit("C loop disagrees with numpy_reference")
        for impl in c_builds:
            if impl != "C":
                d = checks[f"{impl}_float64_vs_numpy_rel"]
                print(f"{LABEL[impl]}: relative deviation from numpy_reference (trajectories "
                      f"{ref_idx}): f64 {d:.2e} "
                      f"({'ok' if d <= C_FAST_F64_REL_TOL else 'FAILED'}, tol {C_FAST_F64_REL_TOL:g}),"
                      f" f32 {checks[f'{impl}_float32_vs_numpy_rel']:.2e}", flush=True)
                if d > C_FAST_F64_REL_TOL:
                    raise SystemExit(f"{LABEL[impl]} disagrees with numpy_reference")
        if "C" in only:
            B_full = max(batches)   # whole-batch accuracy: every final state at this batch
            finals = {}
            for impl, b in c_builds.items():
                print(f"  [{time.strftime('%H:%M:%S')}] {LABEL[impl]}", flush=True)
                for dtype in ("float64", "float32"):
                    for threads in (1, 2):
                        for B in batches:
                            dump = B if (B == B_full and threads == 2) else 0
                            r = measure_c(b["exe"], dtype, B, threads, b["compile_s"], impl=impl,
                                          n_dump=dump)
                            if dump:
                                finals[(impl, dtype)] = np.asarray(r.pop("final"))
                            rows.append(r)
                            print(f"      {dtype} {threads} thr batch {B:>6}: "
                                  f"{r['steps_per_s']:.3g} traj-steps/s, others' cores "
                                  f"{r['others_cores']:.2f}", flush=True)
            cs = {}
            for r in rows:
                if r["impl"] in C_BUILDS:
                    cs.setdefault((r["impl"], r["dtype"], r["batch"]), set()).update(r["checksum"])
            checks["C_checksum_thread_independent"] = all(len(v) == 1 for v in cs.values())
            # accuracy beside speed: every C build and precision against the float64 reference
            # (numpy_reference, 3 trajectories) and the plain float64 build (whole batch B_full)
            base = finals[("C", "float64")]
            for impl in c_builds:
                for dtype in ("float64", "float32"):
                    pre = "C" if impl == "C" else impl
                    fast = _find(rows, impl, dtype, B_full, 2)
                    c_acc.append(dict(
                        impl=impl, dtype=dtype, command=c_builds[impl]["command"],
                        compile_s=c_builds[impl]["compile_s"], batch=B_full,
                        steps_per_s_2thr=fast["steps_per_s"],
                        steps_per_s_1thr=_find(rows, impl, dtype, B_full, 1)["steps_per_s"],
                        rel_dev_numpy=checks[f"{pre}_{dtype}_vs_numpy_rel"],
                        rel_dev_c_f64=rel_dev(finals[(impl, dtype)], base)))
            f64_fast = [a["rel_dev_c_f64"] for a in c_acc
                        if a["impl"] != "C" and a["dtype"] == "float64"]
            if max(f64_fast) > C_FAST_F64_REL_TOL:
                raise SystemExit("a fast-math float64 build disagrees with the plain C build "
                                 f"(relative deviation {max(f64_fast):.2e})")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    if "numpy" in only:
        rows += spawn("numpy", "float64", batches, cap_s=args.cap_s)
    if "scipy" in only:
        sc = spawn("scipy", "float64", SCIPY_BATCHES, cap_s=args.scipy_cap_s)
        rows += sc
        fin = np.asarray(max(sc, key=lambda r: r["run_batch"])["finals"])
        checks["scipy_RK45_vs_numpy_RK4"] = float(np.max(np.abs(fin - ref[:len(fin)])))
    if "diffrax" in only:
        for dtype in ("float64", "float32"):
            recs = spawn("diffrax", dtype, batches)
            rows += recs
            fin = np.asarray(next(r for r in recs if r["batch"] >= 3)["finals"])
            checks[f"diffrax_{dtype}_vs_numpy"] = float(np.max(np.abs(fin - ref)))
    cli_devices = cores
    if "jaxsync" in only:
        for dtype in ("float64", "float32"):
            for nd in sorted({cli_devices, 1}, reverse=True):
                # 1 device: the 1000-trajectory chunk program serves batch 1000 and 10 000 alike
                # (10 000 = 10 sequential calls); batch 10 000 only with --one-device-all, to keep
                # the full run near 15 minutes.
                bs = batches if (nd == cli_devices or args.one_device_all) else \
                    tuple(b for b in batches if b <= ENGINE_PER_DEVICE)
                rows += spawn("jaxsync", dtype, bs, devices=nd)
    for impl in REALISTIC:   # the loops users run: CLI device count, float64 (+ float32)
        if impl in only:
            for dtype in ("float64", "float32") if args.realistic_float32 else ("float64",):
                # timeout: the friction row at batch 10 000 alone runs ~10 min (13 substeps)
                rows += spawn(impl, dtype, batches, devices=cli_devices, timeout=3600)

    order = {"jaxsync": 0, "jaxsync_friction": 0.1, "jaxsync_sampled": 0.2, "diffrax": 1,
             "numpy": 2, "scipy": 3, "C": 4, "C_fastmath": 5, "C_simd": 6}
    rows.sort(key=lambda r: (order[r["impl"]], r["dtype"] != "float64", -r["devices"], r["batch"]))
    total = time.perf_counter() - t_all
    load_end = os.getloadavg()
    print()
    print_table(rows)
    rat = ratios(rows, cli_devices, batches)
    rat_cpu = ratios(rows, cli_devices, batches, key="steps_per_cpu_s")
    for what, rr in (("wall-clock trajectory-steps/s", rat), ("per CPU-second", rat_cpu)):
        if not rr:
            continue
        print(f"\nratios ({what}): jaxsync engine ({cli_devices} devices) / other, same batch and "
              "dtype (scipy and numpy: float64; scipy: its loop rate at the batch it was run at)")
        keys = ["scipy", "numpy", "diffrax", "jaxsync_1dev", "C_1thr", "C_2thr",
                "C_fastmath_2thr", "C_simd_2thr"]
        print(f"{'dtype':8s} {'batch':>6s} {'jaxsync':>10s} " + " ".join(f"{k:>15s}" for k in keys))
        for q in rr:
            print(f"{q['dtype']:8s} {q['batch']:>6d} {q['jaxsync']:10.3g} "
                  + " ".join(f"{q[k]:15.3g}" if k in q else f"{'-':>15s}" for k in keys))
    if any(r["impl"] in REALISTIC for r in rows):
        print(f"\nrealistic loops ({cli_devices} devices; substeps per dt as the sweep engine "
              "chooses them, engine.substeps: auto; substeps/s = traj-steps/s x substeps; "
              "rule-v2 confirmations not run):")
        print(realistic_table(rows))
    if c_acc:
        print(f"\nC builds at batch {c_acc[0]['batch']}: speed and accuracy (rel. dev. = "
              "max |x - ref| / max |ref| of the final states; vs numpy_reference: trajectories "
              f"{ref_idx}; vs C f64: every trajectory, against the plain -O3 float64 build)")
        print(c_accuracy_table(c_acc))
    B_t = max(batches)
    ver = verdict(rows, cli_devices, B_t)
    if ver:
        print(f"\ntargets at batch {B_t}, float64 unless named, jaxsync engine on {cli_devices} "
              "devices:")
        for v in ver:
            if v["met"] is None and "required" in v:
                print(f"  {v['target']:36s} jaxsync not measured: requires {v['required']:.3g} "
                      f"traj-steps/s ({v['dtype']}; reference {v['reference']:.3g})")
            elif v["met"] is None:
                print(f"  {v['target']:36s} not measured")
            else:
                print(f"  {v['target']:36s} {'MET' if v['met'] else 'NOT MET'}: "
                      f"{v['jaxsync']:.3g} vs required {v['required']:.3g} "
                      f"(ratio {v['ratio']:.3g}; {v['note']})")
    print("\nchecks: " + ", ".join(f"{k} {v:.2e}" if isinstance(v, float) else f"{k} {v}"
                                   for k, v in checks.items()))
    print(f"load average: start {load_start[0]:.2f}, end {load_end[0]:.2f}; "
          f"total {total:.0f} s")

    import jax  # versions only (this process never computes with it)
    versions = dict(python=platform.python_version(), numpy=np.__version__, jax=jax.__version__)
    for mod in ("scipy", "diffrax", "jaxlib"):
        try:
            versions[mod] = __import__(mod).__version__
        except Exception:
            versions[mod] = None
    cpu_model = ""
    try:
        cpu_model = next(l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo")
                         if l.startswith("model name"))
    except (OSError, StopIteration):
        pass
    out = dict(benchmark="sweep_throughput", T=T, dt=DT, steps_per_trajectory=N_STEPS,
               batches=list(batches), quick=args.quick, started=started,
               total_s=total, engine_per_device=ENGINE_PER_DEVICE, cli_devices=cli_devices,
               load_average=dict(start=load_start, end=load_end), c_build=c_cmd, gcc=gcc,
               machine=dict(platform=platform.platform(), cpu=cpu_model, cores=cores,
                            host=platform.node()),
               versions=versions, checks=checks, rows=rows, ratios=rat, ratios_per_cpu_s=rat_cpu,
               targets=ver, markdown=markdown_table(rows),
               realistic={impl: dict(case=c, set=sets) for impl, (c, sets) in REALISTIC.items()
                          if impl in only},
               markdown_realistic=realistic_table(rows)
               if any(r["impl"] in REALISTIC for r in rows) else None,
               c_builds={k: dict(command=v["command"], compile_s=v["compile_s"])
                         for k, v in c_builds.items()},
               c_accuracy=c_acc, c_accuracy_markdown=c_accuracy_table(c_acc) if c_acc else None)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
