"""The ONLY place where validated config becomes arrays: RunConfig -> Problem, Gains, State.

Config objects never reach compute (docs/README.md, "Architecture"). Anything the schema
could not check (family parameter names, friction shapes, trajectory completeness) is checked
here and reported as a ``ConfigError`` naming the key path.
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .config import ConfigError, RunConfig
from .coupling import coupling_gains, topology_pattern
from .integrate import choose_substeps
from .backend import ARRAY
from .metrics import Thresholds
from .robots.friction import friction_lipschitz
from .trajectory import Constant, PelicanBenchmark, Sinusoids
from .types import Disturbance, Friction, Gains, Problem, Sampling, State, Team

__all__ = ["Built", "build", "build_robot_team", "build_sampling", "sampled_rate", "initial_state",
           "stiffness_estimate", "FRICTION_KEYS"]

FRICTION_KEYS = ("B_v", "B_f1", "w1", "B_f2", "w2")


class Built(NamedTuple):
    """Everything a run needs, as pytrees plus static settings."""

    problem: Problem
    gains: Gains
    y0: State
    thresholds: Thresholds
    controller: str
    dt: float
    n_steps: int
    substeps: int
    substeps_auto: bool
    record_every: int
    rho: float              # fastest closed-loop rate estimate [1/s]
    rho_fric: float         # friction time scale at the initial configuration [1/s]
    pattern: Any            # (p, p, n) coupling pattern: gains.K = gains.coupling * pattern
    p: int
    n: int
    dtype: Any


#: stacked terms of a team at q (p, n): M (p, n, n), Gamma (p, n, n, n), g (p, n)
team_terms = ARRAY.terms


def _dtype(cfg: RunConfig):
    return jnp.float64 if cfg.simulation.precision == "float64" else jnp.float32


def _stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def _per_robot(value, p, key):
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return [float(arr)] * p
    if arr.shape != (p,):
        raise ConfigError(f"{key}: expected a number or a list of {p} (one per robot), got shape "
                          f"{arr.shape}")
    return [float(a) for a in arr]


def _family(name):
    from .robots import ROBOT_FAMILIES
    return ROBOT_FAMILIES[name]


def _default_friction(name):
    from . import robots
    fn = getattr(robots, "default_friction", None)
    return fn(name) if fn is not None else None


#: gravity of the urdf and serial_chain families when robots.gravity is not given [m/s^2]
DEFAULT_GRAVITY = (0.0, 0.0, -9.81)


def described_robot(rc, dtype):
    """The one robot a ``urdf`` or ``serial_chain`` robots section describes (docs/robots.md),
    and its constructor ``make(dtype=None, mass_scale=1.0)`` for ``_robots``: the only
    per-robot parameter of a described robot is ``mass_scale`` (its masses and inertias times
    the factor; the geometry is the description's)."""
    g = rc.gravity if rc.gravity is not None else DEFAULT_GRAVITY
    if rc.family == "urdf":
        from .robots.urdf import URDFError, from_urdf
        try:
            base = from_urdf(rc.urdf, rc.base_link, rc.tip_link, gravity=g, dtype=dtype)
        except URDFError as exc:
            raise ConfigError(f"robots.urdf: {exc.problem}") from None
    else:
        from .robots.serial_chain import SerialChain
        dh = np.asarray(rc.dh, dtype=float)
        links = rc.links
        base = SerialChain.from_links(
            a=dh[:, 0], alpha=dh[:, 1], d=dh[:, 2], theta_offset=dh[:, 3],
            m=[lk["m"] for lk in links], r_c=[lk["r_c"] for lk in links],
            I_c=[lk["I_c"] for lk in links], I_m=[lk["I_m"] for lk in links], g_vec=g,
            dtype=dtype)

    def make(dtype=None, mass_scale=1.0, **bad):
        if bad:
            raise KeyError(f"{rc.family}: unknown parameter(s) {sorted(bad)}; allowed: "
                           "['mass_scale'] (the other parameters come from the description)")
        if not (math.isfinite(mass_scale) and mass_scale > 0):
            raise KeyError(f"mass_scale must be a finite number > 0, got {mass_scale!r}")
        return base if mass_scale == 1.0 else base.scaled(mass_scale)

    return base, make


def _robots(family, p, params, dtype, key, rc=None):
    make = described_robot(rc, dtype)[1] if family in ("urdf", "serial_chain") else _family(family)
    params = params or {}
    per = {k: _per_robot(v, p, f"{key}.{k}") for k, v in params.items()}
    out = []
    for i in range(p):
        try:
            out.append(make(dtype=dtype, **{k: v[i] for k, v in per.items()}))
        except (KeyError, TypeError) as exc:
            bad = exc.args[0] if exc.args else exc
            raise ConfigError(f"{key}: {bad} (robot family {family!r})") from None
    return out


def _friction(spec, p, n, dtype):
    """Friction (3) from validated values (the schema checked keys, signs and shapes: each is
    a scalar, n values or p x n) or a family's default; missing coefficients are 0."""
    vals = {k: np.broadcast_to(np.asarray((spec or {}).get(k, 0.0), dtype=float), (p, n))
            for k in FRICTION_KEYS}
    return Friction(**{k: jnp.asarray(v, dtype=dtype) for k, v in vals.items()})


def build_robot_team(cfg: RunConfig, dtype=jnp.float64):
    """(plant Team, model Team, exact_model flag, n)."""
    rc, p = cfg.robots, cfg.robots.count
    plant_robots = _robots(rc.family, p, rc.params, dtype, "robots.params", rc)
    n = int(plant_robots[0].n)
    fr_spec = rc.friction if rc.friction is not None else _default_friction(rc.family)
    if rc.family == "urdf":
        # the URDF's <dynamics> (URDFChain.friction_dict); robots.friction keys replace its
        # values key by key (docs/robots.md)
        fr_spec = {**(plant_robots[0].friction_dict() or {}), **(rc.friction or {})} or None
    plant_fr = _friction(fr_spec, p, n, dtype)
    plant = Team(robot=_stack(plant_robots), friction=plant_fr,
                 frictionless=_is_frictionless(plant_fr))
    mc = cfg.model
    exact = mc.mass_scale == 1.0 and mc.friction_scale == 1.0 and mc.params is None
    if exact:
        return plant, plant, True, n
    if mc.params is not None:
        merged = dict(rc.params or {})
        merged.update(mc.params)
        model_robots = _robots(rc.family, p, merged, dtype, "model.params", rc)
    else:
        model_robots = plant_robots
    if mc.mass_scale != 1.0:
        model_robots = [r.scaled(mc.mass_scale) for r in model_robots]
    s = mc.friction_scale
    model_fr = Friction(B_v=plant_fr.B_v * s, B_f1=plant_fr.B_f1 * s, w1=plant_fr.w1,
                        B_f2=plant_fr.B_f2 * s, w2=plant_fr.w2)
    return plant, Team(robot=_stack(model_robots), friction=model_fr,
                       frictionless=_is_frictionless(model_fr)), False, n


def _is_frictionless(fr: Friction) -> bool:
    """Every coefficient of f(v) (3) exactly zero: f = 0 for every v."""
    return all(not np.any(np.asarray(a)) for a in (fr.B_v, fr.B_f1, fr.B_f2))


def _vec(value, n, key, dtype, default=None):
    if value is None:
        if default is None:
            raise ConfigError(f"{key}: required for this trajectory kind")
        value = default
    arr = np.asarray(value, dtype=float)
    try:
        arr = np.broadcast_to(arr, (n,) + arr.shape[1:] if arr.ndim > 1 else (n,))
    except ValueError:
        raise ConfigError(f"{key}: expected {n} values (one per joint), got shape {arr.shape}") from None
    return jnp.asarray(arr, dtype=dtype)


def build_trajectory(cfg: RunConfig, n: int, dtype):
    tc = cfg.trajectory
    if tc.kind == "pelican_benchmark":
        d = PelicanBenchmark.default() if n == 2 else None
        dflt = (lambda f: None if d is None else np.asarray(getattr(d, f)))
        return PelicanBenchmark(b=_vec(tc.b, n, "trajectory.b", dtype, dflt("b")),
                                c=_vec(tc.c, n, "trajectory.c", dtype, dflt("c")),
                                omega=_vec(tc.omega, n, "trajectory.omega", dtype, dflt("omega")),
                                a=_vec(tc.a, n, "trajectory.a", dtype, dflt("a")))
    if tc.kind == "sinusoids":
        if tc.amp is None or tc.freq is None:
            raise ConfigError("trajectory: kind sinusoids needs amp and freq")
        amp = np.atleast_2d(np.asarray(tc.amp, float))
        freq = np.atleast_2d(np.asarray(tc.freq, float))
        phase = np.atleast_2d(np.asarray(tc.phase if tc.phase is not None else 0.0, float))
        try:
            amp, freq, phase = np.broadcast_arrays(amp, freq, phase)
            amp = np.broadcast_to(amp, (n, amp.shape[-1]))
            freq = np.broadcast_to(freq, amp.shape)
            phase = np.broadcast_to(phase, amp.shape)
        except ValueError:
            raise ConfigError(f"trajectory.amp/freq/phase: expected shape ({n}, m), got "
                              f"{np.shape(tc.amp)}, {np.shape(tc.freq)}, {np.shape(tc.phase)}") from None
        return Sinusoids(offset=_vec(tc.offset, n, "trajectory.offset", dtype, 0.0),
                         amp=jnp.asarray(amp, dtype), freq=jnp.asarray(freq, dtype),
                         phase=jnp.asarray(phase, dtype))
    return Constant(q=_vec(tc.offset, n, "trajectory.offset", dtype, 0.0))


def _pn(value, p, n, key, dtype):
    arr = np.asarray(value, dtype=float)
    try:
        return jnp.asarray(np.broadcast_to(arr, (p, n)), dtype=dtype)
    except ValueError:
        raise ConfigError(f"{key}: expected shape ({p}, {n}), got {arr.shape}") from None


def build_gains(cfg: RunConfig, p: int, n: int, dtype):
    """(Gains, coupling pattern (p, p, n)): K = coupling * pattern, the pattern of the
    topology (docs/conventions.md) broadcast over joints."""
    gc, cc = cfg.gains, cfg.coupling
    if cc.topology == "master_slave" and not 0 <= cc.master < p:
        raise ConfigError(f"coupling.master: {cc.master} is not a robot index (0..{p - 1})")
    try:
        pattern = topology_pattern(cc.topology, p, master=cc.master, matrix=cc.matrix)
    except ValueError as exc:
        raise ConfigError(f"coupling: {exc}") from None
    if pattern.ndim == 3 and pattern.shape[2] != n:
        raise ConfigError(f"coupling.matrix: expected shape ({p}, {p}) or ({p}, {p}, {n}), got "
                          f"{pattern.shape}")
    A = pattern[..., None] if pattern.ndim == 2 else pattern
    pattern = jnp.asarray(np.broadcast_to(A, (p, p, n)), dtype)
    K = coupling_gains(pattern, jnp.asarray(gc.coupling, dtype), n)
    return pattern, Gains(K_p=jnp.asarray(_per_robot(gc.K_p, p, "gains.K_p"), dtype),
                 K_d=jnp.asarray(_per_robot(gc.K_d, p, "gains.K_d"), dtype),
                 mu1=jnp.asarray(gc.mu1, dtype), mu2=jnp.asarray(gc.mu2, dtype), K=K,
                 friction_comp=jnp.asarray(1.0 if gc.friction_compensation else 0.0, dtype))


def initial_state(trajectory, e0, e_dot0, observer: str, q_tilde0=None, z0=None) -> State:
    """State from errors relative to q_d(0): q = q_d(0) + e0, q_dot = q_dot_d(0) + e_dot0.
    observer: 'measured' (q_hat = q, v_hat = 0: the realistic start), 'exact' (v_hat = q_dot),
    'explicit' (q_hat = q - q_tilde0, v_hat = q_dot - z0)."""
    q_d, q_dot_d, _ = trajectory.evaluate(jnp.zeros((), e0.dtype))
    q = q_d + e0
    q_dot = q_dot_d + e_dot0
    if observer == "measured":
        return State(q=q, q_dot=q_dot, q_hat=q, v_hat=jnp.zeros_like(q))
    if observer == "exact":
        return State(q=q, q_dot=q_dot, q_hat=q, v_hat=q_dot)
    return State(q=q, q_dot=q_dot, q_hat=q - q_tilde0, v_hat=q_dot - z0)


def friction_rate(problem: Problem, q) -> float:
    """The friction time scale [1/s] at configuration q (p, n): the largest spectral radius of
    M_i(q_i)^-1 diag(L_f,i), L_f = B_v + |B_f1| w1 + |B_f2| w2 the friction's Lipschitz constant
    per joint (the q_dot-Jacobian of the plant at zero speed, where tanh is steepest; a
    sampled closed-loop Jacobian can miss it). 0 for a frictionless plant."""
    L_f = np.asarray(friction_lipschitz(problem.plant.friction))            # (p, n)
    if not np.any(L_f > 0):
        return 0.0
    M = np.asarray(team_terms(problem.plant, q).M)
    return float(max(np.max(np.abs(np.linalg.eigvals(np.linalg.solve(M[i], np.diag(L_f[i])))))
                     for i in range(M.shape[0])))


def stiffness_estimate(problem: Problem, gains: Gains, y0: State, T: float, controller: str,
                       samples: int = 8) -> float:
    """Fastest closed-loop rate rho [1/s]: the max spectral radius of the closed-loop Jacobian
    at the initial state and at ``samples`` points on the desired trajectory (observer exact),
    and the friction stiffness rho(M^-1 diag(L_f)) with L_f = B_v + |B_f1| w1 + |B_f2| w2
    (tanh friction is steepest at zero speed, which a sampled Jacobian can miss)."""
    from .rate import closed_loop_rate

    rate = jax.jit(closed_loop_rate, static_argnames=("controller",))
    rhos = [float(rate(problem, gains, y0, jnp.zeros((), y0.q.dtype), controller=controller))]
    for t in np.linspace(0.0, T, samples):
        tt = jnp.asarray(t, y0.q.dtype)
        q_d, q_dot_d, _ = problem.trajectory.evaluate(tt)
        q = jnp.broadcast_to(q_d, y0.q.shape)
        qd = jnp.broadcast_to(q_dot_d, y0.q.shape)
        y = State(q=q, q_dot=qd, q_hat=q, v_hat=qd)
        rhos.append(float(rate(problem, gains, y, tt, controller=controller)))
    qs = [y0.q] + [jnp.broadcast_to(problem.trajectory.evaluate(jnp.asarray(t, y0.q.dtype))[0],
                                    y0.q.shape) for t in np.linspace(0.0, T, samples)]
    rhos += [friction_rate(problem, q) for q in qs]
    # A non-finite rate anywhere (a Jacobian that overflows at huge gains) means the time
    # scale is unknown: say so (inf), never report the finite rest as if it were the answer
    # (that made a run at mu2 = 1e308 claim step_ok with h rho = 0.46).
    return max(rhos) if all(math.isfinite(r) for r in rhos) else math.inf


def build(cfg: RunConfig, run_index: int = 0, *, estimate_rate: bool = True) -> Built:
    """Config -> pytrees. run_index: the run's index for its measurement noise (0 for a single
    run; ``jaxsync rerun`` passes the sweep's flat index, docs/sampled.md).

    estimate_rate=False skips :func:`stiffness_estimate` where it would decide
    ``substeps: auto`` of the continuous loop, for a caller that chooses the substeps itself
    (the sweep engine takes them from the rates of its gain points, docs/performance.md): rho
    is then NaN and substeps the friction time scale's count alone, a lower bound. The
    estimate is a Jacobian program and ~25 small calls: measured, 0.4 s of a warm sweep's start
    and 3 s of a cold one (docs/performance.md)."""
    dtype = _dtype(cfg)
    plant, model, exact, n = build_robot_team(cfg, dtype)
    p = cfg.robots.count
    traj = build_trajectory(cfg, n, dtype)
    dc = cfg.disturbance
    dist = Disturbance(d0=_pn(dc.d0, p, n, "disturbance.d0", dtype),
                       amp=_pn(dc.amp, p, n, "disturbance.amp", dtype),
                       omega=_pn(dc.omega, p, n, "disturbance.omega", dtype),
                       phase=_pn(dc.phase, p, n, "disturbance.phase", dtype))
    sampling = build_sampling(cfg, plant, p, n, dtype, run_index)
    problem = Problem(plant=plant, model=model, trajectory=traj, disturbance=dist,
                      sampling=sampling, exact_model=exact)
    pattern, gains = build_gains(cfg, p, n, dtype)
    ic = cfg.initial
    y0 = initial_state(traj, _pn(ic.e0, p, n, "initial.e0", dtype),
                       _pn(ic.e_dot0, p, n, "initial.e_dot0", dtype), ic.observer,
                       _pn(ic.q_tilde0, p, n, "initial.q_tilde0", dtype),
                       _pn(ic.z0, p, n, "initial.z0", dtype))
    sc = cfg.simulation
    n_steps = int(round(sc.T / sc.dt))
    record_every = min(sc.record_every, n_steps)
    record_every = math.gcd(n_steps, record_every)  # n_steps must be a multiple (documented)
    rho_fric = friction_rate(problem, y0.q)
    auto = sc.substeps == "auto"
    if sampling is None and auto and not estimate_rate:
        rho = math.nan
        substeps = choose_substeps(sc.dt, rho_fric)
    elif sampling is None:
        rho = stiffness_estimate(problem, gains, y0, sc.T, cfg.controller.type)
        substeps = choose_substeps(sc.dt, rho) if auto else int(sc.substeps)
    else:
        # plant steps per sampling period: the rate the plant step must resolve (the
        # friction's for explicit RK4, none for ROS2), expressed per output step dt
        rho = float(sampled_rate(sampling, rho_fric))
        substeps = choose_substeps(sc.dt, rho) if auto else int(sc.substeps)
        if auto and sampling.plant == "ros2" and not plant.frictionless:
            # ROS2 with friction: 2 steps per sample (measured on a 256-gain sweep of
            # configs/pelican_pair.yaml at 1 ms: 1.35x the frictionless cost, median error
            # of the final tracking error 5e-5 rad; benchmarks/sampled_friction.py)
            substeps = max(substeps, ROS2_FRICTION_SUBSTEPS)
    thr = Thresholds.from_config(cfg.verdict, cap=sc.blowup_cap)
    return Built(problem=problem, gains=gains, y0=y0, thresholds=thr,
                 controller=cfg.controller.type, dt=sc.dt, n_steps=n_steps, substeps=substeps,
                 substeps_auto=auto, record_every=record_every, rho=rho,
                 rho_fric=rho_fric, pattern=pattern, p=p, n=n, dtype=dtype)


#: plant steps per sampling period that ``substeps: auto`` gives ROS2 on a plant with friction.
ROS2_FRICTION_SUBSTEPS = 2


def build_sampling(cfg: RunConfig, plant: Team, p: int, n: int, dtype, run_index: int = 0):
    """The sampled-data loop's pytree (jaxsync.types.Sampling), or None for the continuous
    loop. Static switches are set from the data, so what is off costs nothing."""
    cc = cfg.controller
    if cc.sample_time is None:
        return None
    mc, ac = cfg.measurement, cfg.actuator
    k = int(round(cfg.simulation.dt / cc.sample_time))
    noise = _pn(mc.noise_std, p, n, "measurement.noise_std", dtype)
    counts = np.broadcast_to(np.asarray(mc.encoder_counts, float), (p, n))
    enc = np.where(counts > 0, 2.0 * np.pi / np.where(counts > 0, counts, 1.0), 0.0)
    inf = np.full((p, n), np.inf)
    tau_max = inf if ac.tau_max is None else np.broadcast_to(np.asarray(ac.tau_max, float), (p, n))
    rate_max = inf if ac.rate_max is None else np.broadcast_to(np.asarray(ac.rate_max, float), (p, n))
    plant_step = cfg.simulation.plant_integrator
    if plant_step == "auto":
        plant_step = "rk4" if plant.frictionless else "ros2"
    return Sampling(k=k, noise_std=noise, enc_step=jnp.asarray(enc, dtype),
                    tau_max=jnp.asarray(tau_max, dtype), rate_max=jnp.asarray(rate_max, dtype),
                    key=jax.random.key_data(jax.random.PRNGKey(mc.seed)),
                    run=jnp.asarray(run_index, jnp.int32),
                    observer=cc.observer_discretization, delay=cc.delay, plant=plant_step,
                    noisy=bool(np.any(np.asarray(noise) > 0)), quantized=bool(np.any(enc > 0)),
                    saturated=ac.tau_max is not None, rate_limited=ac.rate_max is not None)


def sampled_rate(sampling, rho_fric):
    """The rate [1/s] that decides the plant steps per output step in the sampled-data loop,
    so that (dt / substeps) * rate = (Ts / substeps) * (the plant's stiff rate): the friction
    time scale for explicit RK4, 0 for ROS2 (it treats the friction implicitly; the plant's
    remaining rates, gravity and Coriolis, are far below 1/Ts). Traced-friendly."""
    k = sampling.k
    return (rho_fric / k) if sampling.plant == "rk4" else 0.0 * rho_fric
