"""Model-based velocity observer (19) and the Lemma 2 form of its algebraic loop, written once
for both backends (jaxsync/backend.py).

Observer (19), one robot, with the controller's model (M, C, g):
    d/dt q_hat = v_hat + mu1 q_tilde
    d/dt v_hat = -M(q)^-1 [C(q, v_hat) v_hat + g(q) - tau] + mu2 q_tilde
The torque (14) contains d/dt v_hat of every robot, so (14)+(19) is an algebraic loop; with
x_i := d/dt v_hat_i it is linear, M_c(K) x = y (Lemma 2, docs/equations.md).
"""
from __future__ import annotations

__all__ = ["lemma2_rhs", "observer_position_rate", "observer_literal"]


def lemma2_rhs(ops, v, model_T, q_ddot_d, q_tilde, s, s_dot_hat, v_hat):
    """y_i = q_ddot_d + mu2 q_tilde_i - M_i^-1 [C_i(q_i, v_hat_i) s_dot_hat_i + K_d,i s_dot_hat_i
    + K_p,i s_i]   (Lemma 2), (p, n), with the controller model's terms at the measured q.
    Its solution x of M_c x = y is d/dt v_hat (``ops.coupled_solve``)."""
    b = ops.coriolis(model_T, v_hat, s_dot_hat) + v.K_d * s_dot_hat + v.K_p * s
    return q_ddot_d + v.mu2 * q_tilde - ops.solve(model_T, b)


def observer_position_rate(v, v_hat, q_tilde):
    """The first line of (19): d/dt q_hat = v_hat + mu1 q_tilde, (p, n)."""
    return v_hat + v.mu1 * q_tilde


def observer_literal(ops, v, terms, q_tilde, v_hat, tau):
    """Right-hand side of (19) as printed, given tau: (d/dt q_hat, d/dt v_hat), each (p, n).
    An independent statement of the observer used to check the Lemma 2 solve (tests)."""
    dv_hat = -ops.solve(terms, ops.coriolis(terms, v_hat, v_hat) + ops.gravity(terms) - tau) \
        + v.mu2 * q_tilde
    return observer_position_rate(v, v_hat, q_tilde), dv_hat
