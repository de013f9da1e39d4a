"""Tests of jaxsync.bounds: model constants, Section V tuning, optimal eta0, Theorem 3 margin.

Reference values are those of docs/bounds.md, "Worked example: two Pelicans"
(two identical Pelicans, V_M = 2.3343 for a = (2, 2)).
"""
import dataclasses
import json
import math

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from jaxsync import bounds as B  # noqa: E402
from jaxsync.robots.pelican import Pelican  # noqa: E402
from jaxsync.trajectory import PelicanBenchmark, velocity_bound  # noqa: E402

# --- tolerances ---------------------------------------------------------------------------------
#: "4 significant figures": half a unit in the 4th significant digit, relative to a value whose
#: leading digit is 1 (the loosest case): 0.5e-3 / 1.
RTOL_4SF = 5e-4
#: "3 significant figures" (table entries printed with 3 digits): 0.5e-2 / 1.
RTOL_3SF = 5e-3
#: Table entries printed with 2 significant digits (6.8e5, 8.0e4, 5.4e7): 0.5e-1 / 1.
RTOL_2SF = 5e-2
#: Sampled-and-refined constants vs the closed form: L-BFGS-B converges to the extremum, and the
#: figures are smooth at it, so the value error is ~ (gtol-level step)^2, far below 1e-9.
RTOL_NUMERIC_CONSTANTS = 1e-9
#: pelican_chain builds M from link Jacobians (different round-off from the closed form).
RTOL_CHAIN = 1e-9
#: jitted golden section (60 iterations) vs scipy bounded minimisation of the same quasi-convex
#: function: both resolve the flat minimum far below this.
RTOL_GOLDEN_VS_SCIPY = 1e-8
#: Sylvester test: points whose relative distance to a boundary is below this are skipped
#: (round-off in eigvalsh vs the closed-form minors could decide them either way).
SYLVESTER_BOUNDARY_GUARD = 1e-8
#: Flatness of mu2_min(mu1) at the global optimum: the table's rounded mu1 gives a requirement
#: within this relative distance of ours.
RTOL_FLAT_OPTIMUM = 1e-6

V_M_A22 = 2.3343      # docs/bounds.md#worked-example-two-pelicans, a = (2.0, 2.0)
V_M_A218 = 2.2208     # a = (2.0, 1.8)


@pytest.fixture(scope="module")
def V_M():
    return velocity_bound(PelicanBenchmark.default(a=(2.0, 2.0)), 2 * np.pi)


@pytest.fixture(scope="module")
def pel_cf(V_M):
    return B.closed_form_pelican_constants(Pelican.default(), V_M)


@pytest.fixture(scope="module")
def team(pel_cf):
    return [pel_cf, pel_cf]


#: One compiled margin per (variant, eta0 mode, p): eager calls would re-trace the golden loop.
margin_jit = jax.jit(B.theorem3_margin, static_argnames=("variant", "golden_iters"))
requirements_jit = jax.jit(B.theorem3_requirements, static_argnames=("variant", "golden_iters"))


def close(a, b, rtol):
    return abs(a - b) <= rtol * abs(b)


# --- model constants ----------------------------------------------------------------------------

def test_velocity_bounds():
    assert close(velocity_bound(PelicanBenchmark.default(a=(2.0, 2.0)), 2 * np.pi), V_M_A22,
                 RTOL_4SF)
    assert close(velocity_bound(PelicanBenchmark.default(a=(2.0, 1.8)), 2 * np.pi), V_M_A218,
                 RTOL_4SF)


def test_closed_form_constants_theory_s10(pel_cf, V_M):
    th2 = float(Pelican.default().theta()[1])
    assert close(pel_cf.M_m, 0.014757, RTOL_4SF)
    assert close(pel_cf.M_M, 0.366692, RTOL_4SF)
    assert close(pel_cf.C_M, 0.020031, RTOL_4SF)
    assert close(pel_cf.C_M / th2, 1.64449, RTOL_4SF)
    assert close(pel_cf.V_M, V_M_A22, RTOL_4SF)
    assert close(pel_cf.M_pM, 0.068644, RTOL_4SF)
    assert close(pel_cf.V_M * pel_cf.C_M, 0.046758, RTOL_4SF)
    # The generic bound 2 C_M V_M = 0.0935 is looser than M_pM.
    assert close(2 * pel_cf.C_M * V_M, 0.0935, RTOL_3SF) and pel_cf.M_pM < 2 * pel_cf.C_M * V_M


