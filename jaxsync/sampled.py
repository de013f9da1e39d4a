"""The sampled-data loop: the controller as it runs on a real robot (docs/sampled.md).

At each sampling instant t_k = k Ts (one sample, :func:`sample_step`):

1. the encoders are read: y_k = quantize(q(t_k) + noise_k)  (:func:`measure`);
2. the controller (14)-(16), (47) and the Lemma 2 solve run ONCE on y_k (the same stage
   functions as the continuous loop, :func:`jaxsync.closed_loop.estimated_controller`);
3. the actuator limits the command (:func:`actuator`: rate limit, then saturation) and, with a
   one-sample computation delay, the torque applied over [t_k, t_{k+1}) is the one computed at
   t_{k-1};
4. the observer (19) advances over the sample with y_k and the applied torque held, by forward
   Euler (what most implementations run) or RK4 (:func:`observer_sample`);
5. the plant (2) is integrated over the sample under the held torque and the (time-varying)
   disturbance, with ``n_sub`` steps of a linearly implicit Rosenbrock method that treats the
   friction (3) implicitly (:func:`plant_step_ros2`), or of classical RK4 (:func:`plant_step_rk4`).

The controller never sees q_dot (velocity-free, as in the paper). Everything here works on the
component backend's tiles (jaxsync/backend.py); the noise, quantization and actuator models work
on (p, n) arrays, once per sample.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from .backend import COMPONENT
from .closed_loop import ContextView, disturbance_torque, estimated_controller
from .observer import observer_literal

__all__ = ["measure", "actuator", "observer_sample", "plant_force", "plant_step_rk4",
           "plant_step_ros2", "sample_step", "ROS2_GAMMA", "euler_observer_stable"]

#: gamma of the two-stage Rosenbrock method ROS2 (Verwer, Spee, Blom and Hundsdorfer, SIAM J.
#: Sci. Comput. 20 (1999) 1456-1480): L-stable, and second order for ANY approximation of the
#: Jacobian (a W-method), so freezing the friction slope at the step's start keeps the order.
ROS2_GAMMA = 1.0 + 1.0 / math.sqrt(2.0)


def measure(q, smp, j):
    """The position the controller and observer see at sample j: y = q + sigma N(0, 1), then
    rounded to the encoder step (a multiple of it exactly where quantization is on). q (p, n)
    array [rad]; the noise of run ``smp.run`` and sample j is
    normal(fold_in(fold_in(key, run), j)): reproducible, independent across samples and runs."""
    y = q
    if smp.noisy:
        key = jax.random.fold_in(jax.random.fold_in(smp.key, smp.run), j)
        y = y + smp.noise_std * jax.random.normal(key, q.shape, q.dtype)
    if smp.quantized and smp.straight_through:
        # the optimiser's path only (docs/gradients.md): the forward value is the rounded
        # reading (up to the rounding of y + (r - y)), the derivative that of y, because
        # round() has derivative 0 almost everywhere and would hide the gains' effect
        on = smp.enc_step > 0
        step = jnp.where(on, smp.enc_step, 1.0)
        y = jnp.where(on, y + jax.lax.stop_gradient(step * jnp.round(y / step) - y), y)
    elif smp.quantized:
        on = smp.enc_step > 0
        step = jnp.where(on, smp.enc_step, 1.0)
        y = jnp.where(on, step * jnp.round(y / step), y)
    return y


def actuator(tau_cmd, tau_last, smp, Ts):
    """The torque the actuator delivers for a command, (p, n) arrays [N m]: first the rate
    limit |tau - tau_last| <= rate_max Ts, then the saturation |tau| <= tau_max. Returns
    (tau, saturated): saturated () bool, True when the saturation clipped any joint."""
    tau = tau_cmd
    if smp.rate_limited:
        step = smp.rate_max * Ts
        tau = jnp.clip(tau, tau_last - step, tau_last + step)
    if smp.saturated:
        sat = jnp.any(jnp.abs(tau) > smp.tau_max)
        tau = jnp.clip(tau, -smp.tau_max, smp.tau_max)
    else:
        sat = jnp.zeros((), bool)
    return tau, sat


def _observer_rate(ops, v, c, model_T, y, q_hat, v_hat, tau_applied):
    """(19) as printed with the measured y and the applied torque held; the observer's model
    carries the compensated friction f_hat(v_hat) (47), so that without limits or delay its
    d/dt v_hat equals the Lemma 2 solution x of the continuous loop."""
    f_hat = ops.friction(v.model_fr, v_hat, c.model_frictionless)
    tau_obs = tau_applied if f_hat is None else tau_applied - v.fc * f_hat
    return observer_literal(ops, v, model_T, y - q_hat, v_hat, tau_obs)


def observer_sample(ops, v, c, model_T, y, q_hat, v_hat, tau_applied, Ts, method: str):
    """The observer (19) over one sample [t_k, t_k + Ts] with y and the applied torque held:
    forward Euler (one evaluation) or classical RK4 (four, no further Lemma 2 solve: the held
    torque is known). Returns (q_hat, v_hat) at t_k + Ts."""
    rate = lambda qh, vh: _observer_rate(ops, v, c, model_T, y, qh, vh, tau_applied)
    d1q, d1v = rate(q_hat, v_hat)
    Ts, h2, w = ops.scalar(Ts), ops.scalar(0.5 * Ts), ops.scalar(Ts / 6.0)
    if method == "euler":
        return q_hat + Ts * d1q, v_hat + Ts * d1v
    d2q, d2v = rate(q_hat + h2 * d1q, v_hat + h2 * d1v)
    d3q, d3v = rate(q_hat + h2 * d2q, v_hat + h2 * d2v)
    d4q, d4v = rate(q_hat + Ts * d3q, v_hat + Ts * d3v)
    return (q_hat + w * (d1q + 2.0 * d2q + 2.0 * d3q + d4q),
            v_hat + w * (d1v + 2.0 * d2v + 2.0 * d3v + d4v))


def plant_force(ops, v, c, plant_T, q_dot, tau, t):
    """The right-hand side of (2) before M^-1: tau + d(t) - C(q, q_dot) q_dot - g(q) - f(q_dot),
    (p, n) [N m]."""
    F = tau + disturbance_torque(ops, v.dist, ops.scalar(t)) \
        - ops.coriolis(plant_T, q_dot, q_dot) - ops.gravity(plant_T)
    f = ops.friction(v.plant_fr, q_dot, c.plant_frictionless)
    return F if f is None else F - f


def plant_step_rk4(ops, v, c, t, q, q_dot, tau, h):
    """One classical RK4 step of the plant (2) alone under the held torque tau (t, h: scalars
    [s]). Returns (q, q_dot, M_ok) with M_ok the inertia check at the step's start."""
    H, H2, W = ops.scalar(h), ops.scalar(0.5 * h), ops.scalar(h / 6.0)

    def acc(qq, vv, tt):
        T = ops.terms(c.plant, qq)
        return ops.solve(T, plant_force(ops, v, c, T, vv, tau, tt)), T
    a1, T1 = acc(q, q_dot, t)
    v2 = q_dot + H2 * a1
    a2, _ = acc(q + H2 * q_dot, v2, t + 0.5 * h)
    v3 = q_dot + H2 * a2
    a3, _ = acc(q + H2 * v2, v3, t + 0.5 * h)
    v4 = q_dot + H * a3
    a4, _ = acc(q + H * v3, v4, t + h)
    return (q + W * (q_dot + 2.0 * v2 + 2.0 * v3 + v4),
            q_dot + W * (a1 + 2.0 * a2 + 2.0 * a3 + a4), ops.inertia_ok(T1))


