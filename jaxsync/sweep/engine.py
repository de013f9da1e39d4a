"""Sweep engine: fixed-shape chunks of (gain set, initial condition) pairs through one
``jit(vmap(...))`` program, sharded over all local devices, confirmed by rule v2, persisted by
the store, assembled into results.nc.

One compile per sweep: every chunk (the last one padded), and every finer-step confirmation
batch, has the same shapes; the RK4 substep count is a traced per-element argument.
"""
from __future__ import annotations

import functools
import json
import logging
import math
import os
import platform
import shlex
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..codes import EXIT_INTERRUPTED, MAX_CONFIRM_SUBSTEPS, RESULT_FIELDS, Status
from ..labels import confirmation_substeps, needs_confirmation, rule_v2

log = logging.getLogger("jaxsync.sweep")

__all__ = ["element_gains", "ChunkProgram", "run_sweep", "MAX_CONFIRM_SUBSTEPS", "padded_batch",
           "rows_per_block"]

#: every per-device batch of a chunk program is a multiple of this many bytes of one float
#: per row, i.e. of 8 float64 / 16 float32 rows: a whole number of the widest CPU vector
#: registers (512 bit, AVX-512; two AVX2 registers), so that XLA's vectorised loops never run a
#: remainder iteration. Rows in a remainder iteration were computed by different (scalar) code
#: that rounds differently: measured on AVX2, a batch of 5 rows per device gave its 5th row
#: final ||s_c|| a few ulps off, so results depended on chunk size and device count.
ROW_BLOCK_BYTES = 64


@functools.lru_cache(maxsize=None)
def run_metric_fields() -> tuple:
    """The stored per-run fields that come straight from the simulation's RunMetrics (looked
    up on first use: this module imports no jax at load)."""
    from ..metrics import RunMetrics
    names = set(RunMetrics.__dataclass_fields__)
    return tuple(k for k in RESULT_FIELDS if k in names)


def element_gains(base, pattern, values: dict):
    """Gains of one sweep element: the base gains with the swept scalars replaced.

    base: Gains of the base config; pattern: (p, p, n) coupling pattern (K = coupling * pattern);
    values: {path: scalar} for the swept paths (traced). K_p/K_d sweeps set every robot alike."""
    import jax.numpy as jnp
    from ..types import Gains
    K_p, K_d, mu1, mu2, K = base.K_p, base.K_d, base.mu1, base.mu2, base.K
    if "gains.K_p" in values:
        K_p = jnp.full_like(K_p, values["gains.K_p"])
    if "gains.K_d" in values:
        K_d = jnp.full_like(K_d, values["gains.K_d"])
    if "gains.mu1" in values:
        mu1 = jnp.asarray(values["gains.mu1"], mu1.dtype)
    if "gains.mu2" in values:
        mu2 = jnp.asarray(values["gains.mu2"], mu2.dtype)
    if "gains.coupling" in values:
        K = values["gains.coupling"] * pattern
    if "gains.scale" in values:
        sc = values["gains.scale"]
        K_d, mu1, mu2 = K_d * sc, mu1 * sc, mu2 * sc
    fc = base.friction_comp
    if "gains.friction_compensation" in values:   # 0: (14) alone, 1: with (47)
        fc = jnp.asarray(values["gains.friction_compensation"], fc.dtype)
    return Gains(K_p=K_p, K_d=K_d, mu1=mu1, mu2=mu2, K=K, friction_comp=fc)


def element_problem(problem, dt, values: dict, run_index):
    """The problem of one sweep element: the base problem with the swept sampled-data values
    (docs/sampled.md) replaced and this run's index (its noise is ``fold_in(seed key, run index)``)
    (reproducible, independent across runs, the same however the sweep is chunked). The
    continuous loop's problem is returned as is."""
    import dataclasses

    import jax.numpy as jnp
    smp = problem.sampling
    if smp is None:
        return problem
    rep = {}
    if "controller.sample_time" in values:
        rep["k"] = jnp.round(dt / values["controller.sample_time"]).astype(jnp.int32)
    if "measurement.noise_std" in values:
        rep["noise_std"] = jnp.full_like(smp.noise_std, values["measurement.noise_std"])
    if "actuator.tau_max" in values:
        rep["tau_max"] = jnp.full_like(smp.tau_max, values["actuator.tau_max"])
    rep["run"] = jnp.asarray(run_index, jnp.int32)
    return dataclasses.replace(problem, sampling=dataclasses.replace(smp, **rep))


@dataclass
class ChunkProgram:
    """The compiled per-chunk computation and what it closes over (all traced inputs)."""

    fn: Callable
    chunk_size: int
    n_devices: int
    sharding: Any
    replicated: Any = None
    consts: Any = None
    rate_fn: Callable = None
    rate_device: Any = None
    rate_consts: Any = None


def element_consts(built, pattern, root_key, rho_fric: float) -> dict:
    """What every element of a sweep shares, as a pytree passed to the chunk program as a
    traced (replicated) argument: problem, base gains, coupling pattern, IC root key,
    thresholds, friction time scale, output step dt [s]. dt too: as a closure constant XLA
    folded it into the stage times differently in the 1-device and the multi-device program
    (measured: a confirmed row's final ||s_c|| 2.7e-14 apart at substeps 4)."""
    import jax.numpy as jnp
    dtype = built.dtype
    return dict(problem=built.problem, base=built.gains, pattern=pattern, key=root_key,
                thr=type(built.thresholds)(*(jnp.asarray(v, dtype) for v in built.thresholds)),
                rho_fric=jnp.asarray(rho_fric, dtype), dt=jnp.asarray(built.dt, dtype))


