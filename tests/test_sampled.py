"""The sampled-data loop (docs/sampled.md): encoder, actuator, ROS2 plant step, Ts -> 0, and the
forward-Euler observer's sampling limit against its analytic edge."""
from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsync.backend import ARRAY
from jaxsync.build import build
from jaxsync.closed_loop import ContextView, make_context
from jaxsync.config import ConfigError, load_run_config
from jaxsync.sampled import (actuator, euler_observer_stable, measure, plant_force,
                             plant_step_rk4, plant_step_ros2)
from jaxsync.types import Sampling

PELICAN = "configs/pelican_pair.yaml"


def _sampling(p=2, n=2, **kw):
    z = jnp.zeros((p, n))
    base = dict(k=1, noise_std=z, enc_step=z, tau_max=jnp.full((p, n), jnp.inf),
                rate_max=jnp.full((p, n), jnp.inf), key=jax.random.key_data(jax.random.PRNGKey(0)))
    base.update(kw)
    return Sampling(**base)


# ------------------------------------------------------------------ encoder and actuator

def test_quantized_positions_are_multiples_of_the_encoder_step():
    step = 2 * math.pi / 4096
    smp = _sampling(enc_step=jnp.full((2, 2), step), noise_std=jnp.full((2, 2), 1e-3),
                    noisy=True, quantized=True)
    q = jnp.asarray([[0.1234567, -1.7654321], [3.0001, 1e-5]])
    for j in range(5):
        y = np.asarray(measure(q, smp, j))
        counts = y / step
        # y = step * round(.): the quotient is an integer up to the rounding of one division
        np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-9)
        assert np.all(np.abs(y - np.asarray(q)) < 1e-3 * 6 + step)


def test_noise_is_reproducible_and_independent_across_samples_and_runs():
    sigma = 2e-3
    smp = _sampling(noise_std=jnp.full((2, 2), sigma), noisy=True)
    q = jnp.zeros((2, 2))
    a, b = measure(q, smp, 7), measure(q, smp, 7)
    np.testing.assert_array_equal(a, b)                      # same key, same sample: same
    assert not np.allclose(measure(q, smp, 8), a)             # another sample: different
    other = dataclasses.replace(smp, run=jnp.asarray(1, jnp.int32))
    assert not np.allclose(measure(q, other, 7), a)           # another run: different


def test_noise_sample_variance_matches_sigma_squared():
    sigma, N = 1e-3, 20000
    smp = _sampling(p=1, n=1, noise_std=jnp.full((1, 1), sigma), noisy=True)
    q = jnp.full((1, 1), 0.3)
    y = jax.vmap(lambda j: measure(q, smp, j))(jnp.arange(N))[:, 0, 0] - 0.3
    ratio = float(jnp.var(y, ddof=1)) / sigma**2
    # (N - 1) s^2 / sigma^2 ~ chi^2_{N-1}: s^2 / sigma^2 has standard deviation sqrt(2/(N-1))
    # = 0.01; 5 of those is a tolerance a correct generator fails with probability ~6e-7.
    CHI2_TOL = 5 * math.sqrt(2 / (N - 1))
    assert abs(ratio - 1) < CHI2_TOL
    assert abs(float(jnp.mean(y))) < 5 * sigma / math.sqrt(N)


def test_actuator_rate_limit_then_saturation():
    smp = _sampling(tau_max=jnp.full((2, 2), 2.0), rate_max=jnp.full((2, 2), 100.0),
                    saturated=True, rate_limited=True)
    last = jnp.asarray([[0.0, 1.95], [-1.0, 0.0]])
    cmd = jnp.asarray([[5.0, 5.0], [-1.05, 0.01]])
    tau, sat = actuator(cmd, last, smp, 1e-3)
    # rate: |tau - last| <= 0.1; then |tau| <= 2
    np.testing.assert_allclose(tau, [[0.1, 2.0], [-1.05, 0.01]], rtol=0, atol=1e-15)
    assert bool(sat)
    tau, sat = actuator(jnp.ones((2, 2)), jnp.ones((2, 2)), smp, 1e-3)
    assert not bool(sat)


