"""The one definition of the closed loop (jaxsync.closed_loop) evaluated by its two backends
(jaxsync.backend): the component kernel that simulate and the sweep engine run against the
array form, for random states, gains, p in {2, 3}, mismatched models, friction,
disturbances, the n = 4 serial chain (Cholesky path), both controllers. The backends differ
only in how they contract and sum (einsum vs unrolled sums in a fixed order)."""
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import helpers as H
from jaxsync._linalg import inertia_ok
from jaxsync.backend import COMPONENT, _inertia_ok1, split
from jaxsync.closed_loop import FIELDS, KERNELS, flat_field, make_context
from jaxsync.integrate import rk4_step
from jaxsync.robots import cft_standin, no_friction
from jaxsync.rate import closed_loop_rate
from jaxsync.simulate import lists_to_state, state_to_lists
from jaxsync.trajectory import Sinusoids
from jaxsync.types import Disturbance, Gains, State, Team

#: The two backends evaluate the same expressions with sums in a different order (p > 2 coupling
#: sums, the unrolled Coriolis contraction): agreement to a few hundred ulps of the largest
#: component of each output (float64).
FORM_RTOL = 1e-12

rng = np.random.default_rng(11)


def _rand(shape, scale=1.0):
    return jnp.asarray(rng.normal(size=shape) * scale)


def _case(p, n=2, mismatch=False, friction=False, disturbance=False, family="pelican"):
    if family == "pelican":
        plant = H.pelican_team(scales=(1.0,) * p,
                               friction=H.illustrative_friction(p) if friction else None)
        model = H.pelican_team(scales=tuple(1.0 + 0.15 * i for i in range(p)),
                               friction=H.illustrative_friction(p) if friction else None) if mismatch else None
    else:
        robot = H.stack([cft_standin()] * p)
        plant = Team(robot=robot, friction=H.stack([no_friction(n)] * p))
        model = None
        traj = Sinusoids(offset=_rand((n,)), amp=_rand((n, 2), 0.3), freq=jnp.abs(_rand((n, 2))) + 1.0,
                         phase=_rand((n, 2)))
    dist = (Disturbance(d0=_rand((p, n)), amp=_rand((p, n)), omega=jnp.abs(_rand((p, n))) + 1.0,
                        phase=_rand((p, n))) if disturbance else H.zero_disturbance(p, n))
    prob = H.problem(plant=plant, model=model, disturbance=dist,
                     trajectory=traj if family != "pelican" else None)
    K = jnp.asarray(rng.uniform(0.0, 3.0, size=(p, p, n))) * (1.0 - jnp.eye(p))[:, :, None]
    g = Gains(K_p=jnp.asarray(rng.uniform(1, 20, p)), K_d=jnp.asarray(rng.uniform(0.5, 3, p)),
              mu1=jnp.asarray(37.0), mu2=jnp.asarray(5100.0), K=K,
              friction_comp=jnp.asarray(1.0 if friction else 0.0))
    y = State(q=_rand((p, n)), q_dot=_rand((p, n)), q_hat=_rand((p, n)), v_hat=_rand((p, n)))
    return prob, g, y


CASES = [dict(p=2), dict(p=3, mismatch=True), dict(p=2, friction=True, disturbance=True),
         dict(p=3, mismatch=True, friction=True, disturbance=True),
         dict(p=2, n=4, family="cft")]


def _close(a, b):
    a, b = np.asarray(a), np.asarray(b)
    np.testing.assert_allclose(a, b, rtol=0, atol=FORM_RTOL * max(1.0, float(np.max(np.abs(b)))))


