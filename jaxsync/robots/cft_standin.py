"""A 4-DOF stand-in for the paper's Philips CFT transposer. ALL VALUES HERE ARE ASSUMPTIONS.

The paper's experiments use two Cartesian "transposer" robots by Philips CFT with four actuated
joints {q1, q2, q4, q5} driven by DC brushless servomotors. Their dynamic model -- M(q), C, g and
friction, with numbers -- is NOT public: neither the paper nor any accessible source gives it
(docs/equations.md, "Sources and missing data"; docs/sweeps.md, "Things that go wrong",
item 20). Nothing in this module comes from the paper or from Philips CFT. It is a plausible
4-joint plant chosen by jaxsync so that studies can run on a 4-DOF robot with gravity,
configuration-dependent inertia and friction of the paper's form (3). Results obtained with it
must not be presented as reproducing the CFT experiment.

It is a revolute arm, not a Cartesian gantry (the SerialChain class models revolute joints only;
a gantry's M would be almost constant, which is the less demanding case for the controller).
Stand-in joints 1..4 play the roles of the paper's actuated q1, q2, q4, q5 in that order only
nominally.

Geometry (standard DH, base frame z up; see :mod:`jaxsync.robots.serial_chain`):

- joint 1, waist about the vertical axis: a column of height d1 = 0.30 m (DH alpha = pi/2).
  Its axis is parallel to gravity, so g_1(q) = 0 identically: one joint without gravity load.
- joints 2, 3, 4: shoulder, elbow and wrist pitch about parallel horizontal axes, links
  a2 = 0.30 m, a3 = 0.25 m, a4 = 0.20 m (a 0.2-0.4 m class of pick-and-place arm, reach 0.75 m).
  Gravity acts on all three (|g| up to about 25, 8 and 1.5 N m).

Inertial data:

- masses m = (8.0, 3.5, 2.5, 1.5) kg: aluminium links of a few kg, decreasing outward as in any
  arm that carries its distal drives; the column is the heaviest.
- each link is modelled as a uniform solid cylinder along its own axis, radius 0.10 m for the
  column and 0.05 m for the others, so the CoM is mid-link and the inertia about the CoM is
  I_axial = m r^2 / 2, I_transverse = m (3 r^2 + L^2) / 12 (positive definite and physically
  consistent by construction).
- reflected rotor inertia I_m = (0.15, 0.15, 0.08, 0.05) kg m^2 added to diag(M): the order of
  J_rotor N^2 for brushless servomotors with rotors of (1.5, 1.5, 0.8, 0.5) x 1e-4 kg m^2 behind
  a 32:1 reduction. This is what keeps M well conditioned: with these values
  lambda(M(q)) lies in about [0.057, 1.57] kg m^2 (condition number <= 27, close to the
  Pelican's 25; sampled over 5e4 random q), whereas with I_m = 0 the light wrist makes
  lambda_m about 0.005 kg m^2 and the condition number about 290.

M(q) is positive definite for every q (every link has m > 0 and I_c > 0; see serial_chain).
"""
from __future__ import annotations

import math

import jax.numpy as jnp

from .serial_chain import SerialChain

__all__ = ["cft_standin", "cft_standin_friction", "CFT_STANDIN_PARAMS", "CFT_STANDIN_FRICTION"]

#: Scalar parameters of the stand-in (ASSUMPTIONS by jaxsync, see the module docstring):
#: lengths [m], masses [kg], cylinder radii [m], reflected rotor inertias [kg m^2], g0 [m/s^2].
CFT_STANDIN_PARAMS = dict(d1=0.30, a2=0.30, a3=0.25, a4=0.20,
                          m1=8.0, m2=3.5, m3=2.5, m4=1.5,
                          r1=0.10, r_link=0.05,
                          I_m1=0.15, I_m2=0.15, I_m3=0.08, I_m4=0.05,
                          g0=9.81)