@pytest.mark.slow
def test_applied_torque_never_exceeds_tau_max_and_saturation_is_reported(tmp_path):
    from jaxsync.runner import simulate_built
    b = build(load_run_config(PELICAN, ["controller.sample_time=0.001", "actuator.tau_max=[[40.0, 3.0], [40.0, 3.0]]",
                                        "simulation.T=0.5", "verdict.window=0.2", "simulation.record_every=1",
                                        "measurement.noise_std=1e-4",
                                        "measurement.encoder_counts=20000"]))
    m, tr = simulate_built(b)
    assert np.all(np.abs(tr["tau"][..., 1]) <= 3.0) and np.all(np.abs(tr["tau"]) <= 40.0)
    assert 0.0 < float(m.sat_frac) < 1.0       # the second joints saturate while they move


# ------------------------------------------------------------------ the plant step

def _plant(w1):
    b = build(load_run_config(PELICAN, [f"robots.friction.w1=[{w1},{w1}]"]))
    c = make_context(b.problem, b.gains, ARRAY)
    return c, ContextView(ARRAY, c)


TAU = jnp.asarray([[1.0, 0.5], [0.8, -0.3]])
Q0 = jnp.asarray([[0.3, -0.2], [0.1, 0.4]])
V0 = jnp.asarray([[0.5, -0.3], [0.02, 0.1]])


def _steps(step, c, v, h, T):
    n = int(round(T / h))
    body = lambda i, s: step(ARRAY, v, c, i * h, s[0], s[1], TAU, h)[:2]
    q, qd = jax.jit(lambda: jax.lax.fori_loop(0, n, body, (Q0, V0)))()
    return np.concatenate([np.ravel(q), np.ravel(qd)])


def _radau(c, v, T):
    from scipy.integrate import solve_ivp

    def f(t, y):
        q, qd = y[:4].reshape(2, 2), y[4:].reshape(2, 2)
        Tm = ARRAY.terms(c.plant, q)
        return jnp.concatenate([qd.ravel(),
                                ARRAY.solve(Tm, plant_force(ARRAY, v, c, Tm, qd, TAU, t)).ravel()])
    fj, J = jax.jit(f), jax.jit(jax.jacfwd(f, argnums=1))
    sol = solve_ivp(lambda t, y: np.asarray(fj(t, jnp.asarray(y))), (0.0, T),
                    np.concatenate([np.ravel(Q0), np.ravel(V0)]), method="Radau", rtol=1e-12,
                    atol=1e-12, jac=lambda t, y: np.asarray(J(t, jnp.asarray(y))))
    return sol.y[:, -1]


@pytest.mark.slow
def test_ros2_plant_step_is_second_order_against_radau():
    """w1 = 5: friction present (and stiff for explicit methods at 1 ms: slope 36 N m s over
    inertias down to 0.015) but resolved, so the asymptotic order shows."""
    c, v = _plant(5.0)
    T = 0.1
    ref = _radau(c, v, T)
    hs = [1e-3, 5e-4, 2.5e-4, 1.25e-4]
    errs = [np.max(np.abs(_steps(plant_step_ros2, c, v, h, T) - ref)) for h in hs]
    orders = np.log2(np.asarray(errs[:-1]) / np.asarray(errs[1:]))
    # the observed order over the last two halvings; 1.7..2.3 brackets 2 with the pre-
    # asymptotic spread measured here (1.85, 1.81, ...); a first-order method gives ~1
    ORDER_LO, ORDER_HI = 1.7, 2.3
    assert ORDER_LO < orders[-1] < ORDER_HI and ORDER_LO < orders[-2] < ORDER_HI, (errs, orders)


