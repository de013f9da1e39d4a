"""Benchmark: one closed loop (two Pelicans, observer-based, friction-free plant, 5 s at 1 ms).

Side by side in one run: jaxsync (jit; compile time reported apart from run time), an independent
NumPy RK4 of the same equations (benchmarks/numpy_reference.py) and scipy's solve_ivp (RK45, rtol
1e-8, atol 1e-10: step 1 of docs/sweeps.md#an-honest-procedure-for-empirical-regions) on the NumPy
vector field. Prints a table and writes benchmarks/results/closed_loop.json.

    python benchmarks/closed_loop.py [--repeats 5]
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(HERE / "results" / "closed_loop.json"))
    args = ap.parse_args()

    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from scipy.integrate import solve_ivp

    import numpy_reference as R
    from jaxsync.coupling import coupling_gains, topology_pattern
    from jaxsync.metrics import Thresholds
    from jaxsync.robots import Pelican, no_friction
    from jaxsync.simulate import simulate_jit
    from jaxsync.trajectory import PelicanBenchmark
    from jaxsync.types import Disturbance, Gains, Problem, State, Team

    T, dt = 5.0, 1e-3
    n_steps = int(round(T / dt))
    stack = lambda ts: jax.tree_util.tree_map(lambda *x: jnp.stack(x), *ts)
    team = Team(robot=stack([Pelican.default()] * 2), friction=stack([no_friction(2)] * 2))
    z = jnp.zeros((2, 2))
    prob = Problem(plant=team, model=team, trajectory=PelicanBenchmark.default(),
                   disturbance=Disturbance(z, z, z, z), exact_model=True)
    K = coupling_gains(jnp.asarray(topology_pattern("all_to_all", 2)), jnp.asarray(1.0), 2)
    g = Gains(K_p=jnp.full((2,), 10.0), K_d=jnp.full((2,), 1.0), mu1=jnp.asarray(50.25),
              mu2=jnp.asarray(6700.0), K=K, friction_comp=jnp.asarray(0.0))
    e0 = np.array([[0.3, -0.2], [-0.2, 0.4]])
    z0 = np.array([[2.0, -2.0], [-1.0, 1.5]])
    q_d0 = np.asarray(PelicanBenchmark.default().evaluate(0.0)[0])
    q0 = q_d0 + e0
    y0 = State(q=jnp.asarray(q0), q_dot=z, q_hat=jnp.asarray(q0), v_hat=-jnp.asarray(z0))
    thr = Thresholds(1e-3, 1e-3, 1.0, 1e10)
    kw = dict(controller="observer", n_steps=n_steps, record_every=0)

    rows = []
    # jaxsync: compile apart (ahead-of-time lower+compile), then the compiled call.
    t0 = time.perf_counter()
    compiled = simulate_jit.lower(prob, g, y0, dt, thr, substeps=1, **kw).compile()
    t_compile = time.perf_counter() - t0
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        m, _ = compiled(prob, g, y0, dt, thr, substeps=1)
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t0)
    t_jax = float(np.median(times))
    rows.append(dict(impl="jaxsync jit (RK4)", compile_s=t_compile, run_s=t_jax))

    par = dict(th=R.pelican_theta(), Kp=np.full(2, 10.0), Kd=np.full(2, 1.0), mu1=50.25,
               mu2=6700.0, K=np.asarray(K), fc=0.0,
               F={k: np.zeros(2) for k in ("B_v", "B_f1", "w1", "B_f2", "w2")})
    y0_np = np.stack([q0, np.zeros((2, 2)), q0, -z0])
    t0 = time.perf_counter()
    y_np = R.rk4(y0_np, par, dt, n_steps)
    t_np = time.perf_counter() - t0
    rows.append(dict(impl="numpy RK4 (same equations)", compile_s=0.0, run_s=t_np))

    f = lambda t, v: R.field(t, v.reshape(4, 2, 2), par).ravel()
    t0 = time.perf_counter()
    sol = solve_ivp(f, (0.0, T), y0_np.ravel(), method="RK45", rtol=1e-8, atol=1e-10)
    t_sp = time.perf_counter() - t0
    rows.append(dict(impl=f"scipy solve_ivp RK45 (rtol 1e-8, {sol.nfev} f-evals)", compile_s=0.0,
                     run_s=t_sp))

    # Agreement of the three final states (a sanity check that they computed the same thing).
    m_full, tr = simulate_jit(prob, g, y0, dt, thr, controller="observer", n_steps=n_steps,
                              substeps=1, record_every=n_steps)
    y_jax = np.stack([np.asarray(tr[k][-1]) for k in ("q", "q_dot", "q_hat", "v_hat")])
    agree_np = float(np.max(np.abs(y_jax - y_np)))
    agree_sp = float(np.max(np.abs(y_jax.ravel() - sol.y[:, -1])))

    steps = n_steps
    print(f"closed loop: 2 Pelicans, observer-based, T = {T} s, dt = {dt} s ({steps} RK4 steps)")
    print(f"{'implementation':52s} {'compile [s]':>11s} {'run [s]':>9s} {'steps/s':>10s} {'vs jaxsync':>10s}")
    for r in rows:
        r["steps_per_s"] = steps / r["run_s"]
        r["slowdown_vs_jaxsync"] = r["run_s"] / t_jax
        print(f"{r['impl']:52s} {r['compile_s']:11.2f} {r['run_s']:9.4f} {r['steps_per_s']:10.3g} "
              f"{r['slowdown_vs_jaxsync']:10.1f}x")
    print(f"max |jaxsync - numpy| at T: {agree_np:.2e};  max |jaxsync - scipy| at T: {agree_sp:.2e}")
    out = dict(benchmark="closed_loop", T=T, dt=dt, steps=steps, rows=rows,
               agreement=dict(numpy=agree_np, scipy=agree_sp),
               machine=dict(platform=platform.platform(), python=platform.python_version(),
                            jax=jax.__version__, numpy=np.__version__,
                            devices=[str(d) for d in jax.devices()]))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