def test_numeric_constants_equal_closed_form(V_M):
    for robot in (Pelican.default(), Pelican.default().scaled(1.7)):
        num = B.model_constants(robot, V_M)
        cf = B.closed_form_pelican_constants(robot, V_M)
        for k in ("M_m", "M_M", "C_M", "M_pM", "V_M"):
            assert close(getattr(num, k), getattr(cf, k), RTOL_NUMERIC_CONSTANTS), k
        assert "L-BFGS-B" in num.method["C_M"] and "Sobol" in num.method["C_M"]
        json.dumps(num.to_dict(), allow_nan=False)
    # A restricted range: q2 in [0.5, 1.0] -> extremes at the ends / |sin| at q2 = 1.0.
    rng = [[-np.pi, np.pi], [0.5, 1.0]]
    num = B.model_constants(Pelican.default(), V_M, q_range=rng, n_q=1024, n_dirs=64)
    cf = B.closed_form_pelican_constants(Pelican.default(), V_M, q_range=rng)
    for k in ("M_m", "M_M", "C_M", "M_pM"):
        assert close(getattr(num, k), getattr(cf, k), RTOL_NUMERIC_CONSTANTS), k


def test_serial_chain_constants_equal_pelican(V_M, pel_cf):
    from jaxsync.robots.serial_chain import pelican_chain
    num = B.model_constants(pelican_chain(), V_M, n_q=1024, n_dirs=64, n_starts=3)
    for k in ("M_m", "M_M", "C_M", "M_pM"):
        assert close(getattr(num, k), getattr(pel_cf, k), RTOL_CHAIN), k


def test_team_constants_cache_and_stacked(V_M):
    r = Pelican.default()
    out = B.team_model_constants([r, r, r.scaled(2.0)], V_M, n_q=1024, n_dirs=64)
    assert out[0] is out[1] and out[2] is not out[0]
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), r, r.scaled(2.0))
    out2 = B.team_model_constants(stacked, V_M, p=2, n_q=1024, n_dirs=64)
    assert close(out2[1].M_m, out[2].M_m, RTOL_NUMERIC_CONSTANTS)


def test_team_constants_disk_cache(V_M, tmp_path, monkeypatch):
    """The model constants are cached on disk keyed by a content hash of the robot, range,
    settings, V_M and code: a second sweep reuses them exactly; another V_M, a corrupt entry or
    JAXSYNC_NO_CONSTANTS_CACHE recompute."""
    from jaxsync.bounds import constants as C
    monkeypatch.setenv("JAXSYNC_CACHE_DIR", str(tmp_path / "xla"))
    calls = []
    real = C.model_constants
    monkeypatch.setattr(C, "model_constants", lambda *a, **k: calls.append(1) or real(*a, **k))
    r = Pelican.default()
    kw = dict(n_q=256, n_dirs=16, refine=False)
    a = B.team_model_constants([r], V_M, **kw)[0]
    files = list((tmp_path / "constants").glob("*.json"))
    assert len(calls) == 1 and len(files) == 1
    b = B.team_model_constants([r], V_M, **kw)[0]
    assert len(calls) == 1
    assert (b.M_m, b.M_M, b.C_M, b.M_pM, b.V_M) == (a.M_m, a.M_M, a.C_M, a.M_pM, a.V_M)
    B.team_model_constants([r], 2.0 * V_M, **kw)
    assert len(calls) == 2
    files[0].write_text("{not json")
    c = B.team_model_constants([r], V_M, **kw)[0]
    assert len(calls) == 3 and c.M_m == a.M_m
    monkeypatch.setenv("JAXSYNC_NO_CONSTANTS_CACHE", "1")
    B.team_model_constants([r], V_M, **kw)
    assert len(calls) == 4


# --- the main case of docs/bounds.md#worked-example-two-pelicans ------------------------------