def plant_step_ros2(ops, v, c, t, q, q_dot, tau, h):
    """One step of ROS2 (see :data:`ROS2_GAMMA`) for the plant y = (q, q_dot) under the held
    torque, with the approximate Jacobian J = [[0, I], [0, -M_n^-1 D]], D = diag df/dq_dot at
    the step's start (the friction's stiff part; docs/sampled.md):

        (I - gamma h J) k1 = F(t_n, y_n)
        (I - gamma h J) k2 = F(t_n + h, y_n + h k1) - 2 k1
        y_{n+1} = y_n + (3/2) h k1 + (1/2) h k2

    Solving (I - gamma h J) k = r by blocks: (M_n + gamma h D) k_v = M_n r_v, k_q = r_q +
    gamma h k_v (one n x n SPD solve per stage). Without friction D = 0 and the step is still
    second order. Returns (q, q_dot, M_ok)."""
    H, gh = ops.scalar(h), ops.scalar(ROS2_GAMMA * h)
    H15, H05 = ops.scalar(1.5 * h), ops.scalar(0.5 * h)
    T_n = ops.terms(c.plant, q)
    D = ops.friction_slope(v.plant_fr, q_dot, c.plant_frictionless)
    shifted = (lambda b: ops.solve(T_n, b)) if D is None else \
        (lambda b: ops.solve_shifted(T_n, gh * D, b))
    # stage 1: M_n r_v = F (r_v = M_n^-1 F)
    kv1 = shifted(plant_force(ops, v, c, T_n, q_dot, tau, t))
    kq1 = q_dot + gh * kv1
    # stage 2
    q2, v2 = q + H * kq1, q_dot + H * kv1
    T_2 = ops.terms(c.plant, q2)
    a2 = ops.solve(T_2, plant_force(ops, v, c, T_2, v2, tau, t + h))
    kv2 = shifted(ops.matvec(ops.mass(T_n), a2 - 2.0 * kv1))
    kq2 = (v2 - 2.0 * kq1) + gh * kv2
    return (q + H15 * kq1 + H05 * kq2, q_dot + H15 * kv1 + H05 * kv2,
            ops.inertia_ok(T_n))


