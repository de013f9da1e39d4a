"""Sweep engine: fixed-shape chunks of (gain set, initial condition) pairs through one
``jit(vmap(...))`` program, sharded over all local devices, confirmed by rule v2, persisted by
the store, assembled into results.nc.

One compile per sweep: every chunk (the last one padded), and every finer-step confirmation
batch, has the same shapes; the RK4 substep count is a traced per-element argument.
"""
from __future__ import annotations

import json
import logging
import math
import os
import platform
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..labels import METRIC_RTOL, confirmation_substeps, needs_confirmation, rule_v2
from ..metrics import Status

log = logging.getLogger("jaxsync.sweep")

__all__ = ["SWEEPABLE", "element_gains", "ChunkProgram", "run_sweep", "RESULT_FIELDS",
           "MAX_CONFIRM_SUBSTEPS"]

#: gain paths a sweep may vary; gains.scale multiplies K_d, mu1 and mu2 jointly.
SWEEPABLE = ("gains.K_p", "gains.K_d", "gains.mu1", "gains.mu2", "gains.coupling", "gains.scale")
#: finer-step confirmations above this many substeps per dt are not run; such elements keep
#: UNDER_RESOLVED (bounded) or UNDECIDED (blown up) instead of an unconfirmed verdict.
MAX_CONFIRM_SUBSTEPS = 1024
#: per-run arrays written to every chunk and to results.nc, with their dtypes.
RESULT_FIELDS = {
    "status": np.uint8, "peak_s_c": np.float64, "final_s_c": np.float64, "s_c0": np.float64,
    "window_max": np.float64, "decay_rate": np.float64, "ise": np.float64,
    "peak_tau": np.float64, "final_e": np.float64, "peak_e_pair": np.float64,
    "t_fail": np.float64, "last_above": np.float64, "h_rho": np.float64,
    "confirmed": np.uint8, "substeps": np.int32,
}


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
    return Gains(K_p=K_p, K_d=K_d, mu1=mu1, mu2=mu2, K=K, friction_comp=base.friction_comp)


@dataclass
class ChunkProgram:
    """The compiled per-chunk computation and what it closes over (all traced inputs)."""

    fn: Callable
    chunk_size: int
    n_devices: int
    sharding: Any


def make_chunk_program(built, pattern, paths, ic_spec, root_key, rho_fric: float,
                       chunk_size: int, devices=None) -> ChunkProgram:
    """Build jit(vmap(element)) for a sweep, sharded over ``devices`` along the batch axis.

    The element function maps (swept values, ic index, substeps) -> result fields."""
    import jax
    import jax.numpy as jnp
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    from ..simulate import closed_loop_rate, simulate
    from . import spec as S

    problem, base, thr = built.problem, built.gains, built.thresholds
    dtype = built.dtype
    n_steps, controller, dt = built.n_steps, built.controller, built.dt
    p, n = built.p, built.n

    def element(vals, c, substeps):
        gains = element_gains(base, pattern, dict(zip(paths, vals)))
        xi, radius = S.sample_ic(ic_spec, root_key, c, p, n, dtype)
        y0 = S.state_from_xi(problem.trajectory, xi, ic_spec.family)
        rho = jnp.maximum(closed_loop_rate(problem, gains, y0, jnp.zeros((), dtype), controller),
                          jnp.asarray(rho_fric, dtype))
        m, _ = simulate(problem, gains, y0, dt, thr, controller=controller, n_steps=n_steps,
                        substeps=substeps)
        h = dt / substeps.astype(dtype)
        return dict(status=m["status"], peak_s_c=m["peak_s_c"], final_s_c=m["final_s_c"],
                    s_c0=m["s_c0"], window_max=m["window_max"], decay_rate=m["decay_rate"],
                    ise=m["ise"], peak_tau=jnp.max(m["peak_tau"]), final_e=jnp.max(m["final_e"]),
                    peak_e_pair=jnp.max(m["peak_e_pair"]), t_fail=m["t_fail"],
                    last_above=m["last_above"], h_rho=h * rho, rho=rho, radius=radius)

    devices = list(devices) if devices is not None else jax.local_devices()
    nd = len(devices)
    chunk_size = int(math.ceil(chunk_size / nd) * nd)  # shards must be equal
    mesh = Mesh(np.array(devices), ("batch",))
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    fn = jax.jit(jax.vmap(element), in_shardings=(sharding, sharding, sharding),
                 out_shardings=sharding)
    return ChunkProgram(fn=fn, chunk_size=chunk_size, n_devices=nd, sharding=sharding)