def test_main_case_s10(team):
    Kd, K, e0 = 1.0, 1.0, 0.02
    m1 = B.mu1_star(team, Kd, K, e0, "printed")
    assert np.allclose(m1, m1[0]) and close(m1[0], 14.09, RTOL_4SF)
    mu1 = 2 * m1[0]                                    # "mu1 = 2 mu1*" = 28.19
    assert close(mu1, 28.19, RTOL_4SF)
    Mv = B.mv_matrix(team, Kd, mu1, 0.0, e0, K, "printed")[0]
    assert close(Mv[0, 1], -0.476621, RTOL_4SF)
    assert close(Mv[0, 1] ** 2, 0.227167, RTOL_4SF)
    assert close(Mv[1, 1], 0.435140, RTOL_4SF)
    assert close(Mv[0, 0] * Mv[1, 1] - Mv[0, 1] ** 2, 0.207973, RTOL_4SF)
    m2 = B.mu2_star(team, Kd, mu1, K, e0, "printed")
    assert close(m2[0], 18873, RTOL_4SF)
    assert close(B.pd_term(team, mu1, e0, "printed")[0], -15272, RTOL_4SF)
    assert close(B.pd_term(team, mu1, e0, "corrected")[0], -224, RTOL_3SF)
    # lambda_m(M_v) at multiples of mu2* and the saturation limit (GAP 3).
    for f, ref in ((1.01, 0.0021), (1.1, 0.0193), (10.0, 0.151)):
        lm = np.linalg.eigvalsh(B.mv_matrix(team, Kd, mu1, f * m2[0], e0, K, "printed"))[0, 0]
        tol = RTOL_2SF if ref == 0.0021 else RTOL_3SF
        assert close(lm, ref, tol), (f, lm)
    # mu2 -> inf: lambda_m(M_v) -> lambda_m of the leading 2x2 block (eigvalsh of M_v itself
    # loses the small eigenvalue to round-off once M33 ~ 1e16).
    assert close(np.linalg.eigvalsh(Mv[:2, :2])[0], 0.1636, RTOL_3SF)
    o = B.optimal_eta0(team, Kd, mu1, K, "printed")
    assert close(o["eta0"], 0.0733, RTOL_3SF) and close(o["mu2"], 7972, RTOL_4SF)
    # grid check of the closed-form eta0*
    grid = np.linspace(1e-4, o["eta0_max"] * (1 - 1e-6), 20001)
    F = [B.mu2_star(team, Kd, mu1, K, e, "printed").max() for e in grid]
    assert min(F) >= o["mu2"] * (1 - 1e-12)
    g = B.global_optimum(team, Kd, K, "printed")
    assert close(g["mu1"], 49.3, RTOL_3SF)
    assert close(g["eta0"], 0.182, RTOL_3SF)
    assert close(g["mu2"], 6545, RTOL_4SF)


# The Section V table of docs/bounds.md#worked-example-two-pelicans: (variant, K_d, K, mu1_inf,
# mu1*, mu1, mu2*(0.02), eta0*, mu2*(eta0*), global (mu1, eta0, mu2)); each number with the rtol its
# printed precision allows.
S4, S3, S2 = RTOL_4SF, RTOL_3SF, RTOL_2SF
TABLE = [
    ("printed", 0.5, 1.0, (2.95, S3), (5.66, S3), (11.3, S3), (1464, S4), (0.037, S2),
     (1091, S4), (15.0, S3), (0.056, S2), (1053, S4)),
    ("printed", 1.0, 1.0, (11.4, S3), (14.1, S3), (28.2, S3), (18873, S4), (0.073, S2),
     (7972, S4), (49.3, S3), (0.182, S3), (6545, S4)),
    ("printed", 3.0, 1.0, (45.2, S3), (48.0, S3), (95.9, S3), (6.8e5, S2), (0.220, S3),
     (1.02e5, S3), (185, S3), (0.683, S3), (7.44e4, S3)),
    ("sign_safe", 1.0, 0.0, (27.2, S3), (29.9, S3), (59.9, S3), (8.0e4, S2), (0.150, S3),
     (1.68e4, S3), (95.6, S3), (0.345, S3), (1.41e4, S3)),
    ("sign_safe", 1.0, 1.0, (212, S3), (215, S3), (429, S3), (5.4e7, S2), (0.946, S3),
     (1.92e6, S3), (836, S3), (3.08, S3), (1.36e6, S3)),
]


