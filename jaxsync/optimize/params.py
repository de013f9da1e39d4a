"""Free gains of an optimisation and their smooth, always-admissible parametrisation.

An optimiser works on an unconstrained vector u (k,); the physical gains x (k,) come from
:meth:`Parametrisation.to_x`, which maps EVERY finite u (even u = +-1e300 after a wild step)
into the box [lo, hi] of each parameter, lo > 0, so the gains of Assumption 2 stay positive:

- finite box:  x = exp(log lo + (log hi - log lo) sigmoid(u))   (log-uniform in u's middle);
- hi = inf:    x = lo + softplus(u)                              (linear for large u).

Both maps are smooth and strictly increasing; :meth:`Parametrisation.to_u` is their inverse
(``to_x(to_u(x)) == x`` to about 1e-15 relative inside the box). The result is clipped to
[lo, hi] once more, so that exp(log hi) rounding one ulp above hi cannot leave the box; the
clip is inactive (its gradient 1) everywhere except where sigmoid has saturated, where the
gradient is 0 anyway.

Which gain a parameter is (the gains of (14)-(16), (19); jaxsync.types.Gains):
  K_p, K_d   the per-robot scalar gains; ``robot`` i sets robot i, None all robots alike;
  mu1, mu2   the observer gains of (19);
  coupling   the coupling gains K = c * pattern (the topology's pattern, jaxsync.build);
             ``robot`` i scales row i of the pattern (what robot i receives, (6), (15)-(16)),
             None scales the whole pattern.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ..types import Gains

__all__ = ["FreeParam", "Parametrisation", "start_values", "gains_from_x", "PARAM_NAMES"]

#: the gains that can be free parameters
PARAM_NAMES = ("K_p", "K_d", "mu1", "mu2", "coupling")
_PER_ROBOT = ("K_p", "K_d", "coupling")


@dataclass(frozen=True)
class FreeParam:
    """One free gain (hashable, static). lo > 0 is a floor that keeps the gain admissible;
    hi > lo may be math.inf. robot: 0-based robot index for K_p, K_d, coupling (None: one
    value for every robot); must be None for mu1, mu2."""

    name: str
    robot: int | None
    lo: float
    hi: float

    def __post_init__(self):
        if self.name not in PARAM_NAMES:
            raise ValueError(f"{self.name}: unknown free parameter (one of {PARAM_NAMES})")
        if self.robot is not None and self.name not in _PER_ROBOT:
            raise ValueError(f"{self.name}: is one value for the team (robot must be None)")
        if self.robot is not None and (not isinstance(self.robot, int) or self.robot < 0):
            raise ValueError(f"{self.label}: robot must be a 0-based index >= 0")
        if not (math.isfinite(self.lo) and self.lo > 0):
            raise ValueError(f"{self.label}: lo must be finite and > 0, got {self.lo!r}")
        if not (self.hi > self.lo) or math.isnan(self.hi):
            raise ValueError(f"{self.label}: hi must be > lo = {self.lo!r}, got {self.hi!r}")

    @property
    def label(self) -> str:
        """"K_p", "K_p[2]" (1-based robot), "mu1", "coupling[1]"."""
        return self.name if self.robot is None else f"{self.name}[{self.robot + 1}]"

    @property
    def bounded(self) -> bool:
        return math.isfinite(self.hi)


def _softplus_inv(y):
    """numpy: log(exp(y) - 1) for y > 0, written so it neither overflows (large y) nor loses
    the digits of small y."""
    return y + np.log(-np.expm1(-y))


@dataclass(frozen=True)
class Parametrisation:
    """The free gains, in order (a tuple of :class:`FreeParam`; hashable, static)."""

    params: tuple

    def __post_init__(self):
        object.__setattr__(self, "params", tuple(self.params))
        labels = [p.label for p in self.params]
        if len(set(labels)) != len(labels):
            raise ValueError(f"free parameters given twice: {labels}")

    def __len__(self):
        return len(self.params)

    @property
    def labels(self) -> tuple:
        return tuple(p.label for p in self.params)

    def to_u(self, x):
        """Physical x (k,) inside the boxes -> unconstrained u (k,), numpy float64 (jnp in,
        jnp out). A concrete x outside a box raises ValueError naming the parameter."""
        if not isinstance(x, jax.core.Tracer):
            xs = np.asarray(x, np.float64).reshape(-1)
            if xs.shape != (len(self.params),):
                raise ValueError(f"expected {len(self.params)} values, got shape {xs.shape}")
            for p, v in zip(self.params, xs):
                if not (p.lo <= v <= p.hi and math.isfinite(v)):
                    raise ValueError(f"{p.label}: {v!r} is outside [{p.lo!r}, {p.hi!r}]")
            out = np.empty_like(xs)
            for i, (p, v) in enumerate(zip(self.params, xs)):
                if p.bounded:
                    L = math.log(p.hi) - math.log(p.lo)
                    s = (math.log(v) - math.log(p.lo)) / L
                    s = min(max(s, 0.0), 1.0)
                    # logit; the ends map to +-inf -> the largest finite u that gives them
                    out[i] = (math.log(s) - math.log1p(-s)) if 0.0 < s < 1.0 else \
                        (-745.0 if s == 0.0 else 745.0)
                else:
                    y = v - p.lo
                    out[i] = _softplus_inv(y) if y > 0 else -745.0
            return jnp.asarray(out) if isinstance(x, jax.Array) else out
        # traced: the same formulas in jnp
        outs = []
        for i, p in enumerate(self.params):
            v = x[i]
            if p.bounded:
                L = math.log(p.hi) - math.log(p.lo)
                s = (jnp.log(v) - math.log(p.lo)) / L
                outs.append(jnp.log(s) - jnp.log1p(-s))
            else:
                y = v - p.lo
                outs.append(y + jnp.log(-jnp.expm1(-y)))
        return jnp.stack(outs)

    def to_x(self, u):
        """Unconstrained u (k,) -> physical x (k,) jnp, differentiable, in [lo, hi] and finite
        for ANY finite u (module docstring)."""
        u = jnp.asarray(u)
        outs = []
        for i, p in enumerate(self.params):
            ui = u[i]
            if p.bounded:
                L = math.log(p.hi) - math.log(p.lo)
                xi = jnp.exp(math.log(p.lo) + L * jax.nn.sigmoid(ui))
            else:
                # softplus(u) <= max(u, 0) + log 2: finite for every finite u
                xi = p.lo + jax.nn.softplus(ui)
            outs.append(jnp.clip(xi, p.lo, p.hi))
        return jnp.stack(outs)


def _common(values, label):
    v = np.asarray(values, float)
    if not np.all(v == v.flat[0]):
        raise ValueError(f"{label}: the base gains differ between robots ({v.tolist()}); "
                         "give one free parameter per robot instead")
    return float(v.flat[0])


def _row_scale(K_row, pattern_row, label):
    """The coupling scale c of one row: K_row = c * pattern_row (numpy)."""
    K_row, P = np.asarray(K_row, float), np.asarray(pattern_row, float)
    nz = P != 0
    if not np.any(nz):
        raise ValueError(f"{label}: this robot receives no coupling (its pattern row is zero)")
    c = K_row[nz] / P[nz]
    return _common(c, label)


def start_values(par: Parametrisation, base_gains: Gains, pattern) -> np.ndarray:
    """x (k,) of the base config's gains (float64 numpy): the starting point of an optimiser
    (to_u of it). A parameter with robot None needs every robot's base value equal."""
    out = []
    for p in par.params:
        if p.name in ("K_p", "K_d"):
            vals = np.asarray(getattr(base_gains, p.name), float)
            out.append(float(vals[p.robot]) if p.robot is not None else _common(vals, p.label))
        elif p.name in ("mu1", "mu2"):
            out.append(float(np.asarray(getattr(base_gains, p.name))))
        else:
            K, P = np.asarray(base_gains.K, float), np.asarray(pattern, float)
            rows = [p.robot] if p.robot is not None else \
                [i for i in range(P.shape[0]) if np.any(P[i] != 0)]
            out.append(_common([_row_scale(K[i], P[i], p.label) for i in rows], p.label))
    return np.asarray(out, np.float64)


def gains_from_x(par: Parametrisation, base_gains: Gains, pattern, x) -> Gains:
    """The base gains with the free ones set from x (k,) (traced, differentiable).
    pattern: (p, p, n) coupling pattern, K = c * pattern (row i for robot i)."""
    K_p, K_d, mu1, mu2, K = (base_gains.K_p, base_gains.K_d, base_gains.mu1, base_gains.mu2,
                             base_gains.K)
    pattern = jnp.asarray(pattern, K.dtype)
    for i, p in enumerate(par.params):
        v = x[i]
        if p.name in ("K_p", "K_d"):
            cur = K_p if p.name == "K_p" else K_d
            new = jnp.full_like(cur, v) if p.robot is None else cur.at[p.robot].set(v)
            K_p, K_d = (new, K_d) if p.name == "K_p" else (K_p, new)
        elif p.name == "mu1":
            mu1 = v.astype(mu1.dtype)
        elif p.name == "mu2":
            mu2 = v.astype(mu2.dtype)
        else:
            K = v * pattern if p.robot is None else K.at[p.robot].set(v * pattern[p.robot])
    return Gains(K_p=K_p, K_d=K_d, mu1=mu1, mu2=mu2, K=K, friction_comp=base_gains.friction_comp)
