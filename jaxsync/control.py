"""References and torques of the controllers, written once for both backends (jaxsync/backend.py).

Everything acts on one team: (p, n) values of the backend ``ops``, per-robot terms from
``ops.terms``; ``v`` is the run's context as backend values (closed_loop.ContextView: K_p, K_d per
robot as (p, 1), coupling gains, mu1, mu2). Position-level quantities use the MEASURED q;
velocity-level ones use the estimates v_hat in the observer-based law (docs/equations.md).
"""
from __future__ import annotations

__all__ = ["sync_error", "estimated_references", "estimated_torque"]


def sync_error(ops, v, q, q_d):
    """s_i = e_ii + sum_j K_ij e_ij = q_i - q_d + sum_j K_ij (q_i - q_j)   (5), (9)   (p, n)."""
    return q - q_d + ops.cdiff(v, q)


def estimated_references(ops, v, q_dot_d, v_hat):
    """(15), (16): q_dot_r_hat_i = q_dot_d - sum_j K_ij (v_hat_i - v_hat_j) and
    s_dot_hat_i = v_hat_i - q_dot_r_hat_i; both (p, n)."""
    q_dot_r_hat = q_dot_d - ops.cdiff(v, v_hat)
    return q_dot_r_hat, v_hat - q_dot_r_hat


def estimated_torque(ops, v, model_T, q_ddot_d, x, v_hat, q_dot_r_hat, s_dot_hat, s):
    """The torque (14) from the observer acceleration x = d/dt v_hat:
    q_ddot_r_hat = q_ddot_d - sum_j K_ij (x_i - x_j)   (16), and
    tau_i = M_i q_ddot_r_hat_i + C_i(q_i, v_hat_i) q_dot_r_hat_i + g_i - K_d s_dot_hat_i - K_p s_i,
    with the controller model's terms at the measured q; (p, n) [N m]."""
    q_ddot_r_hat = q_ddot_d - ops.cdiff(v, x)
    return (ops.matvec(ops.mass(model_T), q_ddot_r_hat)
            + ops.coriolis(model_T, v_hat, q_dot_r_hat)
            + ops.gravity(model_T) - v.K_d * s_dot_hat - v.K_p * s)

