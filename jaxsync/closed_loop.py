"""Closed-loop vector fields: plant (1)/(2) with the full-state controller (4)-(6) or the
estimated-state controller (14)-(16), (47) and observer (19), in the step order of THEORY §4.2.

``field(t, state, ctx) -> (d state/dt, aux)``: one team, one gain set. ``ctx`` carries what is
constant over a run: the problem, the gains and the factored coupling matrix.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ._linalg import inertia_ok
from .control import (estimated_references, sync_error, team_coriolis, team_friction,
                      team_solve, team_terms)
from .coupling import coupling_difference, coupling_matrix_inverse
from .observer import lemma2_rhs, observer_acceleration
from .types import Gains, Problem, State

__all__ = ["Context", "make_context", "estimated_state_field", "full_state_field", "FIELDS",
           "disturbance_torque"]


class Context(NamedTuple):
    """Per-run constants: problem (plant, model, q_d, disturbance), gains and (M_c^(l))^-1."""

    problem: Problem
    gains: Gains
    M_c_inv: Any  # (n, p, p)


def make_context(problem: Problem, gains: Gains) -> Context:
    """Factor M_c once per gain set (pitfall 18: constant, non-symmetric)."""
    return Context(problem, gains, coupling_matrix_inverse(gains.K))


def disturbance_torque(dist, t):
    """d_i(t) = d0 + amp sin(omega t + phase), (p, n) [N m]."""
    return dist.d0 + dist.amp * jnp.sin(dist.omega * t + dist.phase)


def _plant_acceleration(plant_terms, plant, y: State, tau_applied, d):
    """(2): q_ddot = M^-1 [tau + d - C(q, q_dot) q_dot - g - f(q_dot)]."""
    rhs = tau_applied + d - team_coriolis(plant_terms, y.q_dot, y.q_dot) - plant_terms.g \
        - team_friction(plant, y.q_dot)
    return team_solve(plant_terms, rhs)


def _inertia_ok(terms):
    """All plant inertia matrices numerically SPD (SINGULAR_INERTIA otherwise)."""
    return jnp.all(jax.vmap(inertia_ok)(terms.M))


def _terms_pair(problem: Problem, q):
    plant_terms = team_terms(problem.plant, q)
    model_terms = plant_terms if problem.exact_model else team_terms(problem.model, q)
    return plant_terms, model_terms


def estimated_state_field(t, y: State, ctx: Context):
    """Estimated-state closed loop (14)-(16), (19), (47). Returns (dy, aux) with
    aux = dict(tau=tau_if (p, n) applied torque, x=d/dt v_hat, M_ok=plant inertia SPD)."""
    problem, gains, M_c_inv = ctx
    K = gains.K
    q_d, q_dot_d, q_ddot_d = problem.trajectory.evaluate(t)
    plant_terms, model_terms = _terms_pair(problem, y.q)
    # 1-3: errors and references (position level from the measured q, pitfall 4).
    q_tilde = y.q - y.q_hat
    s = sync_error(K, y.q, q_d)
    q_dot_r_hat, s_dot_hat = estimated_references(K, q_dot_d, y.v_hat)
    # 4-5: the algebraic loop of (14)+(19) solved as M_c x = y (Lemma 2).
    rhs = lemma2_rhs(gains, model_terms, q_ddot_d, q_tilde, s, s_dot_hat, y.v_hat)
    x = observer_acceleration(M_c_inv, rhs)
    # 6-7: (16) and the torque (14); friction compensation (47) on top.
    q_ddot_r_hat = q_ddot_d - coupling_difference(K, x)
    tau = (jnp.einsum("pkj,pj->pk", model_terms.M, q_ddot_r_hat)
           + team_coriolis(model_terms, y.v_hat, q_dot_r_hat) + model_terms.g
           - gains.K_d[:, None] * s_dot_hat - gains.K_p[:, None] * s)
    tau_f = tau + gains.friction_comp * team_friction(problem.model, y.v_hat)
    # 8: observer, driven by the frictionless tau (pitfall 3): its d/dt v_hat is x.
    dq_hat = y.v_hat + gains.mu1 * q_tilde
    # 9: plant.
    d = disturbance_torque(problem.disturbance, t)
    q_ddot = _plant_acceleration(plant_terms, problem.plant, y, tau_f, d)
    return State(q=y.q_dot, q_dot=q_ddot, q_hat=dq_hat, v_hat=x), dict(tau=tau_f, x=x,
                                                                    M_ok=_inertia_ok(plant_terms))


def full_state_field(t, y: State, ctx: Context):
    """Full-state synchronisation controller (4)-(6) (+ f(q_dot) compensation as in (47)).

    q_ddot_r contains q_ddot of every robot (a hidden algebraic loop, THEORY §3). With the
    controller model (M^, C^, g^) and the plant (M, C, g) the loop is the linear system
        M_i q_ddot_i + M^_i (L q_ddot)_i = M^_i q_ddot_d + r_i,   (L x)_i = sum_j K_ij (x_i - x_j)
    solved jointly (np x np); with an exact model it reduces to M_c q_ddot = y^fs of THEORY §3.
    The observer states are carried as an exact copy of the plant (d/dt q_hat = q_dot,
    d/dt v_hat = q_ddot), so their errors keep their initial values (zero by default).
    """
    problem, gains, _ = ctx
    K = gains.K
    p, n = y.q.shape
    q_d, q_dot_d, q_ddot_d = problem.trajectory.evaluate(t)
    plant_terms, model_terms = _terms_pair(problem, y.q)
    s = sync_error(K, y.q, q_d)
    q_dot_r = q_dot_d - coupling_difference(K, y.q_dot)
    s_dot = y.q_dot - q_dot_r
    d = disturbance_torque(problem.disturbance, t)
    r = (team_coriolis(model_terms, y.q_dot, q_dot_r) + model_terms.g
         - gains.K_d[:, None] * s_dot - gains.K_p[:, None] * s
         + gains.friction_comp * team_friction(problem.model, y.q_dot)
         + d - team_coriolis(plant_terms, y.q_dot, y.q_dot) - plant_terms.g
         - team_friction(problem.plant, y.q_dot))
    # L as (p, p, n): L_ij = delta_ij rowsum_i - K_ij (per joint); A_ij = delta_ij M_i + M^_i L_ij.
    eye_p = jnp.eye(p, dtype=K.dtype)
    L = eye_p[:, :, None] * jnp.sum(K, axis=1)[:, None, :] - K
    A = (eye_p[:, None, :, None] * plant_terms.M[:, :, None, :]
         + model_terms.M[:, :, None, :] * L[:, None, :, :])          # (p, n, p, n)
    b = jnp.einsum("pkj,j->pk", model_terms.M, q_ddot_d) + r
    q_ddot = jnp.linalg.solve(A.reshape(p * n, p * n), b.reshape(p * n)).reshape(p, n)
    tau = (jnp.einsum("pkj,pj->pk", model_terms.M, q_ddot_d - coupling_difference(K, q_ddot))
           + r - d + team_coriolis(plant_terms, y.q_dot, y.q_dot) + plant_terms.g
           + team_friction(problem.plant, y.q_dot))
    return State(q=y.q_dot, q_dot=q_ddot, q_hat=y.q_dot, v_hat=q_ddot), dict(
        tau=tau, x=q_ddot, M_ok=_inertia_ok(plant_terms))


FIELDS = {"observer": estimated_state_field, "full_state": full_state_field}
