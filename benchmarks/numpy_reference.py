"""An independent NumPy implementation of the two-Pelican observer-based closed loop.

Written from docs/equations.md ("One field evaluation, stage by stage", "Benchmark plant: the
Pelican arm") and docs/conventions.md#desired-trajectories directly, sharing no code with jaxsync,
so it serves both as the differential-test reference (test B5 of docs/reliability.md) and as the
NumPy baseline of the benchmarks. The batched form (leading batch axis B) is vectorised across
trajectories.

State layout per trajectory: (q, q_dot, q_hat, v_hat), each (p, 2).
"""
from __future__ import annotations

import numpy as np



def pelican_theta(l1=0.26, l2=0.26, lc1=0.0983, lc2=0.0229, m1=6.5225, m2=2.0458, I1=0.1213,
                  I2=0.01616, g0=9.81):
    th1 = m1 * lc1**2 + m2 * (l1**2 + lc2**2) + I1 + I2
    th2 = m2 * l1 * lc2
    th3 = m2 * lc2**2 + I2
    th4 = (m1 * lc1 + m2 * l1) * g0
    th5 = m2 * lc2 * g0
    return np.array([th1, th2, th3, th4, th5])


def qd_pelican(t, b=(np.pi / 4, np.pi / 3), c=(np.pi / 9, np.pi / 6), w=(4.0, 3.0), a=(2.0, 1.8)):
    b, c, w, a = map(np.asarray, (b, c, w, a))
    s, co = np.sin(w * t), np.cos(w * t)
    f, f1, f2 = b + c * s, c * w * co, -c * w**2 * s
    ex = np.exp(-a * t**3)
    h, h1, h2 = 1 - ex, 3 * a * t**2 * ex, (6 * a * t - 9 * a**2 * t**4) * ex
    return f * h, f1 * h + f * h1, f2 * h + 2 * f1 * h1 + f * h2


def _terms(th, q):
    """M (..., 2, 2), the Christoffel factor h = th2 sin q2 (...), g (..., 2)."""
    c2, s2 = np.cos(q[..., 1]), np.sin(q[..., 1])
    m11 = th[0] + 2 * th[1] * c2
    m12 = th[2] + th[1] * c2
    M = np.stack([np.stack([m11, m12], -1), np.stack([m12, np.full_like(m12, th[2])], -1)], -2)
    g = np.stack([th[3] * np.sin(q[..., 0]) + th[4] * np.sin(q[..., 0] + q[..., 1]),
                  th[4] * np.sin(q[..., 0] + q[..., 1])], -1)
    return M, th[1] * s2, g


def _C(h, x, y):
    """C(q, x) y with C = h [[-x2, -(x1+x2)], [x1, 0]]."""
    return np.stack([h * (-x[..., 1] * y[..., 0] - (x[..., 0] + x[..., 1]) * y[..., 1]),
                     h * x[..., 0] * y[..., 0]], -1)


def _solve2(M, b):
    det = M[..., 0, 0] * M[..., 1, 1] - M[..., 0, 1] ** 2
    return np.stack([M[..., 1, 1] * b[..., 0] - M[..., 0, 1] * b[..., 1],
                     M[..., 0, 0] * b[..., 1] - M[..., 0, 1] * b[..., 0]], -1) / det[..., None]


def _fric(F, v):
    return F["B_v"] * v + F["B_f1"] * np.tanh(F["w1"] * v) + F["B_f2"] * np.tanh(F["w2"] * v)


def field(t, y, par):
    """d/dt of y = (q, q_dot, q_hat, v_hat) stacked as (..., 4, p, 2). ``par``: dict with th
    (5,), Kp, Kd (p,), mu1, mu2 (scalars or (...,)), K (p, p, 2), fc, F (friction dict)."""
    q, qd, qh, vh = y[..., 0, :, :], y[..., 1, :, :], y[..., 2, :, :], y[..., 3, :, :]
    th, K = par["th"], par["K"]
    mu1 = np.asarray(par["mu1"])[..., None, None]
    mu2 = np.asarray(par["mu2"])[..., None, None]
    Kp, Kd = par["Kp"][:, None], par["Kd"][:, None]
    q_d, q_dot_d, q_ddot_d = qd_pelican(t)
    rows = K.sum(axis=1)                                   # (p, 2)
    cdiff = lambda x: rows * x - np.einsum("ijl,...jl->...il", K, x)
    M, h, g = _terms(th, q)
    hh = h[..., None]
    qt = q - qh
    s = q - q_d + cdiff(q)
    qr_hat = q_dot_d - cdiff(vh)
    sd_hat = vh - qr_hat
    yv = q_ddot_d + mu2 * qt - _solve2(M, _C(h, vh, sd_hat) + Kd * sd_hat + Kp * s)
    p = K.shape[0]
    Mc = np.eye(p)[None] * (1 + rows.T[:, :, None]) - np.transpose(K, (2, 0, 1))  # (2, p, p)
    x = np.einsum("lij,...jl->...il", np.linalg.inv(Mc), yv)
    qrdd = q_ddot_d - cdiff(x)
    tau = (np.einsum("...kj,...j->...k", M, qrdd) + _C(h, vh, qr_hat) + g - Kd * sd_hat - Kp * s)
    F = par["F"]
    tau_f = tau + par["fc"] * _fric(F, vh)
    qdd = _solve2(M, tau_f - _C(h, qd, qd) - g - _fric(F, qd))
    del hh
    return np.stack([qd, qdd, vh + mu1 * qt, x], axis=-3)


def rk4(y0, par, dt, n_steps):
    y = np.array(y0, dtype=float)
    for k in range(n_steps):
        t = k * dt
        k1 = field(t, y, par)
        k2 = field(t + dt / 2, y + dt / 2 * k1, par)
        k3 = field(t + dt / 2, y + dt / 2 * k2, par)
        k4 = field(t + dt, y + dt * k3, par)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y
