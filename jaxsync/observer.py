"""Model-based velocity observer (19) and the Lemma 2 solve of its algebraic loop.

Observer (19), one robot, with the controller's model (M, C, g):
    d/dt q_hat = v_hat + mu1 q_tilde
    d/dt v_hat = -M(q)^-1 [C(q, v_hat) v_hat + g(q) - tau] + mu2 q_tilde
The torque (14) contains d/dt v_hat of every robot, so (14)+(19) is an algebraic loop; with
x_i := d/dt v_hat_i it is linear, M_c(K) x = y (Lemma 2, THEORY §4.2).
"""
from __future__ import annotations

from .control import team_coriolis, team_solve
from .coupling import solve_coupled

__all__ = ["lemma2_rhs", "observer_acceleration", "observer_literal"]


def lemma2_rhs(gains, terms, q_ddot_d, q_tilde, s, s_dot_hat, v_hat):
    """y_i = q_ddot_d + mu2 q_tilde_i - M_i^-1 [C_i(q_i, v_hat_i) s_dot_hat_i + K_d,i s_dot_hat_i
    + K_p,i s_i]   (Lemma 2), (p, n). ``terms``: the controller model's terms at the measured q."""
    K_p = gains.K_p[:, None]
    K_d = gains.K_d[:, None]
    b = team_coriolis(terms, v_hat, s_dot_hat) + K_d * s_dot_hat + K_p * s
    return q_ddot_d + gains.mu2 * q_tilde - team_solve(terms, b)


def observer_acceleration(M_c_inv, y):
    """x = d/dt v_hat, the solution of M_c x = y (p, n); M_c_inv (n, p, p) factored once."""
    return solve_coupled(M_c_inv, y)


def observer_literal(gains, terms, q_tilde, v_hat, tau):
    """Right-hand side of (19) as printed (with the OCR fixes of THEORY §4.1), given tau:
    (d/dt q_hat, d/dt v_hat), each (p, n). Used to check Lemma 2 (tests)."""
    dq_hat = v_hat + gains.mu1 * q_tilde
    dv_hat = -team_solve(terms, team_coriolis(terms, v_hat, v_hat) + terms.g - tau) \
        + gains.mu2 * q_tilde
    return dq_hat, dv_hat
