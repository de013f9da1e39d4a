"""The pytrees that flow through compute: gains, state, friction, disturbance, team, problem.

All are frozen dataclasses registered with ``jax.tree_util.register_dataclass``: array fields are
pytree leaves (traced, vmappable, differentiable), fields marked ``static`` are compile-time
metadata. Shapes use ``p`` robots with ``n`` joints each.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import jax

__all__ = ["Gains", "State", "Friction", "Disturbance", "Team", "Problem", "Sampling",
           "pytree_dataclass", "static_field"]


def static_field(**kw):
    """A dataclass field that is compile-time metadata (not a pytree leaf)."""
    return field(metadata={"static": True}, **kw)


def pytree_dataclass(cls):
    """Frozen dataclass registered as a pytree; fields with ``metadata['static']`` are meta."""
    cls = dataclass(frozen=True)(cls)
    meta = [f.name for f in dataclasses.fields(cls) if f.metadata.get("static", False)]
    data = [f.name for f in dataclasses.fields(cls) if not f.metadata.get("static", False)]
    return jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)


@pytree_dataclass
class Gains:
    """Controller and observer gains of one team (Assumption 2: K_p = k_p I, K_d = k_d I).

    K_p, K_d: (p,) per-robot scalar gains [N m/rad], [N m s/rad].
    mu1: () observer gain [1/s]; mu2: () observer gain [1/s^2] (common to all robots).
    K: (p, p, n) coupling gains K_ij (diagonal entries per joint, dimensionless, K[i, i] = 0);
       row i is the robot that receives the coupling, as in (6) and (15)-(16).
    friction_comp: () 1.0 to add f(v_hat) as in (47), 0.0 for (14) alone.
    """

    K_p: Any
    K_d: Any
    mu1: Any
    mu2: Any
    K: Any
    friction_comp: Any


@pytree_dataclass
class State:
    """Closed-loop state of one team, each (p, n): joint positions q [rad], velocities q_dot
    [rad/s], observer position estimate q_hat [rad] and velocity estimate v_hat [rad/s]."""

    q: Any
    q_dot: Any
    q_hat: Any
    v_hat: Any


@pytree_dataclass
class Friction:
    """Friction model (3) per joint, arrays of shape (..., n):
    f(v) = B_v v + B_f1 tanh(w1 v) + B_f2 tanh(w2 v)   [N m]."""

    B_v: Any
    B_f1: Any
    w1: Any
    B_f2: Any
    w2: Any


@pytree_dataclass
class Disturbance:
    """Per-robot external torque d_i(t) = d0 + amp * sin(omega t + phase), each (p, n) [N m]."""

    d0: Any
    amp: Any
    omega: Any
    phase: Any


@pytree_dataclass
class Team:
    """p robots of one model family with per-robot parameters stacked on a leading axis p.

    robot: a RobotModel pytree whose array leaves have leading dimension p.
    friction: Friction with leaves (p, n).
    """

    robot: Any
    friction: Friction
    #: static: the builder's promise that every friction coefficient is exactly zero (friction
    #: off), so compiled kernels can leave f(v) out instead of evaluating tanh of zero terms.
    #: Set from the data by jaxsync.build; never set it by hand on a team with friction.
    frictionless: bool = static_field(default=False)


@pytree_dataclass
class Sampling:
    """The sampled-data loop (docs/sampled.md): controller and observer at the sampling
    instants t_k = k Ts, the torque held between them (zero-order hold), the plant integrated
    in between. Traced leaves (a sweep may vary them):

    k: () int32, samples per output step dt (Ts = dt / k) [1]
    noise_std: (p, n) standard deviation of the additive Gaussian position noise [rad]
    enc_step: (p, n) encoder step 2 pi / counts-per-revolution [rad]; 0: no quantization
    tau_max: (p, n) torque saturation |tau_ik| <= tau_max_ik [N m] (inf: none)
    rate_max: (p, n) torque rate limit |tau_k - tau_{k-1}| <= rate_max Ts [N m/s] (inf: none)
    key: (2,) uint32 PRNG key of the noise seed (jax.random.PRNGKey(measurement.seed))
    run: () int32, the run's index: its noise is drawn from fold_in(key, run) (0 for jaxsync
      run, the flat run index in a sweep, so ``jaxsync rerun`` reproduces it)

    Static fields choose the code paths (what is off is left out of the compiled program):
    observer ("euler" | "rk4") the observer discretisation over one sample; delay (one sample of
    computation delay); plant ("ros2" | "rk4") the plant step between samples; noisy,
    quantized, saturated, rate_limited: whether those models act at all."""

    k: Any
    noise_std: Any
    enc_step: Any
    tau_max: Any
    rate_max: Any
    key: Any
    run: Any = 0
    observer: str = static_field(default="euler")
    delay: bool = static_field(default=False)
    plant: str = static_field(default="ros2")
    noisy: bool = static_field(default=False)
    quantized: bool = static_field(default=False)
    saturated: bool = static_field(default=False)
    rate_limited: bool = static_field(default=False)
    #: the gradient optimiser's switch (jaxsync/optimize, docs/gradients.md): quantization by a
    #: straight-through surrogate (forward value the rounded reading, gradient that of the
    #: unrounded one). False everywhere else: run and sweep never set it.
    straight_through: bool = static_field(default=False)


@pytree_dataclass
class Problem:
    """Everything but the gains and the initial state: the plant, the controller's model of it
    (equal to the plant for an exact model, different for mismatch studies), the desired
    trajectory q_d(t) and the disturbance torques."""

    plant: Team
    model: Team
    trajectory: Any
    disturbance: Disturbance
    #: static: the controller's model IS the plant (exact model), so the q-dependent terms are
    #: evaluated once per stage instead of twice.
    #: the sampled-data loop, or None for the continuous loop of the paper (docs/sampled.md).
    sampling: Any = None
    exact_model: bool = static_field(default=False)
