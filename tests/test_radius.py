"""Critical-radius bisection (jaxsync.sweep.radius): known answers, censoring, and a tiny
Pelican sweep that writes radius.nc."""
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsync.sweep.radius import (BISECT_ABOVE_R_MAX, BISECT_BELOW_R_MIN, BISECT_MAX_ITER,
                                  BISECT_OK, BISECT_UNCERTAIN, bisect_radius,
                                  bisect_status_name, classify_status)

SWEEPS = Path(__file__).resolve().parents[1] / "sweeps"


# --------------------------------------------------------------- (a) synthetic classifier

@pytest.mark.parametrize("rtol", [0.03, 0.05, 0.01])
def test_synthetic_threshold_within_rtol(rtol):
    rng = np.random.default_rng(1)
    B = 300
    r_true = np.exp(rng.uniform(np.log(0.3), np.log(30.0), B))
    calls = []

    def classify(r):
        calls.append(r.copy())
        return r < r_true

    r_c, lo, hi, st = bisect_radius(classify, np.full(B, 1.0), np.full(B, 2.0), rtol,
                                    r_min=1e-2, r_max=100.0)
    assert np.all(st == BISECT_OK)
    assert np.all(np.abs(r_c / r_true - 1) <= rtol)
    assert np.all((lo < r_true) & (r_true <= hi)) and np.all(hi / lo - 1 <= rtol)
    assert np.all(r_c == np.sqrt(lo * hi))
    # every call gets all B radii; ~log2 expansions + log2(log 2 / log(1 + rtol)) + 2 rounds
    assert all(c.shape == (B,) for c in calls)
    assert len(calls) <= 2 + 7 + math.ceil(math.log2(math.log(2.0) / math.log1p(rtol))) + 2


def test_expansion_and_censoring():
    r_true = np.array([0.5, 1.5, 3.0, 10.0, 63.0, 200.0, 1e-4, 1.0001])
    B = r_true.size
    res = bisect_radius(lambda r: r < r_true, np.full(B, 1.0), np.full(B, 2.0), 0.03,
                        r_min=1e-2, r_max=64.0)
    r_c, lo, hi, st = res
    ok = st == BISECT_OK
    assert ok.tolist() == [True, True, True, True, True, False, False, True]
    assert np.all(np.abs(r_c[ok] / r_true[ok] - 1) <= 0.03)
    # above r_max: censored at r_max, hi = inf, lo = r_max (it converged there)
    assert st[5] == BISECT_ABOVE_R_MAX and r_c[5] == 64.0 and hi[5] == np.inf and lo[5] == 64.0
    # below r_min: r_c = 0, lo = 0, hi = r_min (it failed there)
    assert st[6] == BISECT_BELOW_R_MIN and r_c[6] == 0.0 and lo[6] == 0.0 and hi[6] == 1e-2
    assert bisect_status_name(st[5]) == "above_r_max"
    assert bisect_status_name(st[6]) == "below_r_min"
    # expansion above the initial r_hi: the converging bound moved past it
    assert np.all(lo[[2, 3, 4]] > 2.0) and np.all(hi[[2, 3, 4]] <= 64.0)
    # shrinking below the initial r_lo
    assert lo[0] < 1.0
    assert not res.uncertain.any()


def test_per_element_bracket_and_limits():
    r_true = np.array([0.7, 7.0, 70.0])
    res = bisect_radius(lambda r: r < r_true, np.array([0.5, 5.0, 50.0]),
                        np.array([1.0, 10.0, 100.0]), 0.02, r_min=np.array([0.1, 1.0, 10.0]),
                        r_max=np.array([1.0, 100.0, 1000.0]))
    assert np.all(res.status == BISECT_OK)
    assert np.all(np.abs(res.r_c / r_true - 1) <= 0.02)


def test_uncertain_counted_as_failing_and_flagged():
    r_true = np.array([4.0, 4.0, 4.0])
    band = np.array([[0, 0], [2.0, 3.0], [5.0, 6.0]])  # radii in [a, b) are 'uncertain'

    def classify(r):
        unc = (r >= band[:, 0]) & (r < band[:, 1])
        return (r < r_true) & ~unc, unc

    res = bisect_radius(classify, np.full(3, 1.0), np.full(3, 2.0), 0.03, r_min=0.1, r_max=64.0)
    # element 0: clean; element 1: stops below the uncertain band (conservative, flagged);
    # element 2: the uncertain band is above r_true: never reached, not flagged
    assert res.status[0] == BISECT_OK and abs(res.r_c[0] / 4.0 - 1) <= 0.03
    assert res.status[1] == BISECT_OK | BISECT_UNCERTAIN
    assert res.code[1] == BISECT_OK and res.uncertain[1]
    assert abs(res.r_c[1] / 2.0 - 1) <= 0.03 and res.n_uncertain[1] >= 1
    assert bisect_status_name(res.status[1]) == "ok+uncertain"
    assert res.status[2] == BISECT_OK and not res.uncertain[2]