@pytest.mark.parametrize("row", TABLE, ids=lambda r: f"{r[0]}-Kd{r[1]}-K{r[2]}")
def test_theory_table_rows(team, row):
    variant, Kd, K = row[:3]
    t = B.tune_gains(team, Kd, K, variant, eta0=0.02)        # mu1 = 2 mu1*
    o = B.optimal_eta0(team, Kd, t["mu1"], K, variant)
    g = B.global_optimum(team, Kd, K, variant)
    got = [t["mu1_inf_max"], t["mu1_star_max"], t["mu1"], t["mu2_star_max"], o["eta0"],
           o["mu2"], g["mu1"], g["eta0"], g["mu2"]]
    names = ["mu1_inf", "mu1*", "mu1", "mu2*(0.02)", "eta0*", "mu2*(eta0*)", "glob mu1",
             "glob eta0", "glob mu2"]
    for name, val, (ref, rtol) in zip(names, got, row[3:]):
        assert close(val, ref, rtol), (name, val, ref)
    assert t["mu2_binding"] == "mu2*"                  # the PD term is non-binding (worked example)
    # The optimum over mu1 is flat: the table's rounded location is as good as ours.
    at_table = B.optimal_eta0(team, Kd, row[9][0], K, variant)["mu2"]
    assert at_table >= g["mu2"] * (1 - 1e-12)
    assert close(at_table, g["mu2"], RTOL_FLAT_OPTIMUM * 10)


# --- consistency of the jitted margin -----------------------------------------------------------

def _mv_reference(c, i, K_d, Kc, mu1, mu2, e0, variant):
    """M_vi of (37)-(41) written out independently from docs/bounds.md,
    "M_v and Lemma 3" (robot i)."""
    V, p = c["V_M"], len(c["M_m"])
    Mm, MM, CM, MpM = c["M_m"], c["M_M"], c["C_M"], c["M_pM"]
    if variant == "sign_safe":
        coup = sum(Kc[i, j] * (MM[i] * CM[j] / Mm[j] + CM[i]) for j in range(p) if j != i)
        m12 = -0.5 * (K_d[i] + V * CM[i] + 2 * V * coup)
        m22 = Mm[i] * mu1 - 2 * e0 - 0.5 * MpM[i] - 2 * V * CM[i]
        m33 = e0 * (mu2 - 2 * mu1 * V * CM[i] / Mm[i])
    else:
        coup = sum(Kc[i, j] * (Mm[i] / Mm[j] * CM[j] - CM[i]) for j in range(p) if j != i)
        m12 = -0.5 * (K_d[i] - V * CM[i] + 2 * V * coup)
        m22 = Mm[i] * mu1 - 2 * e0 - 0.5 * MpM[i] + 2 * V * CM[i]
        m33 = e0 * (mu2 + 2 * mu1 * V * CM[i] / MM[i])
    return np.array([[K_d[i], m12, mu1 * m12], [m12, m22, 0.0], [mu1 * m12, 0.0, m33]])


def _pd_reference(c, i, mu1, e0, variant):
    Mm, X = c["M_m"][i], e0 * mu1 + 2 * c["V_M"] * c["C_M"][i] * (mu1 + e0 / c["M_m"][i])
    return (e0**2 - X) / Mm**2 if variant == "printed" else (e0**2 - Mm * X) / Mm**2