def run_element(k: dict, gains, xi, radius, substeps, *, family: str, n_steps: int,
                controller: str, values: dict | None = None, run_index=0) -> dict:
    """One sweep element from its gains and error-space initial condition xi (4, p, n): the
    per-run result fields that the simulation's RunMetrics provides (every RESULT_FIELDS name
    that is a RunMetrics field; per-robot or per-pair values reduced to their maximum), plus
    the IC radius. (rho comes from rate_element; h_rho, raw_status, confirmed, substeps from
    compute_chunk.) values: the swept {path: value} (the sampled-data ones act here, see
    :func:`element_problem`); run_index: the run's flat index (its noise key)."""
    import jax.numpy as jnp

    from ..simulate import simulate
    from . import spec as S
    problem = element_problem(k["problem"], k["dt"], values or {}, run_index)
    y0 = S.state_from_xi(problem.trajectory, xi, family)
    m, _ = simulate(problem, gains, y0, k["dt"], k["thr"], controller=controller,
                    n_steps=n_steps, substeps=substeps)
    row = {}
    for name in run_metric_fields():
        v = getattr(m, name)
        row[name] = jnp.max(v) if v.ndim else v
    row["radius"] = radius
    return row


def rate_element(k: dict, gains, xi, *, family: str, controller: str, values: dict | None = None):
    """rho [1/s]: the closed-loop spectral radius at t = 0 of one element (Jacobian by
    jacfwd, Gelfand estimate), at least the friction time scale; decides confirmations. In
    the sampled-data loop: the plant step's rate (build.sampled_rate)."""
    import jax.numpy as jnp

    from ..build import sampled_rate
    from ..rate import closed_loop_rate
    from . import spec as S
    problem = k["problem"]
    if problem.sampling is not None:
        problem = element_problem(problem, k["dt"], values or {}, 0)
        return jnp.asarray(sampled_rate(problem.sampling, k["rho_fric"]), xi.dtype)
    y0 = S.state_from_xi(problem.trajectory, xi, family)
    return jnp.maximum(closed_loop_rate(problem, gains, y0, jnp.zeros((), xi.dtype), controller),
                       k["rho_fric"])


def make_chunk_program(built, pattern, paths, ic_spec, root_key, rho_fric: float,
                       chunk_size: int, devices=None, identity: str | None = None) -> ChunkProgram:
    """Build jit(vmap(element)) for a sweep, sharded over ``devices`` along the batch axis.

    The element function maps (swept values, flat run index, substeps) -> result fields.
    ``identity`` (the sweep fingerprint) turns on the on-disk cache of the traced programs
    (jaxsync/sweep/trace_cache.py); None traces them in this process."""
    from . import spec as S

    dtype = built.dtype
    p, n = built.p, built.n

    n_ic = len(ic_spec.radii) * ic_spec.count

    def setup(vals, g, k):
        """g: the run's flat index (gain point * n_ic + IC index)."""
        values = dict(zip(paths, vals))
        gains = element_gains(k["base"], k["pattern"], values)
        xi, radius = S.sample_ic(ic_spec, k["key"], g % n_ic, p, n, dtype)
        return gains, xi, radius, values

    return program_from_setup(setup, built, ic_spec.family,
                              element_consts(built, pattern, root_key, rho_fric), chunk_size,
                              devices, identity)


def program_from_setup(setup, built, family: str, consts, chunk_size: int,
                       devices=None, identity: str | None = None) -> ChunkProgram:
    """The chunk program of a sweep whose elements are given by ``setup(vals, index, consts)
    -> (gains, xi, radius)``: the main run (run_element) and the rate (rate_element) of each,
    sharded by _shard_program. Shared by the grid sweep and the radius study."""
    n_steps, controller = built.n_steps, built.controller
    rows = rows_per_block(built.dtype)

    def element(vals, c, substeps, k):
        gains, xi, radius, *values = setup(vals, c, k)
        return run_element(k, gains, xi, radius, substeps, family=family, n_steps=n_steps,
                           controller=controller, values=values[0] if values else None,
                           run_index=c)

    def rate(vals, c, k):
        gains, xi, _, *values = setup(vals, c, k)
        return rate_element(k, gains, xi, family=family, controller=controller,
                            values=values[0] if values else None)

    return _shard_program(element, rate, consts, chunk_size, devices, rows, identity)