@pytest.mark.slow
@pytest.mark.parametrize("w1", [50.0, 500.0])
def test_ros2_stays_accurate_at_the_sampling_step_where_explicit_rk4_chatters(w1):
    """At h = 1 ms the friction slope B_f1 w1 / M is 2e4-2e5 1/s. The tanh saturates, so
    explicit RK4 does not blow up here: it chatters around the sticking velocity (measured error
    against Radau 3.4e-2 at w1 = 50, 6.1e-2 at w1 = 500) while ROS2 stays accurate (4.3e-4,
    1.0e-3), stick-slip included."""
    c, v = _plant(w1)
    h, T = 1e-3, 0.2
    ref = _radau(c, v, T)
    ros2 = np.max(np.abs(_steps(plant_step_ros2, c, v, h, T) - ref))
    rk4 = np.max(np.abs(_steps(plant_step_rk4, c, v, h, T) - ref))
    ROS2_TOL = 2e-3      # max |error| in q [rad] and q_dot [rad/s] after 200 steps
    assert ros2 < ROS2_TOL
    assert not rk4 < 10 * ros2, (rk4, ros2)


# ------------------------------------------------------------------ the loop

@pytest.mark.slow
def test_ts_to_zero_recovers_the_continuous_run_at_first_order():
    """Zero-order hold of the torque and of the measurement makes the sampled loop first order
    in Ts: halving Ts halves the distance to the continuous run."""
    from jaxsync.runner import simulate_built
    base = ["robots.friction=null", "gains.K_p=30", "gains.K_d=5", "gains.mu1=50",
            "gains.mu2=2000", "initial.e0=[[0.1,0.0],[0.0,-0.1]]", "simulation.T=1.0"]
    cont = build(load_run_config(PELICAN, base + ["simulation.dt=0.001", "simulation.substeps=8",
                                                  "simulation.record_every=10"]))
    _, tc = simulate_built(cont)
    errs = []
    for Ts in (1e-3, 5e-4):
        b = build(load_run_config(PELICAN, base + [f"simulation.dt={Ts}",
                                                   f"controller.sample_time={Ts}",
                                                   f"simulation.record_every={round(0.01 / Ts)}"]))
        _, tr = simulate_built(b)
        errs.append(np.max(np.abs(tr["q"] - tc["q"])))
    # measured: 9.72e-4 and 4.86e-4 rad (ratio 2.0004); 1.8..2.2 allows the O(Ts^2) remainder
    assert 1.8 < errs[0] / errs[1] < 2.2, errs
    assert errs[1] < 1e-3


@pytest.mark.slow
def test_euler_observer_edge_matches_the_analytic_limit(tmp_path):
    """A Ts x mu2 sweep (frictionless plant, mu1 = 50): where the forward-Euler observer
    diverges agrees with the eigenvalues of I + Ts A within one mu2 grid cell."""
    import xarray as xr
    sweep = tmp_path / "edge.yaml"
    sweep.write_text(f"""
name: edge
base: {(__import__('pathlib').Path(PELICAN).resolve())}
set:
  robots.friction: null
  controller.sample_time: 0.002
  simulation.T: 0.6
  verdict.window: 0.2
  simulation.dt: 0.002
  gains.mu1: 50
axes:
  controller.sample_time: {{list: [0.002, 0.001, 0.0005]}}
  gains.mu2: {{geomspace: [5.0e3, 2.0e5, 9]}}
initial: {{count: 1, radii: [0.05]}}
""")
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "jaxsync", "sweep", str(sweep), "-o", str(out),
                        "--no-plot"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    d = xr.open_dataset(out / "results.nc", engine="scipy")
    diverged = np.asarray(d.status.values[..., 0]) == 2
    Ts = np.asarray(d.sample_time.values)[:, None]
    mu2 = np.asarray(d.mu2.values)[None, :]
    stable = euler_observer_stable(Ts, 50.0, mu2)
    mismatch = diverged == stable                       # diverged where stable, or vice versa
    for i in range(Ts.shape[0]):
        bad = np.nonzero(mismatch[i])[0]
        # any disagreement must sit next to the analytic edge (one grid cell)
        edge = np.nonzero(np.diff(stable[i].astype(int)))[0]
        for j in bad:
            assert edge.size and np.min(np.abs(edge + 0.5 - j)) <= 1.0, (i, j, diverged, stable)