@pytest.mark.parametrize("controller", ["observer", "full_state"])
@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(f"{k}{v}" for k, v in c.items()))
def test_field_and_step_equal_array_form(case, controller):
    prob, g, y = _case(**case)
    ctx = make_context(prob, g)
    uc = make_context(prob, g, COMPONENT)
    field, kernel = FIELDS[controller], KERNELS[controller]
    t = jnp.asarray(0.731)
    h = jnp.asarray(1e-3)

    # Both backends' field and one RK4 step (same tableau and arithmetic) in ONE program: one
    # compile per case instead of four (the test's cost is XLA's compile of the unrolled
    # kernel); the contexts are arguments, not closure constants XLA could fold.
    @jax.jit
    def both(t, y, Y, ctx, uc):
        return (field(t, y, ctx), rk4_step(field, t, y, h, ctx)[0],
                kernel(t, Y, uc), rk4_step(kernel, t, Y, h, uc)[0])

    (dy, aux), y1, (dY, uaux), Y1 = both(t, y, state_to_lists(y), ctx, uc)
    du = lists_to_state(dY)
    for a, b in zip(jax.tree_util.tree_leaves(du), jax.tree_util.tree_leaves(dy)):
        _close(a, b)
    _close(jnp.stack([jnp.stack(r) for r in uaux["tau"]]), aux["tau"])
    assert bool(uaux["M_ok"]) == bool(aux["M_ok"]) is True
    for a, b in zip(jax.tree_util.tree_leaves(lists_to_state(Y1)), jax.tree_util.tree_leaves(y1)):
        _close(a, b)


@pytest.mark.parametrize("controller", ["observer", "full_state"])
def test_flat_field_jacobian_equals_array_jacobian(controller):
    prob, g, y = _case(p=2, friction=True)
    ctx = make_context(prob, g)
    uc = make_context(prob, g, COMPONENT)
    flat, unravel = jax.flatten_util.ravel_pytree(y)
    t = jnp.asarray(0.2)
    Ja = jax.jacfwd(lambda v: jax.flatten_util.ravel_pytree(
        FIELDS[controller](t, unravel(v), ctx)[0])[0])(flat)
    Ju = jax.jacfwd(lambda v: flat_field(controller, t, v, uc, 2, 2))(flat)
    _close(Ju, Ja)
    rho = closed_loop_rate(prob, g, y, t, controller)
    assert np.isfinite(float(rho)) and float(rho) > 0


def test_split_stack_roundtrip_and_inertia_check():
    a = _rand((2, 3, 4))
    np.testing.assert_array_equal(np.asarray(jnp.stack([jnp.stack([jnp.stack(r) for r in m])
                                                         for m in split(a)])), np.asarray(a))
    # SPD, singular and non-finite inertia matrices, n = 2 and n = 4: same verdict as the
    # array form's _linalg.inertia_ok.
    for M in (jnp.eye(2) * 2.0, jnp.array([[1.0, 1.0], [1.0, 1.0]]), jnp.array([[1.0, jnp.nan], [0.0, 1.0]]),
              jnp.eye(4) + 0.1, jnp.diag(jnp.array([1.0, 1.0, 1.0, 1e-20])), -jnp.eye(4)):
        assert bool(_inertia_ok1(COMPONENT.tile(split(M)))) == bool(inertia_ok(M))


import jax.flatten_util  # noqa: E402


