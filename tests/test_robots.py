"""Robot models: properties P1-P2 (docs/equations.md, "Robot model (1)-(3)"), the chain against the
Pelican closed form (docs/equations.md, "Benchmark plant"), energy conservation of the
gravity-compensated plant, scaling and the registry."""
import functools

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from jaxsync.robots import (ROBOT_FAMILIES, Pelican, RobotModel, SerialChain,  # noqa: E402
                            cft_standin, cft_standin_friction, coriolis_matrix, pelican_chain)

N_POINTS = 50            # random configurations per property test
# Round-off level of float64 identities that hold exactly in exact arithmetic (relative to the
# size of the terms involved; a few hundred ulps leaves room for the jacfwd/einsum paths).
IDENTITY_RTOL = 1e-12
# Central differences with h = 1e-6: truncation ~h^2 |U'''| ~ 1e-11, round-off ~eps |U| / h ~ 1e-9.
FD_STEP = 1e-6
FD_RTOL = 1e-7
# The chain and the closed form compute the same numbers by different routes.
CLOSED_FORM_TOL = 1e-12
# RK4: global error O(dt^4), so the energy drift shrinks ~16x per halving of dt; the band
# allows for the pre-asymptotic regime at dt = 0.01 s without accepting order 3 (8x) or 5 (32x).
RK4_RATIO_MIN, RK4_RATIO_MAX = 10.0, 22.0

FAMILIES = ["pelican", "pelican_chain", "cft_standin"]


@functools.lru_cache(maxsize=None)
def _robot(name):
    return ROBOT_FAMILIES[name](dtype=jnp.float64)


def _samples(n, seed, scale=np.pi):
    rng = np.random.default_rng(seed)
    return jnp.asarray(rng.uniform(-scale, scale, size=(N_POINTS, n)))


@functools.lru_cache(maxsize=None)
def _property_fns(name):
    """jit(vmap) of everything the property tests need, compiled once per model."""
    robot = _robot(name)

    def one(q, qd, x, y):
        t = robot.terms(q)
        C_qd = coriolis_matrix(t, qd)
        Mdot = jax.jvp(robot.mass_matrix, (q,), (qd,))[1]
        return dict(M=t.M, g=t.g, C_qd=C_qd, Mdot=Mdot,
                    Cx_y=coriolis_matrix(t, x) @ y, Cy_x=coriolis_matrix(t, y) @ x,
                    grad_U=jax.grad(robot.potential_energy)(q))

    return jax.jit(jax.vmap(one))


def _evaluate(name):
    n = _robot(name).n
    q, qd, x, y = (_samples(n, s) for s in (1, 2, 3, 4))
    return (q, qd, x, y), _property_fns(name)(q, qd, x, y)


@pytest.mark.parametrize("name", FAMILIES)
def test_mass_matrix_symmetric_positive_definite(name):
    # P1: M = M^T > 0 at random q.
    _, out = _evaluate(name)
    M = np.asarray(out["M"])
    np.testing.assert_allclose(M, np.swapaxes(M, 1, 2), rtol=0, atol=IDENTITY_RTOL * np.abs(M).max())
    assert np.linalg.eigvalsh(M).min() > 0.0


@pytest.mark.parametrize("name", FAMILIES)
def test_mdot_minus_2c_skew_and_mdot_equals_c_plus_ct(name):
    # P2: with the Christoffel C, Mdot = C + C^T, hence x^T (Mdot - 2C) x = 0 (Mdot by jax.jvp).
    (_, _, x, _), out = _evaluate(name)
    Mdot, C = np.asarray(out["Mdot"]), np.asarray(out["C_qd"])
    scale = np.abs(Mdot).max()
    np.testing.assert_allclose(Mdot, C + np.swapaxes(C, 1, 2), rtol=0, atol=IDENTITY_RTOL * scale)
    quad = np.einsum("bi,bij,bj->b", x, Mdot - 2.0 * C, x)
    assert np.abs(quad).max() <= IDENTITY_RTOL * scale * np.max(np.sum(np.asarray(x)**2, 1))


@pytest.mark.parametrize("name", FAMILIES)
def test_coriolis_symmetric_in_its_arguments(name):
    # P2: C(q, x) y = C(q, y) x (Gamma symmetric in its last two indices).
    _, out = _evaluate(name)
    a, b = np.asarray(out["Cx_y"]), np.asarray(out["Cy_x"])
    np.testing.assert_allclose(a, b, rtol=0, atol=IDENTITY_RTOL * np.abs(a).max())


