"""References and torques of the two controllers (THEORY §3, §4).

Everything here acts on one team: stacked arrays (p, n), per-robot terms from
``robots.base.RobotTerms`` stacked on the leading axis p. Position-level quantities use the
MEASURED q (pitfall 4); velocity-level ones use the estimates v_hat in the observer-based law.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ._linalg import spd_solve
from .coupling import coupling_difference
from .robots.base import RobotTerms
from .robots.friction import friction_torque

__all__ = ["team_terms", "team_coriolis", "team_friction", "team_solve", "sync_error",
           "estimated_references"]


def team_terms(team, q) -> RobotTerms:
    """Stacked RobotTerms (M (p,n,n), Gamma (p,n,n,n), g (p,n)) of the team at q (p, n)."""
    return jax.vmap(lambda robot, qi: robot.terms(qi))(team.robot, q)


def team_coriolis(terms: RobotTerms, x, y):
    """C_i(q_i, x_i) y_i for every robot: (p, n)."""
    return jnp.einsum("pkjl,pl,pj->pk", terms.Gamma, x, y)


def team_friction(team, v):
    """f_i(v_i) (3) for every robot, (p, n)."""
    return jax.vmap(friction_torque)(team.friction, v)


def sync_error(K, q, q_d):
    """s_i = e_ii + sum_j K_ij e_ij = q_i - q_d + sum_j K_ij (q_i - q_j)   (5), (9)   (p, n)."""
    return q - q_d + coupling_difference(K, q)


def estimated_references(K, q_dot_d, v_hat):
    """(15), (16): q_dot_r_hat_i = q_dot_d - sum_j K_ij (v_hat_i - v_hat_j) and
    s_dot_hat_i = v_hat_i - q_dot_r_hat_i; both (p, n)."""
    q_dot_r_hat = q_dot_d - coupling_difference(K, v_hat)
    return q_dot_r_hat, v_hat - q_dot_r_hat


def team_solve(terms: RobotTerms, b):
    """M_i(q_i)^-1 b_i for every robot, (p, n)."""
    return jax.vmap(spd_solve)(terms.M, b)
