"""Abstract robot model: M(q), Christoffel symbols, g(q), potential energy.

A model is a frozen pytree dataclass describing ONE robot (array leaves are scalars or small
arrays); a team stacks p of them on a leading axis and the closed loop ``vmap``s over it.

The central method is :meth:`RobotModel.terms`, which evaluates everything that depends on q
once (trigonometric functions are the expensive part on CPU) and returns a :class:`RobotTerms`.
The Coriolis matrix is stored through its Christoffel symbols so that

    C(q, x)[k, j] = sum_l Gamma[k, j, l] x_l,      Gamma[k, j, l] = Gamma[k, l, j],

which gives the properties P2 of docs/equations.md, "Robot model (1)-(3)": Mdot = C + C^T (so
Mdot - 2C is skew) and C(q, x) y = C(q, y) x.
"""
from __future__ import annotations

import abc
from typing import Any

import jax
import jax.numpy as jnp

from ..types import pytree_dataclass

__all__ = ["RobotModel", "RobotTerms", "coriolis_matrix", "christoffel_from_mass"]


@pytree_dataclass
class RobotTerms:
    """q-dependent terms of (1) for one robot.

    M: (n, n) inertia matrix [kg m^2]; Gamma: (n, n, n) Christoffel symbols of the first kind
    arranged as C[k, j] = sum_l Gamma[k, j, l] x_l [kg m^2]; g: (n,) gravity torque [N m].
    """

    M: Any
    Gamma: Any
    g: Any


def coriolis_matrix(terms: RobotTerms, x):
    """C(q, x) (n, n) from the Christoffel symbols; x (n,) [rad/s]."""
    return jnp.einsum("kjl,l->kj", terms.Gamma, x)


def christoffel_from_mass(mass_matrix_fn, q):
    """Christoffel symbols of the first kind from ``jacfwd`` of M (P2, docs/equations.md,
    "Robot model (1)-(3)").

    dM[k, j, l] = d m_kj / d q_l.  Gamma_{ljk} = 1/2 (dm_kj/dq_l + dm_kl/dq_j - dm_lj/dq_k)
    arranged as Gamma[k, j, l] so that C[k, j] = sum_l Gamma[k, j, l] x_l.
    """
    dM = jax.jacfwd(mass_matrix_fn)(q)  # (n, n, n): dM[a, b, c] = d m_ab / d q_c
    return 0.5 * (dM + jnp.swapaxes(dM, 1, 2) - jnp.transpose(dM, (2, 1, 0)))


class RobotModel(abc.ABC):
    """Interface of a rigid-body model with revolute, fully actuated joints (1).

    Subclasses are ``pytree_dataclass``es; ``n`` (number of joints) is a class attribute or a
    static field. Methods act on ONE robot: q, x of shape (n,).
    """

    n: int

    @abc.abstractmethod
    def mass_matrix(self, q):
        """M(q), (n, n), symmetric positive definite [kg m^2]."""

    @abc.abstractmethod
    def potential_energy(self, q):
        """U(q) [J]; g(q) = grad U."""

    def terms(self, q) -> RobotTerms:
        """All q-dependent terms at once. Default: Christoffel symbols from jacfwd(M) and
        g = grad U; closed-form models override this for speed."""
        return RobotTerms(M=self.mass_matrix(q),
                          Gamma=christoffel_from_mass(self.mass_matrix, q),
                          g=jax.grad(self.potential_energy)(q))

    # Convenience accessors (tests, bounds). The closed loop uses ``terms`` directly.
    def coriolis(self, q, x):
        """Christoffel-factorised Coriolis/centrifugal matrix C(q, x), (n, n)."""
        return coriolis_matrix(self.terms(q), x)

    def gravity(self, q):
        """g(q), (n,) [N m]."""
        return self.terms(q).g

    def scaled(self, factor: float) -> "RobotModel":
        """Copy with all inertial parameters (masses, inertias) multiplied by ``factor``: the
        'model uncertainty' knob of mismatch studies. Geometry is left unchanged."""
        raise NotImplementedError(f"{type(self).__name__} does not support scaling")