@pytest.mark.parametrize("variant", B.VARIANTS)
def test_sylvester_consistency(variant):
    """margin > 0 (fixed eta0) <=> K_p, K_d > 0, every M_vi positive definite (eigvalsh) and
    mu2 above every PD term."""
    rng = np.random.default_rng(1234)
    n_pos = n_neg = 0
    for _ in range(400):
        p = int(rng.integers(1, 4))
        Mm = 10 ** rng.uniform(-2.5, 0.5, p)
        c = dict(M_m=Mm, M_M=Mm * 10 ** rng.uniform(0, 1.5, p), C_M=10 ** rng.uniform(-3, 0, p),
                 M_pM=10 ** rng.uniform(-3, 0, p), V_M=10 ** rng.uniform(-1, 0.7))
        K_d = 10 ** rng.uniform(-1.5, 1, p) * np.where(rng.random(p) < 0.03, -1, 1)
        K_p = 10 ** rng.uniform(-1, 2, p) * np.where(rng.random(p) < 0.03, -1, 1)
        Kc = rng.uniform(0, 2, (p, p)) * (rng.random() < 0.7)
        e0 = 10 ** rng.uniform(-3, 0)
        bc = B.BoundConstants(**{k: jnp.asarray(v, dtype=jnp.float64) for k, v in c.items()})
        m1s = B.mu1_star(bc, np.abs(K_d), Kc, e0, variant).max()
        mu1 = max(m1s, 1e-3) * 10 ** rng.normal(0.05, 0.15)
        m2s = B.mu2_star(bc, np.abs(K_d), mu1, Kc, e0, variant).max()
        base = m2s if np.isfinite(m2s) and m2s > 1 else 1e3
        mu2 = base * 10 ** rng.normal(0.05, 0.3)
        g = dict(K_p=jnp.asarray(K_p), K_d=jnp.asarray(K_d), mu1=jnp.asarray(mu1),
                 mu2=jnp.asarray(mu2), K=jnp.asarray(Kc))
        m, code = margin_jit(bc, g, jnp.asarray(e0), variant=variant)
        if abs(float(m)) < SYLVESTER_BOUNDARY_GUARD:
            continue
        lam = [np.linalg.eigvalsh(_mv_reference(c, i, K_d, Kc, mu1, mu2, e0, variant))
               for i in range(p)]
        scale = [np.abs(L).max() for L in lam]
        if min(abs(L[0]) / s for L, s in zip(lam, scale)) < SYLVESTER_BOUNDARY_GUARD:
            continue
        pd_ok = all(mu2 > _pd_reference(c, i, mu1, e0, variant) for i in range(p))
        expect = bool(np.all(K_p > 0) and np.all(K_d > 0) and pd_ok
                      and all(L[0] > 0 for L in lam))
        assert (float(m) > 0) == expect, (c, K_d, K_p, mu1, mu2, e0, float(m), int(code))
        n_pos += expect
        n_neg += not expect
    assert n_pos > 50 and n_neg > 50        # both outcomes are exercised


def test_best_eta0_margin_and_requirements(pel_cf, V_M):
    """Best-eta0 (golden section + closed-form candidates, jitted) agrees with the scipy
    minimisation, and dominates every fixed eta0."""
    other = B.closed_form_pelican_constants(
        dataclasses.replace(Pelican.default(), m2=jnp.asarray(2 * 2.0458)), V_M)
    # (Each (team size, variant) pair costs compilations: identical robots are covered by the
    # worked-example tests; here a heterogeneous pair in every variant and a triple in one.)
    for team, variants in (([pel_cf, other], B.VARIANTS), ([pel_cf, other, pel_cf], ("printed",))):
        bc = B.BoundConstants.from_model_constants(team)
        p = len(team)
        for variant in variants:
            Kd = np.linspace(0.7, 1.3, p)
            for K in (0.0, 0.5):
                mu1 = 2.5 * B.mu1_star(team, Kd, K, 0.02, variant).max()
                ref = B.optimal_eta0(team, Kd, mu1, K, variant)
                req = requirements_jit(bc, jnp.asarray(Kd), jnp.asarray(mu1),
                                       B.coupling_matrix(K, p, jnp), None, variant=variant)
                assert close(float(req["mu2_req"]), ref["mu2"], RTOL_GOLDEN_VS_SCIPY)
                g = dict(K_p=jnp.ones(p), K_d=jnp.asarray(Kd), mu1=jnp.asarray(mu1),
                         mu2=jnp.asarray(1.3 * ref["mu2"]), K=B.coupling_matrix(K, p, jnp))
                m_best, b_best = margin_jit(bc, g, None, variant=variant)
                assert float(m_best) > 0 and int(b_best) in (B.BIND_MU1, B.BIND_MU2)
                assert close(float(m_best), 0.3 / 2.3, 1e-6) or int(b_best) == B.BIND_MU1
                for e in np.linspace(0.05, 0.999, 7) * ref["eta0_max"]:
                    m_fix, _ = margin_jit(bc, g, jnp.asarray(e), variant=variant)
                    assert float(m_fix) <= float(m_best) + 1e-12
                # Just below the optimal requirement the best-eta0 margin is negative.
                g2 = dict(g, mu2=jnp.asarray(0.999 * ref["mu2"]))
                m2_, b2_ = margin_jit(bc, g2, None, variant=variant)
                assert float(m2_) < 0 and int(b2_) == B.BIND_MU2