@pytest.mark.slow
def test_a_noisy_sweep_run_is_reproduced_by_rerun(tmp_path):
    """The noise of run g is fold_in(seed, g): ``jaxsync rerun DIR g`` draws the same noise,
    so its metrics equal the stored ones; and runs differ from one another."""
    import xarray as xr
    sweep = tmp_path / "noisy.yaml"
    sweep.write_text(f"""
name: noisy
base: {(__import__('pathlib').Path(PELICAN).resolve())}
set:
  robots.friction: null
  controller.sample_time: 0.002
  simulation.T: 0.4
  simulation.dt: 0.002
  verdict.window: 0.1
  measurement.noise_std: 1.0e-3
axes:
  gains.mu1: {{list: [30.0, 60.0]}}
initial: {{count: 2, radii: [0.05]}}
""")
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "jaxsync", "sweep", str(sweep), "-o", str(out),
                        "--no-plot"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    d = xr.open_dataset(out / "results.nc", engine="scipy")
    fe = np.asarray(d.final_e.values)
    assert np.unique(fe).size == fe.size          # every run has its own noise
    r = subprocess.run([sys.executable, "-m", "jaxsync", "rerun", str(out), "3", "--no-figure"],
                       capture_output=True, text=True)
    assert r.returncode == 0, (r.stdout[-3000:], r.stderr[-2000:])


# ------------------------------------------------------------------ config

