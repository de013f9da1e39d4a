"""The optimisation core (jaxsync/optimize: params, objective, gradients; docs/gradients.md):
forward- and reverse-mode gradients against central finite differences (per free parameter:
for a scalar loss that is the whole derivative, so jax's check_grads along random directions
would add a compile of its own jvp and vjp programs and nothing else), forward == reverse,
NaN safety of a batch with a diverging run, the parametrisation's admissibility, and that checkpointing bounds the reverse pass's memory.

Problems: configs/pelican_pair.yaml, 0.2 s at dt = 1 ms (200 output steps); the continuous
loop without friction (one RK4 step per dt) and the sampled loop at Ts = 1 ms with friction
(ROS2 x 2), measurement noise on, no quantization or saturation (the smooth objective). One
loss function per loop (module fixtures), batches of B = 4 runs throughout (one compile each
for the loss, the forward and the reverse gradient). The gradient programs take minutes to
compile on a 2-core CPU (the unrolled component kernel, differentiated), so the tests that
compile them are marked slow; the persistent compilation cache makes reruns fast.
"""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsync.build import build
from jaxsync.config import load_run_config
from jaxsync.optimize import (FORWARD_MAX_PARAMS, Batch, FreeParam, Parametrisation, Weights,
                              gains_from_x, make_batch, make_loss, start_values, value_and_grad)
from jaxsync.optimize.objective import TERMS, default_block
from jaxsync.sweep import spec as S
from jaxsync.types import State

BASE = ["simulation.T=0.2", "verdict.window=0.1"]
#: every term on, so that each one's derivative is checked (weights make the terms comparable)
WEIGHTS = Weights(ise_e=1.0, ise_pair=1.0, itae=10.0, effort=1e-5, saturation=1.0,
                  observer=1.0, velocity=1e-3, ultimate=1.0, window=0.05)
B = 4

#: central finite differences vs AD, relative to the gradient's largest entry (1e-5 is the
#: requirement of the objective's docs). The FD step DU = 1e-5 in u: the sampled loop's friction
#: tanh(50 q_dot) gives the loss large higher derivatives, so the truncation error of larger steps
#: is not small (measured for d loss / d u_K_p, AD -1.289394e-2: FD -1.2651e-2 at DU = 1e-3,
#: -1.28865e-2 at 1e-4 (5.8e-4 off), -1.289387e-2 at 1e-5 (5e-6 off)); round-off ~ 1e-16 |f| / DU
#: ~ 1e-12 relative.
FD_RTOL = 1e-5
DU = 1e-5
#: forward vs reverse mode: the same derivative computed in a different order (a scan of 200
#: steps, sums in another order): round-off, observed ~1e-14 relative.
FWD_REV_RTOL = 1e-10
#: the batch with a diverging run vs the batch without it: the same per-run gradients summed
#: in another order and divided by 2 vs 4 (exact): a few ulps.
DIVERGED_RTOL = 1e-13
#: the parametrisation's round trip x -> u -> x (exp/log/sigmoid/logit, each a few ulps)
ROUND_TRIP_RTOL = 1e-12


def _par():
    return Parametrisation((FreeParam("K_p", 0, 0.1, 1e3), FreeParam("K_d", None, 0.01, 100.0),
                            FreeParam("mu1", None, 1.0, math.inf),
                            FreeParam("coupling", 1, 1e-3, 10.0)))


def _setup(overrides):
    built = build(load_run_config("configs/pelican_pair.yaml", BASE + overrides))
    par = _par()
    ic = S.InitialSpec(family="full", radii=(0.3,), count=B, seed=3)
    batch = make_batch(built, ic, S.ic_root_key(ic), np.arange(B))
    loss = make_loss(built, par, WEIGHTS, n_steps=built.n_steps)
    u0 = jnp.asarray(par.to_u(start_values(par, built.gains, built.pattern)))
    return dict(built=built, par=par, batch=batch, loss=loss, u0=u0,
                loss_jit=jax.jit(loss), fwd=jax.jit(value_and_grad(loss, "forward")),
                rev=jax.jit(value_and_grad(loss, "reverse")))


@pytest.fixture(scope="module")
def cont():
    return _setup(["robots.friction=null"])


@pytest.fixture(scope="module")
def sampled():
    return _setup(["controller.sample_time=1e-3", "measurement.noise_std=1e-4"])