def _call(prog: ChunkProgram, vals: np.ndarray, c: np.ndarray, substeps: np.ndarray, dtype):
    """Run the program on one padded batch; returns numpy arrays."""
    import jax
    import jax.numpy as jnp
    args = (jnp.asarray(vals, dtype), jnp.asarray(c, jnp.int32), jnp.asarray(substeps, jnp.int32))
    args = jax.device_put(args, prog.sharding)
    out = prog.fn(*args)
    return {k: np.asarray(v) for k, v in out.items()}


def _pad(a: np.ndarray, size: int):
    if a.shape[0] == size:
        return a
    reps = np.repeat(a[-1:], size - a.shape[0], axis=0)
    return np.concatenate([a, reps], axis=0)


def compute_chunk(prog: ChunkProgram, vals: np.ndarray, c: np.ndarray, substeps: int, dt: float,
                  dtype) -> dict:
    """Main run + rule-v2 confirmation of flagged rows for one chunk of ``len(c)`` valid rows.

    vals: (rows, n_axes) swept values; c: (rows,) IC indices. Padded rows (the last chunk)
    are computed but never returned."""
    rows = c.shape[0]
    C = prog.chunk_size
    sub0 = np.full((C,), substeps, np.int32)
    out = _call(prog, _pad(vals, C), _pad(c, C), sub0, dtype)
    out = {k: v[:rows] for k, v in out.items()}
    out["confirmed"] = np.zeros(rows, np.uint8)
    out["substeps"] = np.full(rows, substeps, np.int32)
    h = dt / substeps
    flag = needs_confirmation(out["status"], h, out["rho"])
    # Rule v2 applies to blow-ups and to under-resolved steps; bad-input rows keep their code.
    flag &= out["status"] < Status.SINGULAR_INERTIA
    idx = np.nonzero(flag)[0]
    if idx.size:
        s1 = np.empty(idx.size, np.int32)
        for k, i in enumerate(idx):
            s1[k] = confirmation_substeps(dt, substeps, float(out["rho"][i]))[0]
        runnable = s1 * 2 <= MAX_CONFIRM_SUBSTEPS
        too_fine = idx[~runnable]
        out["status"][too_fine] = np.where(out["status"][too_fine] == Status.DIVERGED,
                                           Status.UNDECIDED, Status.UNDER_RESOLVED)
        idx, s1 = idx[runnable], s1[runnable]
        for start in range(0, idx.size, C):
            sel, ss = idx[start:start + C], s1[start:start + C]
            r1 = _call(prog, _pad(vals[sel], C), _pad(c[sel], C), _pad(ss, C), dtype)
            r2 = _call(prog, _pad(vals[sel], C), _pad(c[sel], C), _pad(2 * ss, C), dtype)
            k = sel.size
            final = rule_v2(out["status"][sel], out["peak_s_c"][sel], r1["status"][:k],
                            r1["peak_s_c"][:k], r2["status"][:k])
            # Keep the most accurate (h1/2) metrics of confirmed rows, with the rule-v2 status.
            for key in r2:
                out[key][sel] = r2[key][:k]
            out["status"][sel] = final
            out["confirmed"][sel] = 1
            out["substeps"][sel] = 2 * ss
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
    for mod in ("scipy", "optax", "xarray", "diffrax"):
        try:
            versions[mod] = __import__(mod).__version__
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