def test_max_iter_and_bad_input():
    r_true = np.array([3.0])
    res = bisect_radius(lambda r: r < r_true, [1.0], [2.0], 1e-6, max_iter=3, r_max=64.0)
    assert res.status[0] == BISECT_MAX_ITER and res.lo[0] < 3.0 <= res.hi[0]
    with pytest.raises(ValueError):
        bisect_radius(lambda r: r < 1, [2.0], [1.0])
    with pytest.raises(ValueError):
        bisect_radius(lambda r: r < 1, [1.0], [2.0], r_min=1.5)


def test_classify_status_mapping():
    from jaxsync.codes import Status
    st = np.array([s.value for s in Status], np.uint8)
    conv, unc = classify_status(st)
    conv = dict(zip(Status, conv.tolist()))
    unc = dict(zip(Status, unc.tolist()))
    assert [s for s in Status if conv[s]] == [Status.CONVERGED]
    assert [s for s in Status if not conv[s] and not unc[s]] == [Status.BOUNDED, Status.DIVERGED]
    assert all(unc[s] for s in (Status.UNDECIDED, Status.INTEGRATOR_UNSTABLE,
                                Status.UNDER_RESOLVED, Status.SINGULAR_INERTIA,
                                Status.NONFINITE_INPUT, Status.NOT_RUN))


# --------------------------------------------------------------- (b) a bistable ODE

def _bistable_classifier(A, U, T=15.0, dt=5e-3):
    """x' = x (-1 + x^T A x) from x0 = r u: the direction is invariant and
    rho' = rho (-1 + rho^2 u^T A u), so it converges to 0 iff r < 1 / sqrt(u^T A u).
    Converged: |x(T)| < 1e-3; failed: |x| > 1e3 (blow-up, frozen); else uncertain."""
    A = jnp.asarray(A)
    n_steps = int(round(T / dt))

    def f(x):
        return x * (-1.0 + x @ A @ x)

    def run(x0):
        def step(carry, _):
            x, alive = carry
            k1 = f(x)
            k2 = f(x + 0.5 * dt * k1)
            k3 = f(x + 0.5 * dt * k2)
            k4 = f(x + dt * k3)
            xn = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            bad = ~jnp.all(jnp.isfinite(xn)) | (jnp.linalg.norm(xn) > 1e3)
            return (jnp.where(alive & ~bad, xn, x), alive & ~bad), None

        (x, alive), _ = jax.lax.scan(step, (x0, jnp.asarray(True)), None, length=n_steps)
        return jnp.linalg.norm(x), alive

    runv = jax.jit(jax.vmap(run))
    U = jnp.asarray(U)

    def classify(r):
        nrm, alive = runv(U * jnp.asarray(r)[:, None])
        nrm, alive = np.asarray(nrm), np.asarray(alive)
        conv = alive & (nrm < 1e-3)
        return conv, alive & ~conv

    return classify


def test_bistable_scalar_ode_critical_radius_is_one():
    # x' = -x + x^3: converges iff |x0| < 1; both signs
    classify = _bistable_classifier(np.eye(1), np.array([[1.0], [-1.0]]))
    res = bisect_radius(classify, np.full(2, 0.3), np.full(2, 0.6), 0.03, r_min=1e-3,
                        r_max=64.0)
    assert np.all(res.status == BISECT_OK)
    assert np.all(np.abs(res.r_c - 1.0) <= 0.03)
    assert np.all(res.lo < 1.0) and np.all(res.hi >= 1.0)
    # a bracket end exactly on the separatrix (x0 = 1 is an equilibrium: neither converges
    # nor blows up) is uncertain: counted as failing, flagged, r_c still within rtol
    res = bisect_radius(classify, np.full(2, 0.25), np.full(2, 0.5), 0.03, r_min=1e-3,
                        r_max=64.0)
    assert np.all(res.code == BISECT_OK) and np.all(res.uncertain)
    assert np.all(np.abs(res.r_c - 1.0) <= 0.03)


def test_bistable_ode_direction_dependent_radius():
    A = np.diag([1.0, 4.0, 0.25])
    rng = np.random.default_rng(3)
    U = rng.normal(size=(6, 3))
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    r_true = 1.0 / np.sqrt(np.einsum("bi,ij,bj->b", U, A, U))
    classify = _bistable_classifier(A, U)
    res = bisect_radius(classify, np.full(6, 1.0), np.full(6, 2.0), 0.03, r_min=1e-3,
                        r_max=64.0)
    assert np.all(res.code == BISECT_OK)
    assert np.all(np.abs(res.r_c / r_true - 1) <= 0.03)


# --------------------------------------------------------------- (c) a tiny Pelican sweep

