"""jaxsync optimize (the driver, docs/optimize.md): the optimize file's errors, determinism,
interrupt + resume = uninterrupted (bitwise), admissible gains at a huge step, the certified
phase's margin, a known optimum from a dense grid, non-finite steps, --set-file.

One tiny problem (continuous loop, two Pelicans, dt = 0.01 s, 30 output steps, 2 ICs, K_p and
K_d free, shared) is prepared ONCE per module (its compiled step, loss and margin are reused by
every test through run_optimize(prepared=...)), so the module compiles a handful of programs.
The tests that run the loop are marked slow: the XLA compile of the core's value_and_grad
alone took over 9 minutes on the shared 2-core development machine (the plain loss: 45 s).
"""
from __future__ import annotations

import json
import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from jaxsync.optimize import spec as S
from jaxsync.schema import ConfigError

ROOT = Path(__file__).resolve().parents[1]
PAIR = ROOT / "configs" / "pelican_pair.yaml"

#: the tiny problem: a frictionless plant (the cheapest kernel to compile), 30 output steps of
#: 10 ms, 2 RK4 substeps, 2 realistic ICs of radius 0.2; ISE of e_ii and e_ij plus a torque
#: price, so that the optimum over (K_p, K_d) is inside the box (measured on the 15 x 15 grid of
#: test_reaches_grid_optimum: at 1e-3 the best point is K_p = 20.9, K_d = 0.65; at 1e-4 it sat on
#: the grid's K_p edge)
TINY = f"""
name: tiny
base: {PAIR}
set: {{simulation.dt: 0.01, simulation.T: 1.0, simulation.substeps: 2, robots.friction: null}}
initial: {{family: realistic, radii: [0.2]}}
optimize:
  T: 0.3
  free:
    K_p: {{lo: 1.0, hi: 100.0}}
    K_d: {{lo: 0.1, hi: 10.0}}
  weights: {{ise_e: 1.0, ise_pair: 1.0, effort: 1.0e-3}}
  batch: {{ics: 2}}
  validation: {{ics: 2}}
  optimizer: adam
  learning_rate: 0.2
  steps: 4
  random_search: false
  certified: {{enabled: false, variant: printed, eta0: 0.187}}
"""

#: the known-optimum test: the optimiser's training loss within this fraction of the best
#: point of a 15 x 15 log grid over the box's interior (the brief's 3 %)
GRID_RTOL = 0.03


def _cfg(*overrides):
    return S.load_optimize_string(TINY, overrides=list(overrides))


# --- the optimize file: one-line errors naming the key ------------------------------------

@pytest.mark.parametrize("override, key", [
    ("optimize.free.K_p.lo=0", "optimize.free.K_p.lo"),
    ("optimize.free.K_p.hi=0.5", "optimize.free.K_p.hi"),
    ("optimize.free.Kp.lo=1", "optimize.free.Kp"),
    ("optimize.free.mu1.per_robot=true", "optimize.free.mu1"),
    ("optimize.free.K_p.step=1", "optimize.free.K_p.step"),
    ("optimize.steps=0", "optimize.steps"),
    ("optimize.optimizer=lbgfs", "optimize.optimizer"),
    ("optimize.schedule=linear", "optimize.schedule"),
    ("optimize.gradient=both", "optimize.gradient"),
    ("optimize.weights.ise=1", "optimize.weights.ise"),
    ("optimize.weights.effort=-1", "optimize.weights.effort"),
    ("optimize.learning_rate=nan", "optimize.learning_rate"),
    ("optimize.batch.ics=0", "optimize.batch.ics"),
    ("optimize.certified.variant=best", "optimize.certified.variant"),
    ("set.gains.mu1=-1", "gains.mu1"),
    ("initial.count=3", "initial.count"),
    ("optimize.validation.seed=-1", "optimize.validation.seed"),
])
def test_bad_keys_one_line(override, key):
    with pytest.raises(ConfigError) as ei:
        _cfg(override)
    msg = str(ei.value)
    assert "\n" not in msg and key in msg, msg


def test_weight_names_are_the_cores():
    from jaxsync.optimize.objective import Weights
    assert S.WEIGHT_NAMES == Weights._fields


def test_free_and_count():
    c = _cfg()
    assert [(f.name, f.per_robot, f.lo, f.hi) for f in c.free] == [
        ("K_p", False, 1.0, 100.0), ("K_d", False, 0.1, 10.0)]
    assert c.initial.count == 4 and c.n_steps == 30
    assert S.optimize_fingerprint(c) == S.optimize_fingerprint(_cfg())
    assert S.optimize_fingerprint(c) != S.optimize_fingerprint(_cfg("optimize.seed=3"))


