"""Closed-loop correctness (tests B3, B4, B6 of docs/reliability.md): Lemma 2, the full-state loop
(10)/(11), decoupling at K = 0, observer invariance, master-slave, RK4 order and agreement with
scipy DOP853."""
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.stats import linregress

import helpers as H
from jaxsync.backend import ARRAY
from jaxsync.closed_loop import ContextView, estimated_state_field, full_state_field, make_context
from jaxsync.codes import Status
from jaxsync.build import team_terms
from jaxsync.coupling import coupling_difference
from jaxsync.integrate import rk4_step, rk4_substeps
from jaxsync.observer import observer_literal
from jaxsync.simulate import simulate_jit
from jaxsync.types import State

#: Round-off level for identities evaluated once at one state in float64 (a few hundred ulps
#: of O(1..1e3) quantities).
ROUNDOFF = 1e-10
#: RK4 at h = 1 ms on these gains leaves energy-like quantities accurate to ~1e-9 per step;
#: allowed increase of V (11) between samples.
V_INTEGRATION_TOL = 1e-8

rng = np.random.default_rng(7)
#: velocity-estimate errors [rad/s] of docs/bounds.md#worked-example-two-pelicans
Z0 = jnp.array([[2.0, -2.0], [-1.0, 1.5]])


def random_state(p=2, n=2, scale=1.0):
    a = lambda: jnp.asarray(rng.normal(size=(p, n)) * scale)
    return State(q=a(), q_dot=a(), q_hat=a(), v_hat=a())


#: RK4's global error is C h^4 + O(h^5): halving h from 1/20 to 1/40 divides it by 16 up to the
#: O(h) relative size of the next term (measured 15.7-16.0 on the ODEs below); a third-order
#: method would give ~8, a fifth-order ~32.
RK4_ERROR_RATIO, RK4_ERROR_RATIO_ATOL = 16.0, 1.0


@pytest.mark.parametrize("field, y0, exact", [
    (lambda t, y, c: (y, None), 1.0, np.exp(1.0)),                          # y' = y
    (lambda t, y, c: (-2.0 * t * y, None), 1.0, np.exp(-1.0)),              # y = exp(-t^2)
    (lambda t, y, c: ((y[1], -y[0]), None), (1.0, 0.0), np.cos(1.0)),       # x'' = -x, a pytree
], ids=["growth", "time_dependent", "oscillator"])
def test_rk4_step_is_fourth_order(field, y0, exact):
    """rk4_step integrates ODEs with known solutions to t = 1; the global error falls by
    2^4 when the step halves."""
    errs = []
    for n in (20, 40):
        h = 1.0 / n
        y = jax.tree_util.tree_map(jnp.asarray, y0)
        for k in range(n):
            y, _ = rk4_step(field, jnp.asarray(k * h), y, jnp.asarray(h), None)
        errs.append(abs(float(jax.tree_util.tree_leaves(y)[0]) - exact))
    assert abs(errs[0] / errs[1] - RK4_ERROR_RATIO) < RK4_ERROR_RATIO_ATOL, errs


#: rk4_substeps vs n separate rk4_step calls: the same IEEE operations, but compiled into
#: differently fused programs (a loop under jit vs op-by-op calls; XLA's CPU backend contracts a
#: multiply and an add into one FMA inside a fused kernel), so a few ulps of O(1) values.
RK4_SUBSTEPS_RTOL = 1e-14