@pytest.mark.parametrize("name", FAMILIES)
def test_gravity_is_gradient_of_potential(name):
    # g = grad U: terms().g against jax.grad and against central finite differences of U.
    robot = _robot(name)
    (q, _, _, _), out = _evaluate(name)
    g = np.asarray(out["g"])
    scale = max(np.abs(g).max(), 1.0)
    np.testing.assert_allclose(g, np.asarray(out["grad_U"]), rtol=0, atol=IDENTITY_RTOL * scale)
    U = jax.jit(jax.vmap(robot.potential_energy))
    eye = np.eye(robot.n)
    fd = np.stack([(U(q + FD_STEP * e) - U(q - FD_STEP * e)) / (2 * FD_STEP) for e in eye], 1)
    np.testing.assert_allclose(g, fd, rtol=0, atol=FD_RTOL * scale)


def test_pelican_closed_form_terms_equal_default_christoffel_construction():
    # Pelican.terms (hand-written Gamma, g) equals the base class's jacfwd(M) / grad(U) route.
    robot = _robot("pelican")
    q = _samples(2, 5)
    closed = jax.jit(jax.vmap(robot.terms))(q)
    generic = jax.jit(jax.vmap(lambda qq: RobotModel.terms(robot, qq)))(q)
    for field in ("M", "Gamma", "g"):
        a, b = np.asarray(getattr(closed, field)), np.asarray(getattr(generic, field))
        np.testing.assert_allclose(a, b, rtol=0, atol=IDENTITY_RTOL * max(np.abs(a).max(), 1.0))


def test_pelican_chain_equals_closed_form():
    # The DH chain with Table 5.1 data reproduces the Pelican's M, C(q, x), g
    # (docs/equations.md#benchmark-plant-the-pelican-arm).
    chain, closed = pelican_chain(dtype=jnp.float64), Pelican.default(dtype=jnp.float64)
    q, x = _samples(2, 6), _samples(2, 7)

    def mcg(robot, q, x):
        t = robot.terms(q)
        return t.M, coriolis_matrix(t, x), t.g

    both = jax.jit(lambda q, x: (jax.vmap(functools.partial(mcg, chain))(q, x),
                                 jax.vmap(functools.partial(mcg, closed))(q, x)))
    for a, b in zip(*both(q, x)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=CLOSED_FORM_TOL,
                                   atol=CLOSED_FORM_TOL)


def _rk4_energy_drift(robot, q0, qd0, T, dt):
    """|E(T) - E(0)|, E = 1/2 qd^T M qd, for M qdd + C qd = 0 (tau = g: gravity compensated)."""
    steps = int(round(T / dt))

    def f(s):
        q, qd = s
        t = robot.terms(q)
        return qd, jnp.linalg.solve(t.M, -coriolis_matrix(t, qd) @ qd)

    def step(s, _):
        add = lambda s, k, h: jax.tree_util.tree_map(lambda a, b: a + h * b, s, k)  # noqa: E731
        k1 = f(s)
        k2 = f(add(s, k1, dt / 2))
        k3 = f(add(s, k2, dt / 2))
        k4 = f(add(s, k3, dt))
        ks = jax.tree_util.tree_map(lambda a, b, c, d: (a + 2 * b + 2 * c + d) / 6, k1, k2, k3, k4)
        return add(s, ks, dt), None

    def energy(s):
        return 0.5 * s[1] @ robot.mass_matrix(s[0]) @ s[1]

    s0 = (q0, qd0)
    sT, _ = jax.lax.scan(step, s0, None, length=steps)
    return jnp.abs(energy(sT) - energy(s0)), energy(s0)


