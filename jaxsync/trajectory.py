"""Desired trajectories q_d(t) with analytic q_dot_d and q_ddot_d, and their velocity bound V_M (22).

Each trajectory is a pytree for ONE team (shared by all robots); ``evaluate(t)`` returns
(q_d, q_dot_d, q_ddot_d), each (n,), in rad, rad/s, rad/s^2.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .types import pytree_dataclass, static_field

__all__ = ["PelicanBenchmark", "Sinusoids", "Constant", "velocity_bound"]


@pytree_dataclass
class PelicanBenchmark:
    """q_d,k(t) = (b_k + c_k sin(omega_k t)) (1 - exp(-a_k t^3))  (the a_k are
    unverified recollections, docs/conventions.md, "Desired trajectories"). All fields (n,)."""

    b: Any
    c: Any
    omega: Any
    a: Any

    @classmethod
    def default(cls, a=(2.0, 1.8), dtype=None):
        return cls(b=jnp.asarray([np.pi / 4, np.pi / 3], dtype=dtype),
                   c=jnp.asarray([np.pi / 9, np.pi / 6], dtype=dtype),
                   omega=jnp.asarray([4.0, 3.0], dtype=dtype),
                   a=jnp.asarray(a, dtype=dtype))

    def evaluate(self, t):
        # f = b + c sin(w t), h = 1 - exp(-a t^3); q_d = f h and its derivatives by product rule.
        st, ct = jnp.sin(self.omega * t), jnp.cos(self.omega * t)
        f = self.b + self.c * st
        f1 = self.c * self.omega * ct
        f2 = -self.c * self.omega**2 * st
        ex = jnp.exp(-self.a * t**3)
        h = 1.0 - ex
        h1 = 3.0 * self.a * t**2 * ex
        h2 = (6.0 * self.a * t - 9.0 * self.a**2 * t**4) * ex
        return f * h, f1 * h + f * h1, f2 * h + 2.0 * f1 * h1 + f * h2


@pytree_dataclass
class Sinusoids:
    """q_d,k(t) = offset_k + sum_m amp_km sin(freq_km t + phase_km); offset (n,), others (n, m)
    with freq in rad/s."""

    offset: Any
    amp: Any
    freq: Any
    phase: Any

    def evaluate(self, t):
        arg = self.freq * t + self.phase
        s, c = jnp.sin(arg), jnp.cos(arg)
        q = self.offset + jnp.sum(self.amp * s, axis=-1)
        qd = jnp.sum(self.amp * self.freq * c, axis=-1)
        qdd = -jnp.sum(self.amp * self.freq**2 * s, axis=-1)
        return q, qd, qdd


@pytree_dataclass
class Constant:
    """A constant set-point q_d (n,): q_dot_d = q_ddot_d = 0, V_M = 0."""

    q: Any

    def evaluate(self, t):
        z = jnp.zeros_like(self.q)
        return self.q + 0.0 * t, z, z


def velocity_bound(traj, t_max: float, samples: int = 20001) -> float:
    """V_M = sup_t ||q_dot_d(t)|| over [0, t_max] (22): dense sampling refined by a bounded
    scalar maximisation around the best sample. Returns a Python float [rad/s].

    For a Sinusoids trajectory the periodic supremum is bounded by sum |amp * freq| per joint;
    sampling is used for all kinds so the value is the attained supremum, not a loose bound.
    The value is cached on disk beside the model constants (docs/bounds.md, "Model
    constants"), keyed by a content hash of the trajectory, t_max and samples: the sampling and
    refinement cost about a second of every sweep.
    """
    if isinstance(traj, Constant):
        return 0.0
    from .bounds.constants import disk_cached
    leaves, treedef = jax.tree_util.tree_flatten(traj)
    parts = ("velocity_bound", type(traj).__name__, str(treedef),
             *(np.asarray(x).tobytes() for x in leaves), float(t_max).hex(), str(int(samples)))
    return disk_cached(parts, lambda: _velocity_bound(traj, t_max, samples), float.hex,
                       float.fromhex, prefix="V_M-")


def _velocity_bound(traj, t_max: float, samples: int) -> float:
    from scipy.optimize import minimize_scalar
    speed = jax.jit(jax.vmap(lambda t: jnp.linalg.norm(traj.evaluate(t)[1])))
    ts = np.linspace(0.0, t_max, samples)
    v = np.asarray(speed(jnp.asarray(ts)))
    k = int(np.argmax(v))
    lo, hi = ts[max(k - 1, 0)], ts[min(k + 1, samples - 1)]
    if hi <= lo:
        return float(v[k])
    res = minimize_scalar(lambda t: -float(speed(jnp.asarray([t]))[0]), bounds=(lo, hi),
                          method="bounded", options={"xatol": 1e-10})
    return float(max(v[k], -res.fun))