# --- the loop ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def prepared():
    from jaxsync.runtime import setup_jax
    setup_jax()
    from jaxsync.optimize.run import prepare
    return prepare(_cfg())


#: the minimum of the cheap stand-in loss (K_p, K_d)
CHEAP_OPT = (20.0, 2.0)


@pytest.fixture(scope="module")
def cheap():
    return _make_cheap()


def _make_cheap(*overrides):
    """The tiny problem with the core's loss replaced by a cheap analytic one of the gains,
    sum (log x - log x*)^2 (the driver's loop, state file, resume, NaN handling, certified
    bisection and random search are what these tests check; the core's loss has its own tests
    and compiles for minutes). Nothing of the core's loss is compiled."""
    import jax
    import jax.numpy as jnp
    from jaxsync.runtime import setup_jax
    setup_jax()
    from jaxsync.optimize import run as R
    P = R.prepare(_cfg(*overrides))
    xs = jnp.log(jnp.asarray(CHEAP_OPT))

    def loss_fn(u, batch):
        x = P.par.to_x(u)
        loss = jnp.sum((jnp.log(x) - xs) ** 2) + 0.0 * jnp.sum(batch.run).astype(x.dtype)
        return loss, dict(n_alive=jnp.asarray(batch.run.shape[0], loss.dtype), x=x)

    def vg(u, batch):
        (loss, aux), g = jax.value_and_grad(loss_fn, has_aux=True)(u, batch)
        return (loss, aux), g
    P.loss_fn, P.vg = loss_fn, vg
    P.loss_jit = jax.jit(loss_fn)
    P.step = R._make_step(P)
    return P


def _run(P, out, *overrides, **kw):
    from jaxsync.optimize.run import run_optimize
    return run_optimize(_cfg(*overrides), out, prepared=P, figure=False, **kw)


def _hist(out):
    s = json.loads((Path(out) / "summary.json").read_text())
    return s, np.asarray(s["history"]), s["gain_history"]


def test_same_seed_identical_and_resume_is_bitwise(cheap, tmp_path, monkeypatch):
    prepared = cheap
    from jaxsync.optimize import run as R
    code, _ = _run(prepared, tmp_path / "a")
    assert code == 0
    code, _ = _run(prepared, tmp_path / "b")
    assert code == 0
    sa, ha, ga = _hist(tmp_path / "a")
    sb, hb, gb = _hist(tmp_path / "b")
    assert ha.tobytes() == hb.tobytes() and ga == gb
    # interrupted after step 2 by a SIGINT (the handler records it; the loop stops after
    # saving the step), then resumed by the same call
    def hook(phase, step):
        if phase == "free" and step == 2:
            os.kill(os.getpid(), signal.SIGINT)
    monkeypatch.setattr(R, "_on_step", hook)
    from jaxsync.sweep.store import signals
    try:
        code, _ = _run(prepared, tmp_path / "c")
    finally:
        signals.uninstall()
    assert code == 130
    assert not (tmp_path / "c" / "summary.json").exists()
    monkeypatch.setattr(R, "_on_step", lambda phase, step: None)
    code, _ = _run(prepared, tmp_path / "c")
    assert code == 0
    sc, hc, gc = _hist(tmp_path / "c")
    assert hc.tobytes() == ha.tobytes() and gc == ga
    assert (tmp_path / "c" / "gains.yaml").read_text() == (tmp_path / "a" / "gains.yaml").read_text()
    assert sc["validation"] == sa["validation"]
    # the stable shape of summary.json
    assert set(sa["validation"]) >= {"start", "optimized", "certified", "random_search"}
    assert isinstance(sa["validation"]["optimized"]["loss"], float)
    import yaml
    assert yaml.safe_load((tmp_path / "a" / "gains.yaml").read_text()) == \
        sa["validation"]["optimized"]["gains"]
    # a changed config is refused in that folder (never mixed)
    with pytest.raises(ConfigError):
        from jaxsync.optimize.run import run_optimize
        run_optimize(_cfg("optimize.seed=5"), tmp_path / "c", prepared=prepared, figure=False)