@pytest.mark.parametrize("override, key", [
    ("actuator.tau_max=3", "actuator.tau_max"),
    ("measurement.noise_std=1e-3", "measurement.noise_std"),
    ("controller.delay=true", "controller.delay"),
])
def test_sampled_only_keys_need_a_sample_time(override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_run_config(PELICAN, [override])


def test_sample_time_must_divide_dt_and_needs_the_observer_controller():
    with pytest.raises(ConfigError, match="whole number of sampling periods"):
        load_run_config(PELICAN, ["controller.sample_time=0.0007"])
    with pytest.raises(ConfigError, match="velocity-free"):
        load_run_config(PELICAN, ["controller.sample_time=0.001", "controller.type=full_state"])


def test_continuous_resolved_config_has_no_sampled_keys():
    from jaxsync.config import dump_yaml
    text = dump_yaml(load_run_config(PELICAN))
    assert "measurement" not in text and "actuator" not in text and "delay" not in text


def test_euler_edge_closed_form():
    # complex eigenvalues: |1 + Ts l|^2 < 1  <=>  Ts mu2 < mu1 (docs/sampled.md)
    assert euler_observer_stable(1e-3, 50.0, 49_000.0)
    assert not euler_observer_stable(1e-3, 50.0, 51_000.0)
    # real eigenvalues: Ts |l_max| < 2
    assert euler_observer_stable(1e-3, 1000.0, 1.0e5) == (1e-3 * (1000 + math.sqrt(1e6 - 4e5)) / 2 < 2)


@pytest.mark.slow
def test_a_sampled_sweep_is_one_compiled_program():
    """Ts, sigma and tau_max are traced: the chunk program compiles once for every value."""
    from jaxsync.sweep import spec as S
    from jaxsync.sweep.engine import _call, make_chunk_program
    raw = dict(name="one", base=str(__import__("pathlib").Path(PELICAN).resolve()),
               set={"robots.friction": None, "controller.sample_time": 0.002,
                    "simulation.dt": 0.002, "simulation.T": 0.02, "verdict.window": 0.01,
                    "measurement.noise_std": 1e-4, "actuator.tau_max": 10.0},
               axes={"controller.sample_time": {"list": [0.002, 0.001]},
                     "measurement.noise_std": {"list": [0.0, 1e-3]},
                     "actuator.tau_max": {"list": [5.0, 50.0]}},
               initial=dict(count=1, radii=[0.05]), engine=dict(chunk_size=8))
    cfg = S.sweep_from_mapping(raw, base_dir=".")
    b = build(cfg.base)
    paths = tuple(a.path for a in cfg.axes)
    prog = make_chunk_program(b, b.pattern, paths, cfg.initial, S.ic_root_key(cfg.initial),
                              b.rho_fric, 8)
    vals = S.gain_values(cfg, np.arange(8))
    V = np.stack([vals[p] for p in paths], axis=-1)
    outs = [_call(prog, V[sl], np.arange(8, dtype=np.int32)[sl], 1, b.dtype)
            for sl in (slice(0, 8), slice(None, None, -1))]
    assert prog.fn._cache_size() == 1
    # and the values act: the runs differ (Ts, noise and saturation change the metrics)
    assert np.unique(outs[0]["final_e"]).size == 8


# ------------------------------------------------------------------ chunk-size reproducibility

#: From ~112 rows per device on, XLA:CPU (jaxlib 0.10) splits the sampled loop's large plant
#: fusion into parallel tasks (its cost model passes a threshold), and the split fusion rounds
#: differently in every row: under XLA's default options chunks of up to 56 rows per device
#: agree with each other, and so do chunks of 112 or more, but not the two groups. Compiling
#: every time loop whole (jaxsync.runtime.LOOP_FLAGS, which the CLI and these tests run with)
#: removes it (docs/performance.md, "XLA's small-loop threshold").


def _sampled_rows_at_chunk(cfg, b, prog_rows, n_rows):
    """Rows 0..n_rows-1 of ``cfg`` computed in chunks of ``prog_rows`` (engine._call, one
    device, the main run only): the per-run result fields."""
    from jaxsync.sweep import spec as S
    from jaxsync.sweep.engine import _call, _pad, make_chunk_program
    paths = tuple(a.path for a in cfg.axes)
    prog = make_chunk_program(b, b.pattern, paths, cfg.initial, S.ic_root_key(cfg.initial),
                              b.rho_fric, prog_rows)
    g = np.arange(n_rows)
    vals = S.gain_values(cfg, g // S.n_ic(cfg))
    V = np.stack([vals[p] for p in paths], axis=-1)
    c = g.astype(np.int32)
    outs = []
    for a in range(0, n_rows, prog_rows):
        o = _call(prog, _pad(V[a:a + prog_rows], prog_rows), _pad(c[a:a + prog_rows], prog_rows),
                  b.substeps, b.dtype)
        outs.append({k: v[:min(prog_rows, n_rows - a)] for k, v in o.items()})
    return {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}


@pytest.mark.slow
def test_sampled_loop_bitwise_over_chunk_sizes_across_the_small_loop_threshold():
    """The same 160 runs of a sampled-data sweep (1 kHz, Euler observer, ROS2 plant, noise,
    quantization, torque limits) at 32 rows per call and at 160: every result field equal bit
    for bit, as the continuous loop is (tests/test_sweep_engine.py, E1/E2). It fails under
    XLA's default loop options (measured, jaxlib 0.10.2: the strict expected failure this test
    was until jaxsync.runtime.LOOP_FLAGS became the default)."""
    from jaxsync.runtime import LOOP_FLAGS
    assert all(f in __import__("os").environ["XLA_FLAGS"] for f in LOOP_FLAGS), (
        "the tests run with jaxsync's loop options (tests/conftest.py); XLA_FLAGS overrides them")
    from jaxsync.sweep import spec as S
    raw = dict(name="threshold", base=str(__import__("pathlib").Path(PELICAN).resolve()),
               set={"robots.friction": None, "controller.sample_time": 0.001,
                    "controller.observer_discretization": "euler",
                    "simulation.dt": 0.002, "simulation.T": 0.2, "verdict.window": 0.1,
                    "measurement.noise_std": 5e-5, "measurement.encoder_counts": 65536,
                    "actuator.tau_max": [[50.0, 15.0], [50.0, 15.0]]},
               axes={"gains.mu2": {"linspace": [3000.0, 10000.0, 40]}},
               initial=dict(family="full", count=4, radii=[0.5], seed=0),
               engine=dict(chunk_size=32))
    cfg = S.sweep_from_mapping(raw, base_dir=".")
    b = build(cfg.base)
    small = _sampled_rows_at_chunk(cfg, b, 32, 160)
    large = _sampled_rows_at_chunk(cfg, b, 160, 160)
    diff = [k for k in small if small[k].tobytes() != large[k].tobytes()]
    assert not diff, f"fields whose bits differ between 32 and 160 rows per call: {diff}"