@pytest.mark.parametrize("name", ["pelican", "cft_standin"])
def test_gravity_compensated_energy_conserved_at_rk4_order(name):
    # With tau = g and no friction, E = 1/2 qd^T M qd is conserved (uses Mdot - 2C skew); RK4's
    # energy drift at T must shrink by ~16 per halving of dt.
    robot = _robot(name)
    n = robot.n
    q0 = jnp.asarray([0.4, -0.7, 1.1, 0.3][:n])
    qd0 = jnp.asarray([2.0, -3.0, 4.0, 2.5][:n])
    T, dt0 = 2.0, 0.01
    run = jax.jit(_rk4_energy_drift, static_argnums=(3, 4))
    drifts = []
    for k in range(3):
        drift, E0 = run(robot, q0, qd0, T, dt0 / 2**k)
        drifts.append(float(drift))
    assert drifts[-1] < 1e-6 * float(E0)
    for coarse, fine in zip(drifts, drifts[1:]):
        assert RK4_RATIO_MIN < coarse / fine < RK4_RATIO_MAX, drifts


@pytest.mark.parametrize("name", FAMILIES)
def test_scaled_scales_mass_matrix_and_gravity(name):
    # scaled(k) multiplies all inertial parameters: M -> k M and g -> k g, geometry unchanged.
    robot, factor = _robot(name), 1.7
    other = robot.scaled(factor)
    q = _samples(robot.n, 8)[:5]
    # jit with the robot as an argument: one compile serves both parameter sets.
    mg = jax.jit(jax.vmap(lambda r, qq: (r.mass_matrix(qq), r.gravity(qq)), in_axes=(None, 0)))
    for a, b in zip(mg(other, q), mg(robot, q)):
        a, b = np.asarray(a), factor * np.asarray(b)
        np.testing.assert_allclose(a, b, rtol=0, atol=IDENTITY_RTOL * max(np.abs(b).max(), 1.0))


def test_stacked_chain_vmaps_like_a_python_loop():
    # A team stacks robots' leaves on axis p; vmap over the stack equals evaluating each robot.
    robots = [cft_standin(dtype=jnp.float64), cft_standin(dtype=jnp.float64, m3=4.0, a2=0.35)]
    team = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *robots)
    assert isinstance(team, SerialChain) and team.n == 4
    q = _samples(4, 9)[:2]
    terms = jax.jit(lambda r, qq: r.terms(qq))
    batched = jax.jit(jax.vmap(lambda r, qq: r.terms(qq)))(team, q)
    for i, r in enumerate(robots):
        t = terms(r, q[i])
        for field in ("M", "Gamma", "g"):
            np.testing.assert_allclose(np.asarray(getattr(batched, field))[i],
                                       np.asarray(getattr(t, field)), rtol=1e-14, atol=1e-14)


def test_registry_overrides_and_unknown_keys():
    # Each family accepts named scalar overrides and rejects unknown ones with a KeyError.
    assert set(ROBOT_FAMILIES) >= {"pelican", "pelican_chain", "cft_standin"}
    assert float(ROBOT_FAMILIES["pelican"](m1=7.0).m1) == 7.0
    assert float(ROBOT_FAMILIES["pelican_chain"](m2=3.0).m[1]) == 3.0
    assert float(ROBOT_FAMILIES["cft_standin"](m4=2.0).m[3]) == 2.0
    ref = Pelican.default(dtype=jnp.float64)
    got = ROBOT_FAMILIES["pelican"](dtype=jnp.float64)
    assert all(float(getattr(ref, k)) == float(getattr(got, k)) for k in ("l1", "m2", "I2", "g0"))
    for name in FAMILIES:
        with pytest.raises(KeyError, match="bogus"):
            ROBOT_FAMILIES[name](bogus=1.0)


def test_family_table_matches_the_models():
    """codes.FAMILY_DOF (what the config validates shapes with, without building a robot)
    names exactly the registered families, each with its model's number of joints."""
    from jaxsync.codes import FAMILY_DOF
    assert set(FAMILY_DOF) == set(ROBOT_FAMILIES)
    for name, dof in FAMILY_DOF.items():
        robot = ROBOT_FAMILIES[name](dtype=jnp.float64)
        assert robot.n == dof, name
        assert robot.terms(jnp.zeros(dof)).M.shape == (dof, dof), name


def test_cft_standin_friction_shapes():
    # The illustrative friction has one entry per joint and the Stribeck sign convention.
    fr = cft_standin_friction(dtype=jnp.float64)
    assert set(fr) == {"B_v", "B_f1", "w1", "B_f2", "w2"}
    assert all(v.shape == (4,) for v in fr.values())
    assert bool(jnp.all(fr["B_f2"] < 0)) and bool(jnp.all(fr["w1"] > fr["w2"]))