@pytest.mark.parametrize("traced_n", [False, True], ids=["static_n", "traced_n"])
def test_rk4_substeps_is_n_rk4_steps_with_aux_at_the_start(traced_n):
    """rk4_substeps (the simulation's substep loop) takes n classical RK4 steps, step i from
    t0 + i h: against n calls of rk4_step on a pytree, time-dependent field; on y' = lam y it
    multiplies by R(h lam)^n, R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 (RK4's stability
    polynomial, closed form); its aux is the field's at the start (t0, y0), not the last
    step's."""
    lam, t0, h, n = -3.0, 0.25, 0.1, 5
    field = lambda t, y, c: ((lam * y[0] + jnp.sin(t), y[0] * t ** 3 - y[1]),
                             {"t": t, "y0": y[0]})
    y0 = (jnp.asarray(1.0), jnp.asarray(-0.5))
    args = (field, jnp.asarray(t0), y0, jnp.asarray(h), None)
    if traced_n:
        y_n, aux = jax.jit(lambda n_: rk4_substeps(*args, n_))(jnp.asarray(n, jnp.int32))
    else:
        y_n, aux = rk4_substeps(*args, n)
    y = y0
    for k in range(n):
        y, a = rk4_step(field, jnp.asarray(t0 + k * h), y, jnp.asarray(h), None)
        if k == 0:
            aux_ref = a
    for got, ref in zip(y_n, y):
        assert float(got) == pytest.approx(float(ref), rel=RK4_SUBSTEPS_RTOL)
    assert float(aux["t"]) == t0 and float(aux["y0"]) == 1.0 == float(aux_ref["y0"])
    # the linear scalar field alone: R(z)^n, up to round-off
    lin = lambda t, y, c: (lam * y, {"y": y})
    z = h * lam
    R = 1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24
    got, aux = rk4_substeps(lin, jnp.asarray(t0), jnp.asarray(2.0), jnp.asarray(h), None, n)
    assert float(got) == pytest.approx(2.0 * R ** n, rel=RK4_SUBSTEPS_RTOL)
    assert float(aux["y"]) == 2.0


@pytest.mark.parametrize("p", [2, 3])
def test_lemma2_literal_observer_reproduces_x(p):
    """Feeding tau of (14) into the literal observer (19) gives back x = M_c^-1 y (Lemma 2),
    with non-symmetric coupling and a mismatched model."""
    plant = H.pelican_team(scales=(1.0,) * p)
    model = H.pelican_team(scales=tuple(1.0 + 0.1 * i for i in range(p)))
    K = jnp.asarray(rng.uniform(0.0, 3.0, size=(p, p, 2))) * (1.0 - jnp.eye(p))[:, :, None]
    g = H.gains(p=p, fc=0.0)
    g = type(g)(K_p=jnp.asarray(rng.uniform(1, 20, p)), K_d=jnp.asarray(rng.uniform(0.5, 3, p)),
                mu1=g.mu1, mu2=g.mu2, K=K, friction_comp=g.friction_comp)
    prob = H.problem(plant=plant, model=model, disturbance=H.zero_disturbance(p))
    y = random_state(p)
    t = jnp.asarray(0.37)
    ctx = make_context(prob, g)
    dy, aux = estimated_state_field(t, y, ctx)
    _, dv_lit = observer_literal(ARRAY, ContextView(ARRAY, ctx), team_terms(model, y.q),
                                 y.q - y.q_hat, y.v_hat, aux["tau"])
    np.testing.assert_allclose(dv_lit, aux["x"], rtol=0, atol=ROUNDOFF * float(jnp.max(jnp.abs(aux["x"]))))
    np.testing.assert_allclose(dy.v_hat, aux["x"], rtol=0, atol=0)


def _s_dynamics_residual(prob, g, y, t):
    """M s_ddot + (C(q, q_dot) + K_d) s_dot + K_p s, (p, n), for the full-state loop (10)."""
    dy, _ = full_state_field(t, y, make_context(prob, g))
    q_d, q_dot_d, q_ddot_d = prob.trajectory.evaluate(t)
    K = g.K
    s = y.q - q_d + coupling_difference(K, y.q)
    s_dot = y.q_dot - q_dot_d + coupling_difference(K, y.q_dot)
    s_ddot = dy.q_dot - q_ddot_d + coupling_difference(K, dy.q_dot)
    T = team_terms(prob.plant, y.q)
    C_sdot = jnp.einsum("pkjl,pl,pj->pk", T.Gamma, y.q_dot, s_dot)
    return (jnp.einsum("pkj,pj->pk", T.M, s_ddot) + C_sdot + g.K_d[:, None] * s_dot
            + g.K_p[:, None] * s), T, s, s_dot