#: Illustrative friction (3) per joint, ASSUMED by jaxsync (the CFT friction is not public):
#: viscous B_v [N m s/rad] and Coulomb level B_f1 [N m] of geared servo drives, a Stribeck dip
#: B_f2 = -20 % of B_f1 (B_f2 < 0 with w1 >> w2, docs/equations.md#robot-model-1-3), slopes
#: w1, w2 [s/rad].
#: w1 = 20 s/rad smooths the Coulomb step over about 0.05 rad/s while keeping the friction
#: Lipschitz constant (about 42 N m s/rad on joint 1) far from the RK4 step bound at dt = 1 ms.
CFT_STANDIN_FRICTION = dict(B_v=(1.0, 1.0, 0.6, 0.3),
                            B_f1=(2.0, 2.0, 1.2, 0.5),
                            w1=(20.0, 20.0, 20.0, 20.0),
                            B_f2=(-0.4, -0.4, -0.24, -0.1),
                            w2=(2.0, 2.0, 2.0, 2.0))


def _cylinder_inertia(m, L, r, axis):
    """Inertia about the CoM of a uniform solid cylinder of length L along ``axis``."""
    I_ax = 0.5 * m * r**2
    I_tr = m * (3.0 * r**2 + L**2) / 12.0
    diag = [I_tr, I_tr, I_tr]
    diag[axis] = I_ax
    return jnp.diag(jnp.stack(diag))


def cft_standin(dtype=None, **overrides) -> SerialChain:
    """The 4-DOF CFT stand-in (assumed values, see the module docstring) as a SerialChain.

    overrides: any key of :data:`CFT_STANDIN_PARAMS` (scalars); unknown keys raise KeyError.
    """
    bad = sorted(set(overrides) - set(CFT_STANDIN_PARAMS))
    if bad:
        raise KeyError(f"cft_standin: unknown parameter(s) {bad}; "
                       f"allowed: {sorted(CFT_STANDIN_PARAMS)}")
    p = {k: jnp.asarray(v, dtype=dtype) for k, v in {**CFT_STANDIN_PARAMS, **overrides}.items()}
    z = jnp.zeros_like(p["d1"])
    half_pi = jnp.full_like(z, 0.5 * math.pi)
    vec = lambda *xs: jnp.stack(xs)  # noqa: E731
    # Link 1's frame (after Rot_x(pi/2)) has y_1 along the base z: the column's CoM is d1/2 below
    # the frame origin and its axis is y_1. Links 2-4 lie along their frames' x axes.
    return SerialChain(
        a=vec(z, p["a2"], p["a3"], p["a4"]),
        alpha=vec(half_pi, z, z, z),
        d=vec(p["d1"], z, z, z),
        theta_offset=vec(z, z, z, z),
        m=vec(p["m1"], p["m2"], p["m3"], p["m4"]),
        r_c=vec(vec(z, -0.5 * p["d1"], z), vec(-0.5 * p["a2"], z, z),
                vec(-0.5 * p["a3"], z, z), vec(-0.5 * p["a4"], z, z)),
        I_c=vec(_cylinder_inertia(p["m1"], p["d1"], p["r1"], 1),
                _cylinder_inertia(p["m2"], p["a2"], p["r_link"], 0),
                _cylinder_inertia(p["m3"], p["a3"], p["r_link"], 0),
                _cylinder_inertia(p["m4"], p["a4"], p["r_link"], 0)),
        g_vec=vec(z, z, -p["g0"]),
        n=4,
        I_m=vec(p["I_m1"], p["I_m2"], p["I_m3"], p["I_m4"]))


def cft_standin_friction(dtype=None) -> dict:
    """:data:`CFT_STANDIN_FRICTION` as arrays of shape (4,) (illustrative assumption);
    ``jaxsync.types.Friction(**cft_standin_friction())`` gives the pytree."""
    return {k: jnp.asarray(v, dtype=dtype) for k, v in CFT_STANDIN_FRICTION.items()}