# --- heterogeneous teams and coupling -----------------------------------------------------------

def test_heterogeneous_team_takes_max(pel_cf, V_M):
    scaled = B.closed_form_pelican_constants(Pelican.default().scaled(1.7), V_M)
    team = [pel_cf, scaled]
    Kd = 1.0
    for variant, K in (("printed", 0.0), ("printed", 1.0), ("corrected", 1.0),
                       ("sign_safe", 0.0)):
        single = [B.mu1_star([c], Kd, None, 0.02, variant)[0] for c in team]
        both = B.mu1_star(team, Kd, K, 0.02, variant)
        # For a scaled copy C_M/M_m is unchanged, so the printed K-bracket of (39) cancels.
        assert np.allclose(both, single, rtol=1e-12)
        mu1 = 2 * max(single)
        s2 = [B.mu2_star([c], Kd, mu1, None, 0.02, variant)[0] for c in team]
        assert close(B.mu2_star(team, Kd, mu1, K, 0.02, variant).max(), max(s2), 1e-12)
        t = B.tune_gains(team, Kd, K, variant)
        assert close(t["mu1_star_max"], max(single), 1e-12)
        assert single[0] != pytest.approx(single[1], rel=1e-3)     # the max is not trivial


def test_coupling_enters_for_different_robots(pel_cf, V_M):
    other = B.closed_form_pelican_constants(
        dataclasses.replace(Pelican.default(), m2=jnp.asarray(2 * 2.0458)), V_M)
    team = [pel_cf, other]
    c = B.as_numpy_constants(team)
    for variant in ("printed", "sign_safe"):
        Kd = np.array([1.0, 1.5])
        Kc = np.array([[0.0, 0.7], [0.3, 0.0]])
        Mv = B.mv_matrix(team, Kd, 30.0, 1e4, 0.02, Kc, variant)
        cd = dict(M_m=c.M_m, M_M=c.M_M, C_M=c.C_M, M_pM=c.M_pM, V_M=float(c.V_M))
        for i in range(2):
            np.testing.assert_allclose(Mv[i], _mv_reference(cd, i, Kd, Kc, 30.0, 1e4, 0.02,
                                                            variant), rtol=1e-13)
        assert not np.allclose(B.mu1_star(team, Kd, Kc, 0.02, variant),
                               B.mu1_star(team, Kd, 0.0, 0.02, variant))
    # (p, p, n) per-joint gains reduce to the max over joints.
    K3 = np.stack([Kc, 2 * Kc], axis=-1)
    np.testing.assert_allclose(B.coupling_matrix(K3, 2), 2 * Kc)
    np.testing.assert_allclose(B.mu1_star(team, 1.0, K3, 0.02, "sign_safe"),
                               B.mu1_star(team, 1.0, 2 * Kc, 0.02, "sign_safe"))


# --- binding codes, vmap, report ------------------------------------------------------------------

def test_binding_codes(team):
    bc = B.BoundConstants.from_model_constants(team)
    base = dict(K_p=jnp.array([10.0, 10.0]), K_d=jnp.array([1.0, 1.0]), mu1=jnp.asarray(28.19),
                mu2=jnp.asarray(2e4), K=jnp.ones((2, 2, 2)))
    m, b = B.theorem3_margin(bc, base, 0.02)
    assert float(m) > 0 and int(b) == B.BIND_MU2
    # log ratio of the binding condition: margin = tanh(log(mu2/mu2*)/2).
    m2s = B.mu2_star(team, 1.0, 28.19, 1.0, 0.02, "printed")[0]
    assert close(float(m), math.tanh(0.5 * math.log(2e4 / m2s)), 1e-10)
    cases = [(dict(K_p=jnp.array([10.0, -1.0])), 0.02, B.BIND_KP),
             (dict(K_d=jnp.array([1.0, -1.0])), 0.02, B.BIND_KD),
             (dict(), -0.01, B.BIND_ETA0),
             (dict(mu1=jnp.asarray(10.0)), 0.02, B.BIND_MU1),
             (dict(mu1=jnp.asarray(10.0)), None, B.BIND_MU1),
             (dict(mu2=jnp.asarray(1e4)), 0.02, B.BIND_MU2),
             (dict(mu2=jnp.asarray(7.9e3)), None, B.BIND_MU2)]
    for upd, e0, code in cases:
        m, b = margin_jit(bc, {**base, **upd}, None if e0 is None else jnp.asarray(e0))
        assert float(m) <= 0 and int(b) == code, (upd, e0, float(m), int(b))
    assert float(margin_jit(bc, {**base, "mu2": jnp.asarray(8.0e3)}, None)[0]) > 0
    # The printed PD term binds only for M_m of order 1 SI unit or more.
    big = B.BoundConstants(M_m=jnp.array([10.0]), M_M=jnp.array([20.0]), C_M=jnp.array([0.1]),
                           M_pM=jnp.array([0.1]), V_M=jnp.asarray(1.0))
    g = dict(K_p=jnp.array([1.0]), K_d=jnp.array([0.1]), mu1=jnp.asarray(2.0),
             mu2=jnp.asarray(0.1), K=None)
    m, b = B.theorem3_margin(big, g, 5.0, "printed")
    assert float(m) < 0 and int(b) == B.BIND_PD
    assert len(B.BINDING_NAMES) == 6