def test_static_frictionless_and_structural_zeros_change_nothing():
    """Team.frictionless (set by the builder when every coefficient is 0) and the Pelican's
    list-form terms with structural zeros give the same derivative as the general path."""
    import dataclasses
    from jaxsync.build import build
    from jaxsync.config import load_run_config
    from pathlib import Path
    cfg = load_run_config(Path(__file__).resolve().parents[1] / "configs" / "pelican_pair.yaml")
    b = build(cfg)
    assert b.problem.plant.frictionless is False              # the shipped config has friction
    b0 = build(dataclasses.replace(cfg, robots=dataclasses.replace(cfg.robots, friction={})))
    assert b0.problem.plant.frictionless is True and b0.problem.model.frictionless is True
    prob = b0.problem
    general = dataclasses.replace(prob, plant=dataclasses.replace(prob.plant, frictionless=False),
                                  model=dataclasses.replace(prob.model, frictionless=False))
    _, g, y = _case(p=2)
    t = jnp.asarray(0.4)
    Y = state_to_lists(y)
    kernel = KERNELS["observer"]
    d_fast, _ = jax.jit(kernel)(t, Y, make_context(prob, g, COMPONENT))
    d_gen, _ = jax.jit(kernel)(t, Y, make_context(general, g, COMPONENT))
    for a, bb in zip(jax.tree_util.tree_leaves(d_fast), jax.tree_util.tree_leaves(d_gen)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(bb))
    # the Pelican's terms_lists equals its array terms exactly
    from jaxsync.robots import Pelican
    rob = Pelican.default()
    q = jnp.asarray([0.3, -1.2])
    M, G, gg = rob.terms_lists([q[0], q[1]])
    T = rob.terms(q)
    zero = lambda v: jnp.asarray(0.0) if isinstance(v, float) else v
    np.testing.assert_array_equal(np.asarray(jnp.stack([jnp.stack(r) for r in M])), np.asarray(T.M))
    np.testing.assert_array_equal(np.asarray(jnp.stack([jnp.stack([jnp.stack([zero(v) for v in r]) for r in m]) for m in G])),
                                  np.asarray(T.Gamma))
    np.testing.assert_array_equal(np.asarray(jnp.stack(gg)), np.asarray(T.g))


#: simulate on the array form vs the component kernel over 100 output steps of a realistic run:
#: the per-step round-off differences (FORM_RTOL) accumulate through a contracting closed loop;
#: measured 5e-16 relative over 200 steps, bound with a margin for other CPUs.
SIM_FORM_RTOL = 1e-11


@pytest.mark.slow
@pytest.mark.parametrize("sampled", [False, True], ids=["continuous", "sampled"])
def test_simulate_on_the_array_form_equals_the_component_kernel(monkeypatch, sampled):
    """simulate integrates the array form for robots of more than COMPONENT_MAX_N joints
    (docs/equations.md, "One definition, two backends"): forced onto a 2-joint team, it gives
    the component kernel's trajectory and metrics to round-off, in the continuous and in the
    sampled-data loop (noise, quantization, saturation, ROS2 plant step, friction)."""
    from jaxsync import simulate as S
    from jaxsync.backend import ARRAY
    from jaxsync.build import build
    from jaxsync.config import load_run_config

    over = ["simulation.T=0.2", "verdict.window=0.05", "simulation.record_every=1"]
    if sampled:
        over += ["controller.sample_time=0.001", "simulation.dt=0.002", "simulation.T=0.2",
                 "measurement.noise_std=1e-4", "measurement.encoder_counts=65536",
                 "actuator.tau_max=[[20.0, 5.0], [20.0, 5.0]]"]
    root = Path(__file__).resolve().parents[1]
    b = build(load_run_config(root / "configs" / "pelican_pair.yaml", over))
    out = {}
    for be in (COMPONENT, ARRAY):
        monkeypatch.setattr(S, "kernel_backend", lambda n, be=be: be)

        def run(problem, gains, y0, dt, thr, substeps):   # a fresh function: no shared trace
            return S.simulate(problem, gains, y0, dt, thr, controller=b.controller,
                              n_steps=b.n_steps, substeps=substeps, record=S.Record(1))
        out[be.name] = jax.jit(run)(b.problem, b.gains, b.y0, b.dt, b.thresholds,
                                    jnp.asarray(b.substeps, jnp.int32))
    (mc, tc), (ma, ta) = out["component"], out["array"]
    assert int(mc.status) == int(ma.status)
    for k in ("q", "q_dot", "q_hat", "v_hat", "tau"):
        np.testing.assert_allclose(np.asarray(ta[k]), np.asarray(tc[k]), rtol=0,
                                   atol=SIM_FORM_RTOL * float(np.max(np.abs(np.asarray(tc[k])))))
    for name in ("final_e", "peak_e", "final_e_pair", "final_z", "peak_tau", "ultimate_bound"):
        np.testing.assert_allclose(np.asarray(getattr(ma, name)), np.asarray(getattr(mc, name)),
                                   rtol=SIM_FORM_RTOL, atol=1e-300)
