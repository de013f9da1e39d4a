"""The closed loop's fastest local time scale: the spectral radius of its Jacobian.

Used before any simulation (to choose the RK4 substeps, h rho <= 0.5) and per sweep element
(to decide which runs need finer-step confirmation), so it sits below both the simulator and
the config builder.
"""
from __future__ import annotations

import jax
import jax.flatten_util

from ._linalg import spectral_radius
from .closed_loop import FIELDS, make_context
from .types import State
from .unrolled import flat_field, make_ucontext

__all__ = ["closed_loop_rate"]


def closed_loop_rate(problem, gains, y: State, t, controller="observer"):
    """Spectral radius rho [1/s] of the Jacobian of the closed-loop vector field at (t, y)
    (Gelfand upper estimate, a few percent high; see _linalg.spectral_radius):
    the fastest local time scale, used to choose RK4 substeps (h rho <= 0.5) and to decide
    which runs need finer-step confirmation (rule v2)."""
    ctx = make_context(problem, gains)
    flat, unravel = jax.flatten_util.ravel_pytree(y)
    if controller == "observer":
        uc = make_ucontext(problem, gains, ctx.M_c_inv)
        p, n = y.q.shape
        J = jax.jacfwd(lambda v: flat_field(t, v, uc, p, n))(flat)
    else:
        field = FIELDS[controller]
        J = jax.jacfwd(lambda v: jax.flatten_util.ravel_pytree(field(t, unravel(v), ctx)[0])[0])(flat)
    return spectral_radius(J)