def rows_per_block(dtype) -> int:
    """Rows per device batch block: ROW_BLOCK_BYTES of one ``dtype`` number per row."""
    return max(1, ROW_BLOCK_BYTES // np.dtype(dtype).itemsize)


def padded_batch(chunk_size: int, n_devices: int, block: int) -> int:
    """The compiled batch of a chunk: ``chunk_size`` rounded up so that every one of the
    ``n_devices`` shards is the same multiple of ``block`` rows."""
    per_device = -(-max(int(chunk_size), 1) // n_devices)
    return -(-per_device // block) * block * n_devices


_WARNED_LOOP_FLAGS = []


def warn_without_loop_flags() -> bool:
    """Warn once per process when XLA_FLAGS holds none of jaxsync's loop options
    (jaxsync.runtime.LOOP_FLAGS): the process then compiles the chunk programs with XLA's
    defaults, which run slower and round differently from every jaxsync entry point (the
    command line, the scripts, the tests). A library user who builds chunk programs without
    ``jaxsync.runtime.use_loop_flags()`` before importing jax gets this line, not silently
    different bits. A user's own setting of either option is their choice: no warning.
    Returns whether it warned."""
    from ..runtime import LOOP_FLAG_KEYS
    flags = os.environ.get("XLA_FLAGS", "")
    if _WARNED_LOOP_FLAGS or any(k in flags for k in LOOP_FLAG_KEYS):
        return False
    _WARNED_LOOP_FLAGS.append(True)
    log.warning("XLA_FLAGS has none of jaxsync's XLA loop options: this process compiles with "
                "XLA's defaults, slower and rounding differently from the jaxsync command "
                "line; call jaxsync.runtime.use_loop_flags() before jax is imported "
                "(docs/performance.md, \"XLA's small-loop threshold\")")
    return True


def _shard_program(element, rate, consts, chunk_size: int, devices=None,
                   block: int = 8, identity: str | None = None) -> ChunkProgram:
    """jit(shard_map(vmap(element))) with element(vals, index, substeps, consts): vals and
    index are split over the devices along the batch axis; substeps is ONE traced integer for
    the whole call and consts (problem, base gains, pattern, IC key, thresholds: a pytree) are
    traced arguments too, both replicated. Traced, not closed over: XLA would constant-fold
    closure constants with its own evaluator on some programs and not on others (measured:
    the 1-device and the multi-device programs then rounded q_d(t) differently), and one
    program serves the main run and every finer-step confirmation; because substeps is not
    batched, the stage times and q_d(t) are computed once per batch, not per trajectory.

    rate(vals, index, consts) -> rho runs as its own jit(vmap) on the first device: it is
    cheap (once per row, no time loop), and its Jacobian code rounded differently inside the
    multi-device program than inside the 1-device one (measured, ~1e-15); run apart, rho and
    everything decided from it do not depend on the device count."""
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    warn_without_loop_flags()
    devices = list(devices) if devices is not None else jax.local_devices()
    nd = len(devices)
    # Shards must be equal, and each a multiple of ``block`` rows (see ROW_BLOCK_BYTES): a
    # shorter or ragged shard runs (some) rows through scalar code that rounds differently
    # from the vectorised loop body (measured: one row per device ~1e-11 relative after 500
    # steps; the 5th of 5 rows a few ulps), which would make results depend on the chunk size
    # and the device count (docs/reliability.md, reproducibility).
    chunk_size = padded_batch(chunk_size, nd, block)
    mesh = Mesh(np.array(devices), ("batch",))
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    # shard_map, not a plain sharded jit: each device runs its own vmap over its shard, so
    # nothing in the time loop can become a cross-device collective (under a sharded jit a
    # batched loop predicate did, and deadlocked on CPU host devices).
    spec, rep = PartitionSpec("batch"), PartitionSpec()
    fn = jax.jit(jax.shard_map(jax.vmap(element, in_axes=(0, 0, None, None)), mesh=mesh,
                               in_specs=(spec, spec, rep, rep), out_specs=spec, check_vma=False))
    replicated = NamedSharding(mesh, rep)
    rate_fn = jax.jit(jax.vmap(rate, in_axes=(0, 0, None)))
    # With an identity, both run through a stored trace when there is one (trace_cache.py:
    # tracing the element costs seconds that XLA's compilation cache does not save).
    from .trace_cache import cached
    fn, rate_fn = cached(fn, identity, "chunk"), cached(rate_fn, identity, "rate")
    return ChunkProgram(fn=fn, chunk_size=chunk_size, n_devices=nd, sharding=sharding,
                        replicated=replicated, consts=jax.device_put(consts, replicated),
                        rate_fn=rate_fn, rate_device=devices[0],
                        rate_consts=jax.device_put(consts, devices[0]))


def _call_args(prog: ChunkProgram, vals: np.ndarray, c: np.ndarray, substeps: int, dtype):
    """The chunk program's arguments for one padded batch, placed as every call places them
    (the one definition: prepare_program compiles for exactly these)."""
    import jax
    import jax.numpy as jnp
    args = jax.device_put((jnp.asarray(vals, dtype), jnp.asarray(c, jnp.int32)), prog.sharding)
    sub = jax.device_put(jnp.asarray(int(substeps), jnp.int32), prog.replicated)
    return (*args, sub, prog.consts)


def _call(prog: ChunkProgram, vals: np.ndarray, c: np.ndarray, substeps: int, dtype):
    """Run the program on one padded batch at ``substeps`` RK4 steps per dt; numpy out."""
    out = prog.fn(*_call_args(prog, vals, c, substeps, dtype))
    return {k: np.array(v) for k, v in out.items()}  # writable copies (rule v2 edits them)


def prepare_program(prog: ChunkProgram, n_axes: int, dtype) -> None:
    """Trace (or load) and compile the chunk program for its one batch shape without running
    it: the first chunk then starts at once (see PreparedProgram)."""
    from .trace_cache import prepare
    C = prog.chunk_size
    prepare(prog.fn, *_call_args(prog, np.zeros((C, n_axes)), np.zeros(C, np.int32), 1, dtype))


class PreparedProgram:
    """prepare_program in a background thread, so that compiling (or loading) the chunk
    program overlaps what a sweep does before its first chunk: the rate program's own compile
    and the sweep-wide substep choice (measured: docs/performance.md, "The main job,
    measured"). XLA compiles one program on about one core, so on two cores the two compiles
    take the time of the longer one.

    ``wait()`` returns when it is done. A failure there is only logged: the first chunk's
    call then traces and compiles the program again in the calling thread and raises the
    error where it always did. The thread is a daemon: a sweep stopped before its first chunk
    (a signal, a store error) does not wait for it."""

    def __init__(self, prog: ChunkProgram, n_axes: int, dtype):
        import threading
        self._error = None
        self._thread = threading.Thread(target=self._run, args=(prog, n_axes, dtype),
                                        name="jaxsync-prepare", daemon=True)
        self._thread.start()

    def _run(self, prog, n_axes, dtype):
        try:
            prepare_program(prog, n_axes, dtype)
        except BaseException as exc:  # noqa: BLE001  (re-raised by the first chunk's call)
            self._error = exc

    def wait(self) -> None:
        self._thread.join()
        if self._error is not None:
            log.info("chunk program not prepared in the background (%s: %s); the first chunk "
                     "compiles it", type(self._error).__name__, self._error)


def _rates(prog: ChunkProgram, vals: np.ndarray, c: np.ndarray, dtype) -> np.ndarray:
    """rho of every row of one padded batch (see _shard_program), float64 numpy."""
    import jax
    import jax.numpy as jnp
    args = jax.device_put((jnp.asarray(vals, dtype), jnp.asarray(c, jnp.int32)), prog.rate_device)
    return np.asarray(prog.rate_fn(*args, prog.rate_consts), np.float64)


def _pad(a: np.ndarray, size: int):
    if a.shape[0] == size:
        return a
    reps = np.repeat(a[-1:], size - a.shape[0], axis=0)
    return np.concatenate([a, reps], axis=0)


def _confirm_substeps(dt: float, substeps: int, rho: float) -> int:
    """labels.confirmation_substeps' h1 substeps, capped just above MAX_CONFIRM_SUBSTEPS (an
    enormous rho, e.g. mu2 = 1e50, asks for more than an int64 holds); a non-finite rho has
    no usable h1 either: such rows are never confirmed (UNDECIDED / UNDER_RESOLVED)."""
    if not math.isfinite(rho):
        return MAX_CONFIRM_SUBSTEPS + 1
    return min(confirmation_substeps(dt, substeps, rho)[0], MAX_CONFIRM_SUBSTEPS + 1)


#: statuses of bad data, which rule v2 never revisits (a finer step cannot change them)
BAD_INPUT_CODES = np.array([Status.SINGULAR_INERTIA, Status.SINGULAR_COUPLING,
                            Status.NONFINITE_INPUT], np.uint8)


def compute_chunk(prog: ChunkProgram, vals: np.ndarray, c: np.ndarray, substeps: int, dt: float,
                  dtype) -> dict:
    """Main run + rule-v2 confirmation of flagged rows for one chunk of ``len(c)`` valid rows.

    vals: (rows, n_axes) swept values; c: (rows,) IC indices. Padded rows (the last chunk)
    are computed but never returned. Flagged rows are grouped by their confirmation step
    (labels.confirmation_substeps gives powers-of-two refinements, so there are few groups);
    each group is one padded call at h1 and one at h1/2 of the same compiled program."""
    rows = c.shape[0]
    C = prog.chunk_size
    out = _call(prog, _pad(vals, C), _pad(c, C), substeps, dtype)
    out["rho"] = _rates(prog, _pad(vals, C), _pad(c, C), dtype)
    out = {k: v[:rows] for k, v in out.items()}
    out["confirmed"] = np.zeros(rows, np.uint8)
    out["substeps"] = np.full(rows, substeps, np.int32)
    # What the main run said, kept apart from the rule-v2 verdict of confirmed rows.
    out["raw_status"] = out["status"].copy()
    h = dt / substeps
    out["h_rho"] = h * out["rho"]
    flag = needs_confirmation(out["status"], h, out["rho"])
    # Rule v2 applies to blow-ups and to under-resolved steps; bad-input rows keep their code.
    flag &= ~np.isin(out["status"], BAD_INPUT_CODES)
    idx = np.nonzero(flag)[0]
    if idx.size:
        s1 = np.array([_confirm_substeps(dt, substeps, float(out["rho"][i])) for i in idx],
                      np.int64)
        runnable = s1 * 2 <= MAX_CONFIRM_SUBSTEPS
        too_fine = idx[~runnable]
        out["status"][too_fine] = np.where(out["status"][too_fine] == Status.DIVERGED,
                                           Status.UNDECIDED, Status.UNDER_RESOLVED)
        idx, s1 = idx[runnable], s1[runnable]
        for sub1 in np.unique(s1):
            grp = idx[s1 == sub1]
            for start in range(0, grp.size, C):
                sel = grp[start:start + C]
                r1 = _call(prog, _pad(vals[sel], C), _pad(c[sel], C), int(sub1), dtype)
                r2 = _call(prog, _pad(vals[sel], C), _pad(c[sel], C), int(2 * sub1), dtype)
                k = sel.size
                final = rule_v2(out["status"][sel], out["peak_s_c"][sel], r1["status"][:k],
                                r1["peak_s_c"][:k], r2["status"][:k])
                # Confirmed rows store the most accurate (h1/2) run's metrics, all from that
                # one run (h_rho, t_fail, fail_var included, consistent with ``substeps``),
                # with the rule-v2 status; ``raw_status`` keeps the main run's verdict.
                for key in r2:
                    out[key][sel] = r2[key][:k]
                out["h_rho"][sel] = (dt / (2 * sub1)) * out["rho"][sel]
                out["status"][sel] = final
                out["confirmed"][sel] = 1
                out["substeps"][sel] = 2 * sub1
    return out


def _git_sha():
    try:
        root = Path(__file__).resolve().parents[2]
        return subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=5).stdout.strip() or None
    except Exception:
        return None


def provenance(cfg_id: str, argv, seed, precision: str) -> dict:
    import jax
    import jaxlib
    versions = {"python": platform.python_version(), "jax": jax.__version__,
                "jaxlib": jaxlib.__version__, "numpy": np.__version__}
    # the installed distributions' metadata, not an import: importing optax and diffrax only
    # to read their versions cost about 1.5 s of every sweep's start (docs/performance.md)
    from importlib import metadata
    for mod in ("scipy", "optax", "xarray", "diffrax"):
        try:
            versions[mod] = metadata.version(mod)
        except Exception:
            versions[mod] = None
    from .. import __version__
    devs = jax.devices()
    return dict(sweep_id=cfg_id, argv=list(argv), seed=seed, jaxsync=__version__,
                git_sha=_git_sha(), versions=versions, platform=platform.platform(),
                host=socket.gethostname(), devices=[str(d) for d in devs],
                device_kind=devs[0].device_kind, device_count=len(devs),
                process_count=jax.process_count(), process_index=jax.process_index(),
                x64=bool(jax.config.jax_enable_x64), precision=precision,
                xla_flags=os.environ.get("XLA_FLAGS", ""),
                started=time.strftime("%Y-%m-%dT%H:%M:%S%z"))


# ------------------------------------------------------------------ the whole sweep
class Progress:
    """Moves when chunks finish: trajectories/s, ETA, running converged fraction. A live line
    on a terminal, plain log lines otherwise.

    The first chunk of a session includes the XLA compile (seconds to minutes): until it is
    done the meter says "compiling", and rate and ETA are measured from the end of the first
    chunk on (run time only; docs/sweeps.md), so the first estimate is not inflated by the
    compile."""

    def __init__(self, total: int, done: int, stream=None, every_s: float = 10.0,
                 label: str = ""):
        self.total, self.done0, self.done = total, done, done
        self.label = label
        self.converged = 0
        self.decided = 0
        self.still = 0      # STILL_CONVERGING: need a longer horizon
        self.t0 = time.perf_counter()
        self.t_ref = None            # end of the first chunk: rate and ETA are measured from it
        self.done_ref = done
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.every_s, self._last = every_s, 0.0
        if self.done < self.total:
            self._show(f"{self.label}{self.done}/{self.total} runs: compiling and running the "
                       "first chunk...", final=False, force=True)

    def _show(self, msg: str, final: bool, force: bool = False) -> None:
        if self.tty:
            width = 24
            fill = int(width * self.done / self.total) if self.total else width
            line = "[" + "#" * fill + "." * (width - fill) + "] " + msg
            # pad to the longest line shown, so a shorter one overwrites it completely
            self._cols = max(getattr(self, "_cols", 0), len(line))
            self.stream.write("\r" + line.ljust(self._cols))
            if final:
                self.stream.write("\n")
            self.stream.flush()
            return
        el = time.perf_counter() - self.t0
        if force or final or el - self._last >= self.every_s:
            self._last = el
            print("jaxsync sweep: " + msg, file=self.stream, flush=True)

    def update(self, rows: int, status: np.ndarray):
        self.done += rows
        self.converged += int(np.sum(status == Status.CONVERGED))
        self.decided += int(np.sum(np.isin(status, (Status.CONVERGED, Status.BOUNDED, Status.DIVERGED))))
        self.still += int(np.sum(status == Status.STILL_CONVERGING))
        now = time.perf_counter()
        first = self.t_ref is None
        if first:
            self.t_ref, self.done_ref = now, self.done
            speed, eta = "compiled; measuring the rate", "ETA after the next chunk"
        else:
            el = now - self.t_ref
            rate = (self.done - self.done_ref) / el if el > 0 else float("nan")
            left = (self.total - self.done) / rate if rate > 0 else float("nan")
            speed, eta = f"{rate:8.1f} traj/s", f"ETA {left:6.0f} s"
        if self.done >= self.total:
            eta = "done"
            if first:
                speed = "one chunk, no rate measured"
        frac = self.converged / self.decided if self.decided else float("nan")
        msg = (f"{self.label}{self.done}/{self.total} runs "
               f"({100 * self.done / self.total:5.1f} %)  {speed}  {eta}  "
               f"converged {frac:5.1%}"
               + (f", {self.still} still converging" if self.still else "") + " (this session)")
        self._show(msg, final=self.done >= self.total, force=first)


def _choose_substeps(cfg, built, pattern, paths, root_key, ic_spec, rho_fric, prog=None):
    """Sweep-wide substeps for engine.substeps = auto: RK4 inside its accuracy regime for 90 %
    of the gain points (closed-loop spectral radius at IC 0); the rest are confirmed at finer
    steps by rule v2. Capped at MAX_AUTO_SUBSTEPS.

    With ``prog`` (the sweep's chunk program) the rates come from the program's own rate
    function (rate_element at run index g n_ic, i.e. IC 0 of gain point g) in padded batches of
    its compiled size: the program a sweep compiles anyway, so a cold run compiles one rate
    program, not two, and a warm one loads its stored trace instead of tracing a second one.
    Without it (radius, threshold), a jit(vmap) of the same rate of its own."""
    import jax
    import jax.numpy as jnp

    from ..integrate import choose_substeps
    from ..rate import closed_loop_rate
    from . import spec as S

    nG = S.n_gain_points(cfg)
    take = np.unique(np.linspace(0, nG - 1, min(nG, 512)).round().astype(np.int64))
    vals = S.gain_values(cfg, take)
    V = np.stack([vals[p] for p in paths], axis=-1) if paths else np.zeros((take.size, 0))
    problem, base, dtype = built.problem, built.gains, built.dtype

    if prog is not None:
        c = (take * S.n_ic(cfg)).astype(np.int32)
        B = prog.chunk_size
        rho = np.concatenate([_rates(prog, _pad(V[a:a + B], B), _pad(c[a:a + B], B),
                                     dtype)[:min(B, take.size - a)]
                              for a in range(0, take.size, B)])
    else:
        def rate(v):
            gains = element_gains(base, pattern, dict(zip(paths, v)))
            xi, _ = S.sample_ic(ic_spec, root_key, 0, built.p, built.n, dtype)
            y0 = S.state_from_xi(problem.trajectory, xi, ic_spec.family)
            return closed_loop_rate(problem, gains, y0, jnp.zeros((), dtype), built.controller)

        rho = np.asarray(jax.jit(jax.vmap(rate))(jnp.asarray(V, dtype)))
    rho = np.maximum(np.where(np.isfinite(rho), rho, 0.0), rho_fric)
    return min(MAX_AUTO_SUBSTEPS, choose_substeps(built.dt, float(np.quantile(rho, 0.9))))


#: cap of the automatic sweep-wide substep count (cost grows linearly with it).
MAX_AUTO_SUBSTEPS = 64


def sweep_gains(cfg, built, pattern):
    """The Gains of every gain point of a sweep (leaves with a leading axis of n_gain_points),
    from the one definition of a swept element's gains (element_gains)."""
    import jax
    import jax.numpy as jnp

    from . import spec as S
    vals = S.gain_values(cfg, np.arange(S.n_gain_points(cfg)))
    one = lambda v: element_gains(built.gains, pattern, v)
    if not vals:
        return jax.tree_util.tree_map(lambda a: a[None], one({}))
    return jax.jit(jax.vmap(one))({k: jnp.asarray(v, built.dtype) for k, v in vals.items()})


def per_gain_theorem3(cfg, built, pattern):
    """Theorem 3 margin and binding code at every gain point, from the CONTROLLER's model,
    plus mu1* (or its eta0 -> 0 limit when eta0 is optimised) for the plot."""
    import jax

    from .. import bounds as B
    from ..trajectory import velocity_bound

    p = built.p
    V_M = velocity_bound(built.problem.trajectory, cfg.base.simulation.T)
    consts = B.team_model_constants(built.problem.model.robot, V_M, p=p)
    bc = B.BoundConstants.from_model_constants(consts)
    variant, eta0 = cfg.thm3.variant, cfg.thm3.eta0
    G = sweep_gains(cfg, built, pattern)

    def one(g):
        return B.theorem3_margin(bc, dict(K_p=g.K_p, K_d=g.K_d, mu1=g.mu1, mu2=g.mu2, K=g.K),
                                 eta0=eta0, variant=variant)

    margin, binding = jax.jit(jax.vmap(one))(G)
    base_K_d = np.asarray(built.gains.K_d, float)
    Kb = np.asarray(built.gains.K, float)
    if eta0 is None:
        mu1s = float(np.max(B.mu1_inf(bc, base_K_d, Kb, variant=variant)))
        mu1_label = "mu1_inf (43) at eta0 -> 0"
    else:
        mu1s = float(np.max(B.mu1_star(bc, base_K_d, Kb, eta0=eta0, variant=variant)))
        mu1_label = f"mu1* (43) at eta0 = {eta0}"
    return (np.asarray(margin), np.asarray(binding).astype(np.int8), mu1s, mu1_label,
            [c.to_dict() for c in consts])


def sweep_inputs(cfg, built, prog=None):
    """What a sweep (or a radius study) derives from its config before the chunk program:
    (swept paths, coupling pattern (p, p, n), IC root key, friction time scale rho_fric,
    RK4 substeps per dt: the config's, or the sweep-wide choice for ``substeps: auto``, from
    ``prog``'s rate function when the chunk program is given, see _choose_substeps)."""
    paths, pattern, root_key, rho_fric = _program_inputs(cfg, built)
    # the sampled-data loop's plant steps per sample do not depend on the gains (build)
    substeps = (_choose_substeps(cfg, built, pattern, paths, root_key, cfg.initial, rho_fric,
                                 prog)
                if built.substeps_auto and built.problem.sampling is None else built.substeps)
    return paths, pattern, root_key, rho_fric, substeps


def build_base(cfg):
    """The sweep's base config built (jaxsync.build.build). With ``substeps: auto`` on the
    continuous loop the sweep chooses its substeps from its gain points (sweep_inputs), so the
    base's own stiffness estimate is skipped (built.rho NaN; built.substeps the friction time
    scale's count, the lower bound the size check then uses)."""
    from .. import build as B
    base = cfg.base
    chooses = base.simulation.substeps == "auto" and base.controller.sample_time is None
    return B.build(base, estimate_rate=not chooses)


def _program_inputs(cfg, built):
    """(swept paths, coupling pattern, IC root key, rho_fric): what the chunk program needs."""
    from . import spec as S
    return tuple(a.path for a in cfg.axes), built.pattern, S.ic_root_key(cfg.initial), \
        built.rho_fric


def run_sweep(cfg, out_dir: Path, **kw) -> int:
    """Run (or resume) a sweep into ``out_dir``; returns the exit code (0 done, 130/143
    interrupted). Raises ConfigError (exit 2) / StoreError (exit 2/3/75) for the CLI.

    SIGINT/SIGTERM are caught from the start (build and first compile included): a signal
    before the first chunk stops before any chunk is computed, one later after the chunk in
    flight; a second signal stops at once. In a multi-host job every early stop is reported to
    the other processes (:mod:`.multihost`)."""
    from . import multihost
    from .store import GracefulInterrupt, StoreError
    state = {"announced": False}
    with GracefulInterrupt() as stop:
        try:
            code = _run_sweep(cfg, out_dir, stop=stop, mh_state=state, **kw)
        except StoreError as exc:
            multihost.report_stop(exc.exit_code, str(exc), state["announced"])
            raise
        except BaseException as exc:
            multihost.report_stop(1, f"{type(exc).__name__}: {exc}", state["announced"])
            raise
        if code:
            multihost.report_stop(code, "interrupted", state["announced"])
        return code


def _run_sweep(cfg, out_dir: Path, *, stop, mh_state, argv=(), chunk_size=None,
               overwrite=False, allow_large=False, max_points=2_000_000, plot=True, devices=None,
               stream=None, shared_grace_s=None) -> int:
    """Build, open the store, compute this process's pending chunks, then report or assemble
    (the steps below, each a function); returns the exit code."""
    import jax

    from . import spec as S

    stream = stream or sys.stderr
    out_dir = Path(out_dir)
    built = build_base(cfg)
    S.check_size(cfg, allow_large=allow_large, max_points=max_points, substeps=built.substeps,
                 out_dir=out_dir)
    paths, pattern, root_key, rho_fric = _program_inputs(cfg, built)
    # The chunk grid (what the chunk files cover) is the requested chunk size; the compiled
    # batch is that rounded up to the device count (engine padding, never written). So the
    # grid does not depend on the device count: processes of a multi-host run with different
    # numbers of cores still agree on which chunk is whose.
    C = int(chunk_size or cfg.engine.chunk_size)
    prog = make_chunk_program(built, pattern, paths, cfg.initial, root_key, rho_fric, C, devices,
                              identity=S.sweep_fingerprint(cfg))
    n_proc, proc = jax.process_count(), jax.process_index()
    worker = n_proc > 1 and proc > 0
    # The chunk program compiles (or loads) while the rate program does the same and the
    # substeps are chosen; not in a multi-process run (each process compiles in step with the
    # others) and not for a folder whose sweep is finished (nothing to compute).
    prepared = (PreparedProgram(prog, len(paths), built.dtype)
                if n_proc == 1 and not (out_dir / "results.nc").exists() else None)
    substeps = sweep_inputs(cfg, built, prog)[4]
    store = _open_store(cfg, built, prog, C, substeps, out_dir, argv, overwrite, worker,
                        n_proc, mh_state)
    if prepared is not None:
        prepared.wait()
    try:
        computed, peer, progress = _compute_pending(cfg, built, prog, store, C, paths, substeps,
                                                    stop, n_proc, proc, stream)
        code = 0
        if n_proc > 1 and not worker and not stop.requested and peer is None:
            code = _wait_for_workers(store, stop, n_proc, stream, shared_grace_s)
        log.info("chunks_computed=%d", computed)
        code = _stop_code(stop, peer, code)
        if code:
            _print_resume(stop, worker, progress, store, S.n_total(cfg), argv, stream)
            return code
        if worker:
            from . import multihost
            multihost.report_done(computed)
            print(f"jaxsync sweep: process {proc} of {n_proc} finished its chunks; process 0 "
                  f"assembles results.nc", file=stream, flush=True)
            return code
        if not store.complete:
            return code
        counts = assemble(cfg, built, pattern, store, out_dir, substeps)
    finally:
        store.close()
    print(f"jaxsync sweep: wrote {out_dir / 'results.nc'}", file=stream, flush=True)
    print("jaxsync sweep: " + status_summary(counts, cfg.base.simulation.T), file=stream,
          flush=True)
    if plot:
        _plot(out_dir, stream)
    return code


def _open_store(cfg, built, prog, C, substeps, out_dir, argv, overwrite, worker, n_proc,
                mh_state):
    """The sweep's store: opened (lock, config, provenance) by process 0, attached to by a
    worker of a multi-host run; process 0 announces the chunk grid to the others."""
    from . import multihost
    from . import spec as S
    from .store import SweepStore
    sweep_id, N = S.sweep_fingerprint(cfg), S.n_total(cfg)
    n_chunks = -(-N // C)
    prov = provenance(sweep_id, argv, cfg.initial.seed, cfg.base.simulation.precision)
    prov.update(substeps=substeps, chunk_size=C, batch_per_call=prog.chunk_size, n_total=N,
                dt=built.dt, n_steps=built.n_steps)
    store = SweepStore(out_dir, sweep_id, n_chunks, C, N)
    if worker:
        multihost.attach_worker(store, out_dir, sweep_id, C)
    else:
        store.open(S.dump_sweep_yaml(cfg), S.config_dict(cfg), prov, overwrite=overwrite)
        if n_proc > 1:
            multihost.announce(sweep_id, C, n_chunks)
            mh_state["announced"] = True
    return store


def _compute_pending(cfg, built, prog, store, C, paths, substeps, stop, n_proc, proc, stream):
    """Compute and write this process's pending chunks, between chunks stopping on a signal
    or when another process stopped. Returns (chunks computed, the peer that stopped or None,
    the progress meter)."""
    from . import multihost
    from . import spec as S
    N, N_ic, n_chunks = S.n_total(cfg), S.n_ic(cfg), store.n_chunks
    if N > np.iinfo(np.int32).max:   # the chunk program takes the flat run index as int32
        from ..schema import ConfigError
        raise ConfigError(f"the sweep has {N} runs, more than {np.iinfo(np.int32).max}: split it")
    pending = store.pending()
    if n_proc > 1:
        # A process's share is fixed by chunk index, not by position in its pending list:
        # the processes scan the folder at different moments (another may already have
        # written a chunk), and a positional split would then skip or repeat chunks.
        pending = [r for r in pending if (r[0] // C) % n_proc == proc]
    log.info("sweep %s: %d runs, %d pending chunks of %d, substeps %d, %d device(s)",
             store.sweep_id, N, len(pending), C, substeps, prog.n_devices)
    print(f"jaxsync sweep {cfg.name}: {N} runs ({S.n_gain_points(cfg)} gain sets x {N_ic} "
          f"ICs), {len(pending)} of {n_chunks} chunks to compute, {prog.n_devices} device(s), "
          f"dt {built.dt:g} s x {substeps} substeps, T {cfg.base.simulation.T:g} s",
          file=stream, flush=True)
    if n_proc > 1:   # this process's share only (the others report their own)
        progress = Progress(sum(g1 - g0 for g0, g1 in pending), 0, stream,
                            label=f"process {proc} of {n_proc}: ")
    else:
        progress = Progress(N, store.completed_count(), stream)
    computed, peer = 0, None
    for g0, g1 in pending:
        if stop.requested:
            break
        if n_proc > 1 and (peer := multihost.peer_stopped()) is not None:
            break
        g = np.arange(g0, g1, dtype=np.int64)
        a, c = g // N_ic, g % N_ic
        vals = S.gain_values(cfg, a)
        V = np.stack([vals[p] for p in paths], axis=-1) if paths else np.zeros((g.size, 0))
        # the flat run index: the chunk program takes the IC index from it (g mod n_ic) and
        # seeds the run's measurement noise with it (docs/sampled.md)
        out = compute_chunk(prog, V, g.astype(np.int32), substeps, built.dt, built.dtype)
        arrays = {k: out[k].astype(dt) for k, dt in RESULT_FIELDS.items()}
        store.write_chunk(g0, arrays)
        computed += 1
        progress.update(g1 - g0, arrays["status"])
    return computed, peer, progress


def _wait_for_workers(store, stop, n_proc, stream, shared_grace_s):
    from . import multihost
    return multihost.wait_for_workers(
        store, stop, n_proc, stream,
        grace_s=multihost.SHARED_GRACE_S if shared_grace_s is None else shared_grace_s)


def _stop_code(stop, peer, code: int) -> int:
    """The exit code after the chunk loop: a signal's, or that of another process that was
    interrupted (another process's failure is raised as its error)."""
    if stop.requested:
        return stop.exit_code
    if peer is not None:
        if peer[1] not in EXIT_INTERRUPTED:
            from . import multihost
            raise multihost.stopped_error(peer)
        return peer[1]
    return code


def _print_resume(stop, worker, progress, store, N, argv, stream) -> None:
    stop.settle()        # this line reports the stop: a later signal must not add another
    what = ("interrupted after the chunk in flight" if stop.requested else
            "another process was interrupted")
    saved = (f"this process saved {progress.done}/{progress.total} runs of its share"
             if worker else f"{store.completed_count()}/{N} runs are saved")
    print(f"jaxsync sweep: {what}; {saved}. Resume with: jaxsync "
          + shlex.join(str(a) for a in (argv or ["sweep", "..."])), file=stream, flush=True)


def _plot(out_dir, stream) -> None:
    try:
        from ..plots import plot_run_dir
        for pth in plot_run_dir(out_dir):
            print(f"jaxsync sweep: figure {pth}", file=stream, flush=True)
    except ImportError:
        pass


def ic_vectors(cfg, built) -> dict:
    """The initial condition of every IC index as stored in results.nc: {"e0", "e_dot0",
    "q_tilde0", "z0"} -> (n_ic, p, n) float64 arrays (docs/conventions.md), drawn by
    ``sample_ic`` exactly as the chunk program draws them. The state of IC c is q = q_d(0) +
    e0, q_dot = q_dot_d(0) + e_dot0, q_hat = q - q_tilde0, v_hat = q_dot - z0 (for the
    realistic family q_tilde0 = 0 and z0 = q_dot(0): the observer starts measured)."""
    import jax
    import jax.numpy as jnp

    from . import spec as S
    spec, p, n, dtype = cfg.initial, built.p, built.n, built.dtype
    key = S.ic_root_key(spec)
    traj = built.problem.trajectory

    def one(c):
        xi, _ = S.sample_ic(spec, key, c, p, n, dtype)
        if spec.family == "full":
            return xi
        y = S.state_from_xi(traj, xi, spec.family)
        return jnp.stack([xi[0], xi[1], jnp.zeros_like(xi[0]), y.q_dot])

    xi = np.asarray(jax.jit(jax.vmap(one))(jnp.arange(S.n_ic(cfg), dtype=jnp.int32)),
                    np.float64)
    return {name: xi[:, k] for k, name in enumerate(("e0", "e_dot0", "q_tilde0", "z0"))}


def dataset_metadata(cfg, dims) -> tuple:
    """(var_attrs, coords) of results.nc: CF units/long_name/flags of every per-run field,
    per-gain variable and coordinate (jaxsync.sweep.store.cf, from the table in
    jaxsync.codes)."""
    from . import spec as S
    from .store.cf import axis_attrs, cf_attrs
    var_attrs = {}
    for name in RESULT_FIELDS:
        try:
            var_attrs[name] = cf_attrs(name)
        except KeyError as exc:
            # a field without its entry in codes.RESULT_FIELD_ATTRS (tests/test_results_cf.py
            # catches it): the finished sweep is still assembled; `jaxsync check` reports it
            log.warning("%s", exc.args[0])
            var_attrs[name] = {"long_name": name}
    for name in ("thm3_margin", "thm3_binding", "outside_thm3", "computed"):
        var_attrs[name] = cf_attrs(name)
    coords = {}
    for ax in cfg.axes:
        cdim = ax.name if cfg.combine == "grid" else "point"
        coords[ax.name] = (cdim, np.asarray(ax.values), axis_attrs(ax.path, ax.spacing))
    coords["ic"] = ("ic", np.arange(S.n_ic(cfg)), cf_attrs("ic"))
    coords["ic_radius"] = ("ic", S.ic_radii(cfg.initial), cf_attrs("ic_radius"))
    return var_attrs, coords


def status_summary(counts: dict, horizon: float) -> str:
    """One line of status counts ({name: count}, codes.Status order), and how many runs
    are still converging at the horizon (they need a longer simulation.T, docs/status.md)."""
    order = [s.name for s in Status if counts.get(s.name)]
    line = "status counts: " + ", ".join(f"{counts[k]} {k}" for k in order)
    n_still = int(counts.get(Status.STILL_CONVERGING.name, 0))
    if n_still:
        line += (f"; {n_still} run{'s' if n_still != 1 else ''} still converging at "
                 f"T = {horizon:g} s need a longer horizon (raise simulation.T)")
    return line


def assemble(cfg, built, pattern, store, out_dir: Path, substeps: int):
    """Assemble verified chunks into results.nc with the per-gain Theorem 3 margin, the IC
    vectors and CF metadata on every variable (docs/sweeps.md, results.nc); returns the status
    counts ({name: count})."""
    from . import spec as S
    from .store.cf import cf_attrs

    margin, binding, mu1s, mu1_label, consts = per_gain_theorem3(cfg, built, pattern)
    shape = S.grid_shape(cfg)
    dims = list(S.dims(cfg))
    gshape = shape[:-1]
    var_attrs, coords = dataset_metadata(cfg, dims)
    coords["robot"] = ("robot", np.arange(built.p, dtype=np.int32), cf_attrs("robot"))
    coords["joint"] = ("joint", np.arange(built.n, dtype=np.int32), cf_attrs("joint"))
    extra = {k: (("ic", "robot", "joint"), v, cf_attrs(k))
             for k, v in ic_vectors(cfg, built).items()}
    per_gain = {"thm3_margin": margin.reshape(gshape), "thm3_binding": binding.reshape(gshape),
                "outside_thm3": (margin <= 0).reshape(gshape)}
    g = cfg.base.gains
    status = store.load_all()["status"]
    counts = {Status(int(k)).name: int(v) for k, v in zip(*np.unique(status, return_counts=True))}
    attrs = dict(Conventions="CF-1.8",
                 title=f"jaxsync sweep {cfg.name}: per-run results (docs/sweeps.md)",
                 sweep_id=S.sweep_fingerprint(cfg), config_yaml=S.dump_sweep_yaml(cfg),
                 thm3_variant=cfg.thm3.variant,
                 thm3_eta0_optimised=int(cfg.thm3.eta0 is None),
                 thm3_mu1_star=mu1s, thm3_mu1_label=mu1_label,
                 model_constants=json.dumps(consts),
                 base_gains=json.dumps(dict(K_p=g.K_p, K_d=g.K_d, mu1=g.mu1, mu2=g.mu2,
                                            coupling=g.coupling, topology=cfg.base.coupling.topology)),
                 ic_family=cfg.initial.family,
                 ic_observer="explicit" if cfg.initial.family == "full" else "measured",
                 horizon=float(cfg.base.simulation.T), dt=float(built.dt),
                 n_steps=int(built.n_steps), substeps=int(substeps),
                 status_counts=json.dumps(counts),
                 provenance=(out_dir / "provenance.json").read_text())
    if cfg.thm3.eta0 is not None:
        attrs["thm3_eta0"] = float(cfg.thm3.eta0)
    store.update_provenance({"status_counts": counts,
                             "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
    store.assemble_netcdf(out_dir / "results.nc", dims, shape, coords, per_gain, attrs,
                          var_attrs=var_attrs, extra_vars=extra)
    return counts