def _fd(loss_jit, u0, batch):
    g = []
    for i in range(u0.shape[0]):
        e = jnp.zeros_like(u0).at[i].set(DU)
        g.append((float(loss_jit(u0 + e, batch)[0]) - float(loss_jit(u0 - e, batch)[0]))
                 / (2 * DU))
    return np.asarray(g)


def _close(a, b, rtol):
    a, b = np.asarray(a), np.asarray(b)
    return np.max(np.abs(a - b)) <= rtol * np.max(np.abs(b))


@pytest.mark.slow
@pytest.mark.parametrize("loop", ["cont", "sampled"])
def test_gradients_match_central_differences(loop, request):
    """Forward- and reverse-mode gradients of the smooth objective equal central finite
    differences per free parameter to FD_RTOL, and each other to FWD_REV_RTOL."""
    s = request.getfixturevalue(loop)
    (l_f, aux), g_f = s["fwd"](s["u0"], s["batch"])
    (l_r, _), g_r = s["rev"](s["u0"], s["batch"])
    l0, _ = s["loss_jit"](s["u0"], s["batch"])
    assert bool(jnp.all(aux["alive"])) and float(aux["n_alive"]) == B
    assert float(l_f) == pytest.approx(float(l0), rel=1e-14)
    assert float(l_r) == pytest.approx(float(l0), rel=1e-14)
    # every term contributes (so every term's derivative is in the check), saturation aside
    for name in TERMS:
        if name != "saturation":
            assert np.all(np.asarray(aux["terms"][name]) > 0), name
    g_fd = _fd(s["loss_jit"], s["u0"], s["batch"])
    assert np.all(np.abs(g_fd) > 0)
    assert _close(g_f, g_fd, FD_RTOL), (g_f, g_fd)
    assert _close(g_r, g_fd, FD_RTOL), (g_r, g_fd)
    assert _close(g_f, g_r, FWD_REV_RTOL), (g_f, g_r)


@pytest.mark.slow
def test_common_random_numbers_deterministic(sampled):
    """A fixed batch gives the same loss twice (a deterministic sample average); another
    noise run index changes it (the noise is really there)."""
    l1 = float(sampled["loss_jit"](sampled["u0"], sampled["batch"])[0])
    l2 = float(sampled["loss_jit"](sampled["u0"], sampled["batch"])[0])
    other = Batch(y0=sampled["batch"].y0, run=sampled["batch"].run + 100)
    l3 = float(sampled["loss_jit"](sampled["u0"], other)[0])
    assert l1 == l2
    assert l3 != l1


def _rows(batch, idx):
    return Batch(y0=jax.tree_util.tree_map(lambda a: a[np.asarray(idx)], batch.y0),
                 run=batch.run[np.asarray(idx)])


@pytest.mark.slow
def test_diverging_run_gradient_is_that_of_the_batch_without_it(cont):
    """Rows 2 and 3 get a huge velocity error (q_dot + 1e4 rad/s: RK4 at 1 ms is unstable
    there): they hit the guard (alive False), the loss and both gradients are finite and equal
    to those of the batch of rows 0, 1 twice (same mean of the alive runs) to DIVERGED_RTOL."""
    good = _rows(cont["batch"], [0, 1, 0, 1])
    y0 = cont["batch"].y0
    wild = State(q=y0.q, q_dot=y0.q_dot.at[2:].add(1e4), q_hat=y0.q_hat, v_hat=y0.v_hat)
    bad = Batch(y0=jax.tree_util.tree_map(lambda a, b: a.at[2:].set(b[2:]),
                                          _rows(cont["batch"], [0, 1, 0, 1]).y0, wild),
                run=cont["batch"].run)
    for key in ("fwd", "rev"):
        (l_b, aux_b), g_b = cont[key](cont["u0"], bad)
        (l_g, aux_g), g_g = cont[key](cont["u0"], good)
        assert np.asarray(aux_b["alive"]).tolist() == [True, True, False, False]
        assert bool(jnp.all(aux_g["alive"]))
        assert np.all(np.isfinite(np.asarray(g_b)))
        expected = float(l_g) + WEIGHTS.divergence * 2 / B
        assert float(l_b) == pytest.approx(expected, rel=DIVERGED_RTOL)
        assert _close(g_b, g_g, DIVERGED_RTOL), (key, g_b, g_g)