def test_huge_step_stays_admissible(cheap):
    """An SGD step of learning rate 1e6 (u - 1e6 g) in both directions: the gains stay inside
    the box and the loss is finite (the parametrisation, not a clip, keeps them)."""
    prepared = cheap
    P = prepared
    u0 = P.jnp.asarray(P.u0)
    (loss, aux), g = P.vg(u0, P.train)
    for sign in (1.0, -1.0):
        u = u0 - sign * 1e6 * g
        x = np.asarray(P.par.to_x(u))
        for fp, xi in zip(P.par.params, x):
            assert math.isfinite(xi) and fp.lo <= xi <= fp.hi, (fp.label, xi)
        assert math.isfinite(float(P.train_loss(u)[0]))


def test_certified_margin_never_negative(cheap, tmp_path):
    prepared = cheap
    from jaxsync.optimize.run import _certify
    P = prepared
    m0 = float(P.margin(P.jnp.asarray(P.u0))[0])
    assert m0 >= 0       # the base gains of configs/pelican_pair.yaml at eta0 = 0.187
    # a point outside (K_d near its ceiling: mu1 = 50.25 is then below mu1* (43)); the
    # bisection returns a feasible point
    bad = P.jnp.asarray(P.par.to_u(np.asarray([P.x0[0], 9.99])))
    assert float(P.margin(bad)[0]) < 0
    u, m = _certify(P, P.jnp.asarray(P.u0), bad)
    assert m >= 0 and float(P.margin(u)[0]) >= 0
    code, s = _run(P, tmp_path, "optimize.certified.enabled=true",
                   "optimize.learning_rate=0.2")
    assert code == 0
    st = np.load(tmp_path / "state.npz")
    assert np.all(st["cert_margin"] >= 0) and len(st["cert_margin"]) == 4
    assert s["validation"]["certified"]["margin"] >= 0


def test_certified_step_slides_along_the_boundary(cheap):
    """From a point ON the Theorem 3 boundary, a step with an outward and a tangential part
    moves along the boundary (by at least half its tangential part) and stays certified; a
    bisection along the step itself would stall there."""
    from jaxsync.optimize.run import _certify
    P = cheap
    u0 = np.asarray(P.u0, dtype=float)
    bad = np.asarray(P.par.to_u(np.asarray([P.x0[0], 9.99])), dtype=float)
    lo, hi = 0.0, 1.0                       # the boundary between u0 (inside) and bad (outside)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if float(P.margin(P.jnp.asarray(u0 + mid * (bad - u0)))[0]) >= 0 \
            else (lo, mid)
    u_b = u0 + lo * (bad - u0)
    n = np.asarray(P.margin_grad(P.jnp.asarray(u_b)), dtype=float)
    t = np.array([-n[1], n[0]]) / np.linalg.norm(n)       # the boundary's tangent (2 gains)
    step = 0.05 * t - 0.05 * n / np.linalg.norm(n)         # along it and outwards
    u, m = _certify(P, P.jnp.asarray(u_b), P.jnp.asarray(u_b + step))
    assert m >= 0 and float(P.margin(u)[0]) >= 0
    assert np.linalg.norm(np.asarray(u) - u_b) >= 0.5 * 0.05


#: L-BFGS on the cheap loss sum (log x - log x*)^2 (a quadratic in log x, which the box's
#: log-sigmoid map bends only mildly near x*): 10 steps with the zoom line search reach the
#: minimum 0 to this loss (from 0.88 at the start)
LBFGS_LOSS_TOL = 1e-8


def test_lbfgs_with_the_zoom_line_search_reaches_the_minimum(tmp_path):
    """optimizer: lbfgs runs optax.lbfgs, whose line search evaluates the loss through the
    driver's value function (its gradient the core's), and counts those simulations."""
    over = ("optimize.optimizer=lbfgs", "optimize.steps=10")
    P = _make_cheap(*over)
    code, s = _run(P, tmp_path, *over)
    assert code == 0 and s["non_finite_steps"] == 0
    h = np.asarray(s["history"])
    assert h[0] > 0.1 and np.all(np.diff(h) <= 1e-15)   # a line search never accepts an ascent
    x = np.asarray(P.par.to_x(P.jnp.asarray(np.load(tmp_path / "state.npz")["u"])))
    loss_end = float(np.sum((np.log(x) - np.log(np.asarray(CHEAP_OPT))) ** 2))
    assert loss_end < LBFGS_LOSS_TOL, (loss_end, x)
    assert len(h) == 10
    assert s["n_simulations_free"] > 10 * P.B             # line-search evaluations counted