def test_full_state_s_dynamics_and_lyapunov():
    """(10) holds along a simulated run and V of (11) does not increase beyond RK4 error."""
    prob, g = H.problem(), H.gains(k=2.0)
    y0 = H.state()
    y0 = State(q=y0.q, q_dot=y0.q_dot + jnp.array([[0.5, -0.3], [0.2, 0.1]]), q_hat=y0.q,
               v_hat=y0.q_dot)
    m, tr = simulate_jit(prob, g, y0, 1e-3, H.THR, controller="full_state", n_steps=2000,
                         substeps=1, record_every=10)
    Vs = []
    for k in range(0, tr["t"].shape[0], 5):
        y = State(q=tr["q"][k], q_dot=tr["q_dot"][k], q_hat=tr["q_hat"][k], v_hat=tr["v_hat"][k])
        res, T, s, s_dot = _s_dynamics_residual(prob, g, y, tr["t"][k])
        assert float(jnp.max(jnp.abs(res))) < ROUNDOFF * 100
        Vs.append(float(0.5 * jnp.einsum("pk,pkj,pj->", s_dot, T.M, s_dot)
                        + 0.5 * jnp.sum(g.K_p[:, None] * s**2)))
    dV = np.diff(Vs)
    assert np.all(dV <= V_INTEGRATION_TOL), dV.max()
    assert Vs[-1] < 0.5 * Vs[0]
    assert int(m.status) in (Status.CONVERGED, Status.BOUNDED, Status.STILL_CONVERGING)


def test_zero_coupling_is_p_independent_trackers():
    """K = 0: each robot's trajectory does not depend on the others (bitwise), and permuting
    the robots permutes the outputs (B6 iii, iv)."""
    prob, g = H.problem(), H.gains(k=0.0)
    base = H.state(z0=Z0)
    other = H.state(e0=jnp.array([[0.3, -0.2], [0.9, -0.7]]), z0=jnp.array([[2.0, -2.0], [3.0, 0.1]]))
    kw = dict(n_steps=500, substeps=1, record_every=50)
    _, a = simulate_jit(prob, g, base, 1e-3, H.THR, **kw)
    _, b = simulate_jit(prob, g, other, 1e-3, H.THR, **kw)
    np.testing.assert_array_equal(a["q"][:, 0], b["q"][:, 0])
    np.testing.assert_array_equal(a["v_hat"][:, 0], b["v_hat"][:, 0])
    swapped = jax.tree_util.tree_map(lambda x: x[::-1], base)
    _, c = simulate_jit(prob, g, swapped, 1e-3, H.THR, **kw)
    np.testing.assert_array_equal(a["q"][:, ::-1], c["q"])


def test_observer_errors_stay_zero_with_exact_model_and_estimated_equals_full_state():
    """Trivial observer (docs/equations.md#error-dynamics-and-what-follows-from-them): q_hat(0) =
    q(0), v_hat(0) = q_dot(0), exact model -> q_tilde = z = 0 for all t, and the estimated-state
    loop coincides with the full-state loop."""
    prob, g = H.problem(), H.gains(k=1.0)
    y0 = H.state()
    kw = dict(n_steps=2000, substeps=1, record_every=50)
    m, a = simulate_jit(prob, g, y0, 1e-3, H.THR, controller="observer", **kw)
    _, b = simulate_jit(prob, g, y0, 1e-3, H.THR, controller="full_state", **kw)
    assert float(np.max(m.peak_q_tilde)) < ROUNDOFF
    assert float(np.max(m.peak_z)) < ROUNDOFF * 100   # z ~ 1e-14 rad/s: round-off of x
    np.testing.assert_allclose(a["q"], b["q"], atol=1e-9)