def test_vmap_1e5_gain_sets(team):
    bc = B.BoundConstants.from_model_constants(team)
    N = 100_000
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(0), 3)
    gains = dict(K_p=jnp.full((N, 2), 10.0),
                 K_d=jnp.exp(jax.random.uniform(k1, (N, 2), minval=-2.0, maxval=2.0)),
                 mu1=jnp.exp(jax.random.uniform(k2, (N,), minval=0.0, maxval=7.0)),
                 mu2=jnp.exp(jax.random.uniform(k3, (N,), minval=0.0, maxval=16.0)),
                 K=jnp.ones((N, 2, 2, 2)))
    for e0 in (None, 0.02):
        f = jax.jit(jax.vmap(lambda g: B.theorem3_margin(bc, g, e0, "printed")))
        m, b = f(gains)
        assert m.shape == (N,) and b.shape == (N,)
        assert bool(jnp.all(jnp.isfinite(m))) and bool(jnp.all((m >= -1) & (m <= 1)))
        assert 0 < float(jnp.mean(m > 0)) < 1


def test_margin_gradient_finite(team):
    bc = B.BoundConstants.from_model_constants(team)
    # mu2 = 1e4 binds both with eta0 = 0.02 (vs 18873) and with the best eta0 (vs 7972).
    g = dict(K_p=jnp.array([10.0, 10.0]), K_d=jnp.array([1.0, 1.0]), mu1=jnp.asarray(28.19),
             mu2=jnp.asarray(1e4), K=jnp.ones((2, 2)))
    for e0 in (None, 0.02):
        grads = jax.jit(jax.grad(lambda gg: B.theorem3_margin(bc, gg, e0)[0]))(g)
        assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(grads))
        assert float(grads["mu2"]) > 0


def test_report_and_table(team):
    rep = B.bounds_report(team, dict(K_p=10.0, K_d=1.0, mu1=28.19, mu2=2e4), K=1.0,
                          variant="printed", eta0=0.02)
    s = json.dumps(rep, allow_nan=False)
    assert json.loads(s)["variant"] == "printed"
    assert close(rep["mu1_star_max"], 14.09, RTOL_4SF)
    assert close(rep["eta0_opt"]["mu2"], B.optimal_eta0(team, 1.0, 28.19, 1.0)["mu2"], 1e-12)
    assert close(rep["global_optimum"]["mu2"], 6545, RTOL_4SF)
    assert rep["theorem3"]["fixed_eta0"]["satisfied"]
    assert rep["theorem3"]["fixed_eta0"]["binding"] == "mu2 > mu2*"
    txt = B.format_bounds_table(rep)
    assert "mu1*" in txt and "global optimum" in txt and "SATISFIED" in txt
    # Without mu1/mu2 the report follows the Section V rule mu1 = 2 mu1*.
    rep2 = B.bounds_report(team, dict(K_d=1.0), K=None, variant="sign_safe")
    assert "theorem3" not in rep2 and close(rep2["mu1"], 59.9, RTOL_3SF)
    json.dumps(rep2, allow_nan=False)
    B.format_bounds_table(rep2)
    with pytest.raises(ValueError):
        B.mu1_star(team, 1.0, variant="bogus")