def test_tiny_pelican_critical_radius_sweep(tmp_path):
    from jaxsync.sweep.spec import load_sweep_config
    from jaxsync.sweep.radius import critical_radius_sweep
    from jaxsync.sweep.store import open_results

    cfg = load_sweep_config(SWEEPS / "radius_scaling.yaml", [
        "axes.gains.scale={list: [1.0, 2.0]}", "initial.count=2", "initial.radii=[0.5, 1.0]",
        "set.simulation.T=2.0", "set.simulation.dt=4e-3",
        "verdict.tol_rel=0.05", "verdict.tol_abs=0.05", "verdict.window=0.5"])
    res = critical_radius_sweep(cfg, tmp_path, r_min=0.05, r_max=4.0, rtol=0.2, max_iter=8,
                                chunk_size=4)
    assert res.path == tmp_path / "radius.nc" and res.path.is_file()
    ds = open_results(res.path)
    assert ds["critical_radius"].dims == ("scale", "direction")
    assert ds["critical_radius"].shape == (2, 2)
    for v in ("r_lo", "r_hi", "bisect_status", "critical_radius_min",
              "critical_radius_quantile", "thm3_margin"):
        assert v in ds
    r = ds["critical_radius"].values
    code = ds["bisect_status"].values & ~BISECT_UNCERTAIN
    assert np.all(np.isfinite(r))
    assert set(np.unique(code)) <= {BISECT_OK, BISECT_ABOVE_R_MAX, BISECT_BELOW_R_MIN,
                                    BISECT_MAX_ITER}
    ok = code == BISECT_OK
    lo, hi = ds["r_lo"].values, ds["r_hi"].values
    assert np.all(hi[ok] / lo[ok] - 1 <= 0.2 + 1e-12)
    assert np.all(r[code == BISECT_ABOVE_R_MAX] == 4.0)
    assert np.all(r[code == BISECT_BELOW_R_MIN] == 0.0)
    np.testing.assert_array_equal(res.r_c_min, r.min(axis=-1))
    np.testing.assert_allclose(ds["critical_radius_quantile"].sel(quantile=0.5).values,
                               np.median(r, axis=-1))
    assert ds.attrs["r_max"] == 4.0 and ds.attrs["rtol"] == 0.2 and ds.attrs["family"] == "full"
    assert "config_yaml" in ds.attrs and ds.attrs["n_simulations"] >= 4
    # a converging r_lo converged, a failing r_hi did not (statuses recorded per element)
    st_lo, st_hi = ds["status_at_lo"].values, ds["status_at_hi"].values
    assert np.all(st_lo[code != BISECT_BELOW_R_MIN] == 0)
    assert np.all(st_hi[code != BISECT_ABOVE_R_MAX] != 0)
    # the r_c-vs-scale figure and the text table
    from jaxsync.sweep.radius import draw_figures
    paths = draw_figures(res, tmp_path)
    assert {p.name for p in paths} == {"radius_scaling.png", "radius_scaling.pdf"}
    assert all(p.is_file() for p in paths)
    assert len(res.table().splitlines()) == 3


@pytest.mark.parametrize("family", ["full", "realistic"])
def test_unit_direction_times_radius_is_the_grid_engines_ic(family):
    # direction d at radius r here == IC c = d of a grid sweep whose radii = (r,): the same
    # directions as `jaxsync sweep` at every radius
    import dataclasses
    from jaxsync.sweep import spec as S
    base = S.InitialSpec(family=family, radii=(1.0,), count=5, seed=7)
    key = S.ic_root_key(base)
    for r in (0.3, 2.5):
        at_r = dataclasses.replace(base, radii=(r,))
        for d in range(5):
            xi1, _ = S.sample_ic(base, key, d, 2, 2, jnp.float64)
            xir, rad = S.sample_ic(at_r, key, d, 2, 2, jnp.float64)
            np.testing.assert_allclose(np.asarray(xi1 * r), np.asarray(xir), rtol=1e-15)
            assert float(rad) == r


def test_radius_size_guard_and_allow_large(tmp_path, capsys):
    """`jaxsync radius` refuses a study above --max-points before building anything (it used
    to allocate np.arange(1e9) and die with a MemoryError traceback); --max-points and
    --allow-large are its overrides."""
    from jaxsync.cli import main

    sweep = tmp_path / "huge.yaml"
    sweep.write_text(
        f"name: huge\nbase: {SWEEPS.parent / 'configs' / 'pelican_pair.yaml'}\naxes:\n"
        "  gains.mu1: {geomspace: [1, 1000, 1000]}\n  gains.mu2: {geomspace: [1, 1000, 1000]}\n"
        "  gains.K_d: {linspace: [1, 10, 1000]}\ninitial: {radii: [1.0], count: 1}\n")
    rc = main(["radius", str(sweep), "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1, err
    assert "radius study has 1000000000 elements" in err and "--allow-large" in err
    assert not (tmp_path / "o").exists()
    rc = main(["radius", str(sweep), "-o", str(tmp_path / "o"), "--max-points", "10"])
    assert rc == 2 and "--max-points 10" in capsys.readouterr().err