PLANT_STEPS = {"ros2": plant_step_ros2, "rk4": plant_step_rk4}


def sample_step(c, smp, t, Y, tau_last, j, Ts, n_sub, ops=COMPONENT):
    """One sampling period [t, t + Ts] of the sampled-data loop (module docstring), one team,
    one gain set, on backend ``ops`` (the component kernel by default; the array form for many
    joints, jaxsync/simulate.py). Y: the loop state (``ops.loop_state``: p x n lists of
    (q, q_dot, q_hat, v_hat) for the component kernel, a State for the array form); tau_last
    (p, n) array: the actuator's previous output; j: the global sample index (noise); n_sub:
    plant steps per sample (int or traced int). Returns (Y, tau_out, aux) with aux = dict(tau=
    (p, n) torque applied over the sample, M_ok, sat=() 0/1, y=(p, n) the reading, tau_cmd=
    (p, n) the controller's command before the actuator limits)."""
    v = ContextView(ops, c)
    q, q_dot, q_hat, v_hat = ops.state_in(Y)
    y_arr = measure(ops.loop_positions(Y), smp, j)
    y = ops.from_array(y_arr)
    model_T = ops.terms(c.model, y)
    tau_cmd, _, _ = estimated_controller(ops, v, c, t, y, q_hat, v_hat, model_T)
    tau_cmd_arr = ops.to_array(tau_cmd)
    tau_out, sat = actuator(tau_cmd_arr, tau_last, smp, Ts)
    tau_app = tau_last if smp.delay else tau_out
    tau_t = ops.from_array(tau_app)
    q_hat1, v_hat1 = observer_sample(ops, v, c, model_T, y, q_hat, v_hat, tau_t, Ts,
                                     smp.observer)
    step = PLANT_STEPS[smp.plant]
    h = Ts / (n_sub if isinstance(n_sub, int) else jnp.asarray(n_sub).astype(Ts.dtype))

    # All n_sub plant steps in one loop (one copy of the plant step in the program; the first
    # step split off would be a second copy: compile time, docs/performance.md). Step 0 starts
    # at t + 0 h = t exactly, from the state as it came in.
    def more(i, carry):
        qq, vv, ok = carry
        qq, vv, ok_i = step(ops, v, c, t + i.astype(Ts.dtype) * h, ops.tile(qq), ops.tile(vv),
                            tau_t, h)
        return ops.untile(qq), ops.untile(vv), ok & ok_i

    q1, qd1, M_ok = jax.lax.fori_loop(0, n_sub, more,
                                      (ops.untile(q), ops.untile(q_dot), jnp.array(True)))
    Y1 = ops.state_out(q1, qd1, q_hat1, v_hat1)
    return Y1, tau_out, dict(tau=tau_app, M_ok=M_ok, sat=sat.astype(Ts.dtype), y=y_arr,
                             tau_cmd=tau_cmd_arr)


def euler_observer_stable(Ts, mu1, mu2):
    """Whether forward Euler keeps the linear observer error e1' = e2 - mu1 e1, e2' = -mu2 e1
    stable at step Ts: both eigenvalues of I + Ts A, A = [[-mu1, 1], [-mu2, 0]], strictly
    inside the unit circle (numpy, elementwise over broadcast inputs). The eigenvalues of A
    are the roots of l^2 + mu1 l + mu2; z = 1 + Ts l (docs/sampled.md, "The sampling limit")."""
    import numpy as np
    Ts, mu1, mu2 = np.broadcast_arrays(np.asarray(Ts, float), np.asarray(mu1, float),
                                       np.asarray(mu2, float))
    disc = (mu1 * mu1 - 4.0 * mu2).astype(complex)
    root = np.sqrt(disc)
    l1, l2 = (-mu1 + root) / 2.0, (-mu1 - root) / 2.0
    return (np.abs(1.0 + Ts * l1) < 1.0) & (np.abs(1.0 + Ts * l2) < 1.0)