def test_observer_converges_from_velocity_estimate_error():
    """Worked example (docs/bounds.md): z(0) = ((2,-2),(-1,1.5)) rad/s, low gains mu1 = 20,
    mu2 = 300 -> converges."""
    prob, g = H.problem(), H.gains(mu1=20.0, mu2=300.0)
    m, _ = simulate_jit(prob, g, H.state(z0=Z0), 1e-3, H.THR, n_steps=10000, substeps=1)
    assert int(m.status) == Status.CONVERGED
    assert float(np.max(m.final_z)) < 1e-3
    # docs/bounds.md#worked-example-two-pelicans: the decay is the s-mode rate of (10), about
    # 1.39 1/s; 10 % covers the envelope-fit bias of the 64-bin estimate.
    assert abs(float(m.decay_rate) - 1.39) < 0.14


def test_master_slave_converges():
    prob, g = H.problem(), H.gains(topology="master_slave", k=5.0)
    m, _ = simulate_jit(prob, g, H.state(z0=Z0), 1e-3, H.THR, n_steps=10000, substeps=1)
    assert int(m.status) == Status.CONVERGED
    assert float(m.final_e_pair[0]) < 1e-4


# ---------------------------------------------------------------- RK4 against scipy DOP853
def _reference(prob, g, y0, T, controller="observer"):
    ctx = make_context(prob, g)
    flat0, unravel = jax.flatten_util.ravel_pytree(y0)
    field = {"observer": estimated_state_field, "full_state": full_state_field}[controller]
    f = jax.jit(lambda t, v: jax.flatten_util.ravel_pytree(field(t, unravel(v), ctx)[0])[0])
    sol = solve_ivp(lambda t, v: np.asarray(f(jnp.asarray(t), jnp.asarray(v))), (0.0, T),
                    np.asarray(flat0), method="DOP853", rtol=1e-12, atol=1e-12)
    assert sol.success
    return sol.y[:, -1]


def _final(tr):
    y = State(q=tr["q"][-1], q_dot=tr["q_dot"][-1], q_hat=tr["q_hat"][-1], v_hat=tr["v_hat"][-1])
    return np.asarray(jax.flatten_util.ravel_pytree(y)[0])


#: output steps of the two DOP853 comparisons: both run ONE compiled program (n_steps and
#: record_every are static, the substeps and dt are traced), the step size set by the substeps
N_OUT = 80


def test_rk4_order_against_dop853():
    """B3: error at T = 1 s versus h = T / (80 * 2^j), j = 0..4 (12.5 ms to 0.78 ms): log-log
    slope 4 +- 0.5."""
    prob, g = H.problem(), H.gains(mu1=20.0, mu2=300.0, k=1.0)
    y0 = H.state(z0=Z0)
    T = 1.0
    ref = _reference(prob, g, y0, T)
    errs, hs = [], []
    for j in range(5):
        s = 2**j
        # one record at the end only: record_every = n_steps
        _, tr = simulate_jit(prob, g, y0, T / N_OUT, H.THR, n_steps=N_OUT, substeps=s,
                             record_every=N_OUT)
        errs.append(np.linalg.norm(_final(tr) - ref))
        hs.append(T / (N_OUT * s))
    slope = linregress(np.log(hs), np.log(errs)).slope
    assert 3.5 <= slope <= 4.5, (slope, errs)


def test_rk4_matches_dop853_over_5s():
    """Over 5 s the RK4 result agrees with DOP853 (rtol = atol = 1e-12) to 1e-8 relative,
    with bound-satisfying gains (mu1 = 50.25, mu2 = 6700) and h = 0.25 ms."""
    prob, g = H.problem(), H.gains(k=1.0)
    y0 = H.state(z0=Z0)
    T = 5.0
    ref = _reference(prob, g, y0, T)
    _, tr = simulate_jit(prob, g, y0, T / N_OUT, H.THR, n_steps=N_OUT, substeps=250,
                         record_every=N_OUT)      # h = 5 / (80 * 250) = 0.25 ms
    rel = np.linalg.norm(_final(tr) - ref) / np.linalg.norm(ref)
    assert rel < 1e-8, rel