def test_parametrisation_admissible_for_any_u():
    """to_x maps every finite u, however wild, into [lo, hi], finite; gradients finite."""
    par = _par()
    for v in (0.0, 1.0, -1.0, 1e6, -1e6, 1e300, -1e300, 1.7e308, -1.7e308):
        u = jnp.full((len(par),), v)
        x = np.asarray(par.to_x(u))
        assert np.all(np.isfinite(x)), v
        for p, xi in zip(par.params, x):
            assert p.lo <= xi <= p.hi, (p.label, v, xi)
        g = jax.jacfwd(par.to_x)(u)
        assert np.all(np.isfinite(np.asarray(g))), v


def test_parametrisation_round_trip():
    """x -> to_u -> to_x returns x to ROUND_TRIP_RTOL across each box, edges included."""
    par = _par()
    for p in par.params:
        one = Parametrisation((p,))
        hi = p.hi if p.bounded else p.lo * 1e8
        xs = np.geomspace(p.lo * (1 + 1e-9), hi * (1 - 1e-9), 201)
        for x in xs:
            back = float(one.to_x(jnp.asarray(one.to_u(np.array([x]))))[0])
            assert back == pytest.approx(x, rel=ROUND_TRIP_RTOL), (p.label, x, back)


def test_parametrisation_labels_and_errors():
    par = _par()
    assert par.labels == ("K_p[1]", "K_d", "mu1", "coupling[2]")
    with pytest.raises(ValueError, match="lo"):
        FreeParam("K_p", None, 0.0, 1.0)
    with pytest.raises(ValueError, match="hi"):
        FreeParam("mu1", None, 2.0, 1.0)
    with pytest.raises(ValueError, match="mu2"):
        FreeParam("mu2", 0, 1.0, 2.0)
    with pytest.raises(ValueError, match="K_p\\[1\\]"):
        par.to_u(np.array([1e4, 1.0, 50.0, 1.0]))


def test_gains_from_x_sets_what_it_says(cont):
    """gains_from_x of the start values gives the base gains back; each free gain lands where
    its label says (K_p of robot 1 only, K_d of all, mu1, row 2 of the coupling)."""
    b, par = cont["built"], cont["par"]
    x0 = start_values(par, b.gains, b.pattern)
    np.testing.assert_array_equal(x0, [10.0, 1.0, 50.25, 1.0])
    g0 = gains_from_x(par, b.gains, b.pattern, jnp.asarray(x0))
    for f in ("K_p", "K_d", "mu1", "mu2", "K"):
        np.testing.assert_array_equal(np.asarray(getattr(g0, f)), np.asarray(getattr(b.gains, f)))
    g = gains_from_x(par, b.gains, b.pattern, jnp.asarray([3.0, 2.0, 40.0, 0.5]))
    np.testing.assert_array_equal(np.asarray(g.K_p), [3.0, 10.0])
    np.testing.assert_array_equal(np.asarray(g.K_d), [2.0, 2.0])
    assert float(g.mu1) == 40.0 and float(g.mu2) == 6700.0
    np.testing.assert_array_equal(np.asarray(g.K[0]), np.asarray(b.pattern[0]))
    np.testing.assert_array_equal(np.asarray(g.K[1]), 0.5 * np.asarray(b.pattern[1]))


def test_auto_mode_and_block_default():
    assert default_block(5000) == 71 and default_block(1) == 1
    assert 1 <= FORWARD_MAX_PARAMS


@pytest.mark.slow
def test_checkpointing_bounds_reverse_memory(cont):
    """The compiled reverse pass with sqrt(n) checkpoint blocks (the default, the module's
    program) needs less temporary memory than without checkpointing (block 0), over the
    module's 200 output steps (temp size from XLA's memory_analysis), and gives the same
    gradient to FWD_REV_RTOL."""
    b, par = cont["built"], cont["par"]
    plain = jax.jit(value_and_grad(make_loss(b, par, WEIGHTS, n_steps=b.n_steps, block=0),
                                   "reverse"))
    sizes, grads = {}, {}
    for block, f in ((0, plain), (None, cont["rev"])):   # cont["rev"]: compiled already
        comp = f.lower(cont["u0"], cont["batch"]).compile()
        sizes[block] = comp.memory_analysis().temp_size_in_bytes
        grads[block] = np.asarray(comp(cont["u0"], cont["batch"])[1])
    assert default_block(b.n_steps) < b.n_steps
    assert sizes[None] * 5 < sizes[0], sizes
    assert _close(grads[None], grads[0], FWD_REV_RTOL)
