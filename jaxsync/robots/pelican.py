"""Pelican 2-DOF direct-drive arm in a vertical plane, closed form
(docs/equations.md, "Benchmark plant: the Pelican arm").

Kelly, Santibanez & Loria, *Control of Robot Manipulators in Joint Space*, Springer 2005,
ch. 5, Table 5.1. q is measured from the DOWNWARD vertical (docs/sweeps.md, "Things that go wrong",
item 19).
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp

from .._trig import sincos
from ..types import pytree_dataclass
from .base import RobotModel, RobotTerms

__all__ = ["Pelican", "PELICAN_TABLE_5_1"]

#: Book values (Table 5.1): lengths [m], masses [kg], inertias about the CoM [kg m^2], g [m/s^2].
PELICAN_TABLE_5_1 = dict(l1=0.26, l2=0.26, lc1=0.0983, lc2=0.0229, m1=6.5225, m2=2.0458,
                         I1=0.1213, I2=0.01616, g0=9.81)


@pytree_dataclass
class Pelican(RobotModel):
    """Closed-form Pelican model. All fields are scalars (one robot) or (p,) (a stacked team)."""

    l1: Any
    l2: Any
    lc1: Any
    lc2: Any
    m1: Any
    m2: Any
    I1: Any
    I2: Any
    g0: Any

    n = 2

    @classmethod
    def default(cls, dtype=None) -> "Pelican":
        return cls(**{k: jnp.asarray(v, dtype=dtype) for k, v in PELICAN_TABLE_5_1.items()})

    def theta(self):
        """Base parameters theta_1..theta_5 [kg m^2] x3, [N m] x2
        (docs/equations.md#benchmark-plant-the-pelican-arm)."""
        th1 = self.m1 * self.lc1**2 + self.m2 * (self.l1**2 + self.lc2**2) + self.I1 + self.I2
        th2 = self.m2 * self.l1 * self.lc2
        th3 = self.m2 * self.lc2**2 + self.I2
        th4 = (self.m1 * self.lc1 + self.m2 * self.l1) * self.g0
        th5 = self.m2 * self.lc2 * self.g0
        return th1, th2, th3, th4, th5

    def _M(self, c2, th1, th2, th3):
        m11 = th1 + 2.0 * th2 * c2
        m12 = th3 + th2 * c2
        return jnp.stack([jnp.stack([m11, m12]), jnp.stack([m12, jnp.broadcast_to(th3, m12.shape)])])

    def mass_matrix(self, q):
        th1, th2, th3, _, _ = self.theta()
        return self._M(jnp.cos(q[1]), th1, th2, th3)

    def potential_energy(self, q):
        # Heights measured upward with q from the downward vertical: y = -l cos(q).
        _, _, _, th4, th5 = self.theta()
        return -th4 * jnp.cos(q[0]) - th5 * jnp.cos(q[0] + q[1])

    def terms(self, q) -> RobotTerms:
        # sin and cos of q1, q2 from one vectorised range reduction each (_trig.sincos: XLA
        # lowers float64 sin/cos to scalar libm calls and recomputed them in every fusion);
        # sin(q1 + q2) by the addition theorem.
        th1, th2, th3, th4, th5 = self.theta()
        s2, c2 = sincos(q[1])
        s1, c1 = sincos(q[0])
        s12 = s1 * c2 + c1 * s2
        M = self._M(c2, th1, th2, th3)
        h = th2 * s2
        z = jnp.zeros_like(h)
        # C = h [[-x2, -(x1 + x2)], [x1, 0]]  ->  Gamma[k, j, l] with C[k, j] = sum_l Gamma x_l.
        Gamma = jnp.stack([jnp.stack([jnp.stack([z, -h]), jnp.stack([-h, -h])]),
                           jnp.stack([jnp.stack([h, z]), jnp.stack([z, z])])])
        g = jnp.stack([th4 * s1 + th5 * s12, th5 * s12])
        return RobotTerms(M=M, Gamma=Gamma, g=g)

    def terms_lists(self, q):
        """``terms`` in component form (jaxsync/backend.py; q: list of n 0-d arrays), with the
        structural zeros of Gamma as Python 0.0 so the unrolled contractions skip them."""
        th1, th2, th3, th4, th5 = self.theta()
        s2, c2 = sincos(q[1])
        s1, c1 = sincos(q[0])
        s12 = s1 * c2 + c1 * s2
        m11 = th1 + 2.0 * th2 * c2
        m12 = th3 + th2 * c2
        h = th2 * s2
        M = [[m11, m12], [m12, th3]]
        Gamma = [[[0.0, -h], [-h, -h]], [[h, 0.0], [0.0, 0.0]]]
        g = [th4 * s1 + th5 * s12, th5 * s12]
        return M, Gamma, g

    def scaled(self, factor):
        return dataclasses.replace(self, m1=self.m1 * factor, m2=self.m2 * factor,
                                   I1=self.I1 * factor, I2=self.I2 * factor)