def test_non_finite_steps_skipped_then_stop(cheap, tmp_path, monkeypatch):
    prepared = cheap
    from jaxsync.optimize import run as R
    real = R._poison
    monkeypatch.setattr(R, "_poison", lambda ph, k, loss, g: (float("nan"), g) if k == 1
                        else real(ph, k, loss, g))
    code, s = _run(prepared, tmp_path / "one")
    assert code == 0 and s["non_finite_steps"] == 1
    assert math.isnan(s["history"][1])
    gh = s["gain_history"]["K_p"]
    assert gh[2] == gh[1]        # the skipped step kept the params
    monkeypatch.setattr(R, "_poison", lambda ph, k, loss, g: (loss, g * np.nan) if k >= 1
                        else (loss, g))
    with pytest.raises(R.StalledError) as ei:
        _run(prepared, tmp_path / "many", "optimize.max_bad_steps=2")
    assert "\n" not in str(ei.value) and "max_bad_steps" in str(ei.value)


@pytest.mark.slow
def test_reaches_grid_optimum(prepared, tmp_path):
    """15 x 15 log grid over (K_p, K_d) with the same training loss; the optimiser (adam, 40
    steps from the start gains) must come within GRID_RTOL of the grid's best loss."""
    P = prepared
    kp = np.geomspace(1.5, 90.0, 15)
    kd = np.geomspace(0.15, 9.0, 15)
    X = np.asarray([[a, b] for a in kp for b in kd])
    U = np.stack([P.par.to_u(x) for x in X])
    losses = [float(P.train_loss(P.jnp.asarray(u))[0]) for u in U]
    losses = np.asarray(losses)
    best = float(losses.min())
    ib = int(losses.argmin())
    # the grid optimum is inside the grid (not on its edge): a real optimum
    assert 0 < ib // 15 < 14 and 0 < ib % 15 < 14, X[ib]
    code, s = _run(P, tmp_path, "optimize.steps=40")
    assert code == 0
    final = float(P.train_loss(P.jnp.asarray(np.load(tmp_path / "state.npz")["u_free"]))[0])
    assert final <= best * (1 + GRID_RTOL), (final, best, X[ib])


# --- --set-file ----------------------------------------------------------------------------

@pytest.mark.slow
def test_set_file_run(tmp_path):
    from jaxsync.cli import main
    f = tmp_path / "gains.yaml"
    f.write_text("gains.K_p: [12.5, 13.5]\ngains.mu1: 60.0\n")
    out = tmp_path / "run"
    code = main(["run", str(PAIR), "--set-file", str(f), "-o", str(out), "--no-figure",
                 "simulation.T=1.0", "simulation.dt=0.01", "simulation.substeps=2"])
    assert code == 0
    text = (out / "resolved_config.yaml").read_text()
    import yaml
    g = yaml.safe_load(text)["gains"]
    assert g["K_p"] == [12.5, 13.5] and g["mu1"] == 60.0


def test_set_file_errors_one_line(tmp_path, capsys):
    from jaxsync.cli import main
    f = tmp_path / "gains.yaml"
    f.write_text("gains.K_p: [12.5, 13.5]\ngains.mu3: 60.0\n")
    code = main(["run", str(PAIR), "--set-file", str(f), "-o", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and "gains.mu3" in err and "gains.yaml:2" in err, err
    code = main(["sweep", str(ROOT / "sweeps" / "quickstart.yaml"), "--set-file", str(f),
                 "-o", str(tmp_path / "s")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and "mu3" in err, err


def test_cheap_optimum_and_random_search(tmp_path):
    """Adam (100 steps, cosine schedule) reaches the cheap loss's minimum CHEAP_OPT within
    GRID_RTOL of the best point of a 15 x 15 log grid; the random search gets the free phase's
    budget."""
    ovs = ("optimize.steps=100", "optimize.schedule=cosine", "optimize.final_lr_fraction=0.01")
    P = _make_cheap(*ovs)
    kp, kd = np.geomspace(1.5, 90.0, 15), np.geomspace(0.15, 9.0, 15)
    best = min(float(P.train_loss(P.jnp.asarray(P.par.to_u(np.asarray([a, b]))))[0])
               for a in kp for b in kd)
    code, s = _run(P, tmp_path, *ovs, "optimize.random_search=true")
    assert code == 0
    final = float(P.train_loss(P.jnp.asarray(np.load(tmp_path / "state.npz")["u_free"]))[0])
    assert final <= best * (1 + GRID_RTOL), (final, best)
    assert s["validation"]["random_search"]["n_simulations"] == 100 * P.B
