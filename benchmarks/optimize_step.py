"""What one gradient step of the gain optimiser costs (jaxsync/optimize, docs/gradients.md).

The objective of configs/pelican_pair.yaml in the sampled-data loop (Ts = dt = 1 ms, friction
on, ROS2 x 2, measurement noise 1e-4 rad, a 2^16-count encoder (straight-through gradient),
tau_max = 100 N m): B runs (realistic ICs, radius 0.5) x T seconds. For 2, 4 and 8 free gains
(2: K_p, K_d; 4: + mu1, mu2; 8: K_p[1], K_p[2], K_d[1], K_d[2], mu1, mu2, coupling[1],
coupling[2]) it times

  forward   value_and_grad(mode="forward"): vmap of jvp over the k basis tangents
  reverse   value_and_grad(mode="reverse"): checkpointed blocks of ~sqrt(n_steps) steps
  FD        central differences with the sweep engine's program: jit(vmap(simulate)) over
            the (2k + 1) B runs of one step (what a derivative-free or FD optimiser pays)

against ONE forward simulation: jit(vmap(simulate)) of the B runs (the sweep engine's
element), and the objective's own forward pass (make_loss, no derivative). Compile (AOT
``.lower().compile()``) and run (best of ``--repeat``) apart; memory: XLA's
``memory_analysis()`` of each compiled program (temporaries + arguments + outputs).

    python benchmarks/optimize_step.py [--runs 64] [--T 5.0] [--quick] [--out FILE.json]

--quick: 8 runs x 0.5 s. Prints a table (with /proc/loadavg: the machine may be shared) and
writes benchmarks/results/optimize_step.json.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _loadavg():
    try:
        return Path("/proc/loadavg").read_text().split()[:3]
    except OSError:
        return ["?"] * 3


def _mem(comp):
    try:
        m = comp.memory_analysis()
        return int(m.temp_size_in_bytes + m.argument_size_in_bytes + m.output_size_in_bytes)
    except Exception:       # not every backend reports it
        return -1


def _timed(comp, args, repeat):
    import jax
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(comp(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def _aot(fn, args):
    t0 = time.perf_counter()
    comp = fn.lower(*args).compile()
    return comp, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=64)
    ap.add_argument("--T", type=float, default=5.0)
    ap.add_argument("--quick", action="store_true", help="8 runs x 0.5 s")
    ap.add_argument("--params", default="2,4,8")
    ap.add_argument("--modes", default="forward,reverse,fd")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/optimize_step.json"))
    a = ap.parse_args(argv)
    if a.quick:
        a.runs, a.T = 8, 0.5

    from jaxsync.runtime import setup_jax
    setup_jax()
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxsync.build import build
    from jaxsync.config import load_run_config
    from jaxsync.optimize import (FreeParam, Parametrisation, Weights, gains_from_x, make_batch,
                                  make_loss, start_values, value_and_grad)
    from jaxsync.simulate import simulate
    from jaxsync.sweep import spec as S

    load0 = _loadavg()
    cfg = load_run_config(str(ROOT / "configs/pelican_pair.yaml"), [
        "controller.sample_time=1e-3", "simulation.dt=1e-3", f"simulation.T={a.T}",
        f"verdict.window={min(1.0, a.T / 2)}", "measurement.noise_std=1e-4",
        "measurement.encoder_counts=65536", "actuator.tau_max=100.0"])
    built = build(cfg)
    n_steps = built.n_steps
    ic = S.InitialSpec(family="realistic", radii=(0.5,), count=a.runs, seed=0)
    batch = make_batch(built, ic, S.ic_root_key(ic), np.arange(a.runs))
    weights = Weights(ise_e=1.0, ise_pair=1.0, effort=1e-4, saturation=1.0, ultimate=1.0)
    inf = math.inf
    sets = {
        2: (FreeParam("K_p", None, 0.1, 1e3), FreeParam("K_d", None, 0.01, 1e2)),
        4: (FreeParam("K_p", None, 0.1, 1e3), FreeParam("K_d", None, 0.01, 1e2),
            FreeParam("mu1", None, 1.0, inf), FreeParam("mu2", None, 10.0, inf)),
        8: (FreeParam("K_p", 0, 0.1, 1e3), FreeParam("K_p", 1, 0.1, 1e3),
            FreeParam("K_d", 0, 0.01, 1e2), FreeParam("K_d", 1, 0.01, 1e2),
            FreeParam("mu1", None, 1.0, inf), FreeParam("mu2", None, 10.0, inf),
            FreeParam("coupling", 0, 1e-3, 1e2), FreeParam("coupling", 1, 1e-3, 1e2)),
    }
    ks = [int(k) for k in a.params.split(",")]
    modes = a.modes.split(",")

    # one forward simulation: the sweep engine's element (simulate) vmapped over the batch
    thr = built.thresholds

    def sim_batch(gains_rows, y0):
        def one(g, y, r):
            prob = built.problem
            import dataclasses
            prob = dataclasses.replace(prob, sampling=dataclasses.replace(prob.sampling, run=r))
            m, _ = simulate(prob, g, y, built.dt, thr, controller=built.controller,
                            n_steps=n_steps, substeps=built.substeps)
            return m.ise
        runs = jnp.arange(y0.q.shape[0], dtype=jnp.int32) % a.runs
        return jax.vmap(one)(gains_rows, y0, runs)

    def rows_of(par, X, reps):
        """gains (reps * B rows) for the x rows X (reps, k), each repeated over the batch."""
        g = jax.vmap(lambda x: gains_from_x(par, built.gains, built.pattern, x))(X)
        return jax.tree_util.tree_map(lambda l: jnp.repeat(l, a.runs, axis=0), g), \
            jax.tree_util.tree_map(lambda l: jnp.tile(l, (reps,) + (1,) * (l.ndim - 1)),
                                   batch.y0)

    rows = []
    par2 = Parametrisation(sets[2])
    X1 = jnp.asarray(start_values(par2, built.gains, built.pattern))[None]
    g1, y1 = rows_of(par2, X1, 1)
    comp, c_s = _aot(jax.jit(sim_batch), (g1, y1))
    t_sim = _timed(comp, (g1, y1), a.repeat)
    rows.append(dict(case="one forward simulation (jit(vmap(simulate)))", k=0, compile_s=c_s,
                     run_s=t_sim, mem_bytes=_mem(comp)))
    print(f"sim: compile {c_s:.1f} s, run {t_sim:.3f} s", flush=True)

    for k in ks:
        par = Parametrisation(sets[k])
        loss = make_loss(built, par, weights, n_steps=n_steps)
        u0 = jnp.asarray(par.to_u(start_values(par, built.gains, built.pattern)))
        if k == ks[0]:
            comp, c_s = _aot(jax.jit(loss), (u0, batch))
            t = _timed(comp, (u0, batch), a.repeat)
            rows.append(dict(case="objective, forward only (make_loss)", k=k, compile_s=c_s,
                             run_s=t, mem_bytes=_mem(comp)))
            print(f"loss k={k}: compile {c_s:.1f} s, run {t:.3f} s", flush=True)
        grads = {}
        for mode in modes:
            if mode == "fd":
                X = jnp.asarray(start_values(par, built.gains, built.pattern))
                Xs = jnp.concatenate([X[None], X[None] * (1 + 1e-6 * jnp.eye(k)),
                                      X[None] * (1 - 1e-6 * jnp.eye(k))])
                g, y = rows_of(par, Xs, 2 * k + 1)
                comp, c_s = _aot(jax.jit(sim_batch), (g, y))
                t = _timed(comp, (g, y), a.repeat)
                case = f"FD, {2 * k + 1} simulations"
            else:
                f = jax.jit(value_and_grad(loss, mode))
                comp, c_s = _aot(f, (u0, batch))
                t = _timed(comp, (u0, batch), a.repeat)
                (l, aux), gr = comp(u0, batch)
                grads[mode] = np.asarray(gr)
                case = f"{mode}" + (f" (block {loss.block})" if mode == "reverse" else "")
            rows.append(dict(case=case, k=k, compile_s=c_s, run_s=t, mem_bytes=_mem(comp)))
            print(f"k={k} {case}: compile {c_s:.1f} s, run {t:.3f} s", flush=True)
        if "forward" in grads and "reverse" in grads:
            d = float(np.max(np.abs(grads["forward"] - grads["reverse"]))
                      / np.max(np.abs(grads["reverse"])))
            rows[-1]["fwd_rev_rel_diff"] = d
    for r in rows:
        r["x_one_sim"] = r["run_s"] / t_sim
    load1 = _loadavg()
    print(f"gradient step: {a.runs} runs x {a.T} s at 1 ms (sampled loop, Ts = 1 ms, ROS2 x "
          f"{built.substeps}), {jax.device_count()} {jax.default_backend()} device(s), "
          f"{platform.processor() or platform.machine()}; loadavg before {' '.join(load0)}, "
          f"after {' '.join(load1)} ({os.cpu_count()} cores)")
    print(f"{'case':48s} {'k':>2s} {'compile s':>9s} {'run s':>8s} {'x 1 sim':>8s} "
          f"{'memory MB':>9s}")
    for r in rows:
        print(f"{r['case']:48s} {r['k']:2d} {r['compile_s']:9.1f} {r['run_s']:8.3f} "
              f"{r['x_one_sim']:8.2f} {r['mem_bytes'] / 1e6:9.1f}")
    out = dict(runs=a.runs, T=a.T, dt=1e-3, Ts=1e-3, n_steps=n_steps, rows=rows,
               loadavg_before=load0, loadavg_after=load1, machine=platform.platform(),
               cpu_count=os.cpu_count(), backend=jax.default_backend())
    from jaxsync.runtime import atomic_write
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    atomic_write(a.out, json.dumps(out, indent=1))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
