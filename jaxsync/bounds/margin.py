"""The Theorem 3 margin of one gain set: pure jax.numpy, jit/vmap/grad-able, with a fixed
eta0 or the best eta0 (closed-form candidates plus a fixed-iteration golden section; no
scipy). Conditions (23)-(25) of the paper; see docs/bounds.md.
"""
from __future__ import annotations

import math
from typing import Mapping

import jax
import jax.numpy as jnp

from .constants import BoundConstants
from .formulas import (c0_term, check_variant, coupling_matrix, eta0_closed_form,
                       mu1_star_formula, mv_entries, pd_formula)

__all__ = ["BIND_KP", "BIND_KD", "BIND_ETA0", "BIND_MU1", "BIND_MU2", "BIND_PD",
           "BINDING_NAMES", "DEFAULT_GOLDEN_ITERS", "relative_margin", "theorem3_requirements",
           "theorem3_margin", "theorem3_margin_jit"]

#: Binding-condition codes returned by :func:`theorem3_margin` (index into BINDING_NAMES).
BIND_KP = 0     #: (23) K_p,i > 0
BIND_KD = 1     #: (23) K_d,i > 0 (also (42))
BIND_ETA0 = 2   #: (23) eta0 > 0 (fixed eta0 only)
BIND_MU1 = 3    #: (24) mu1 > max_i mu1*_i   ((43); with the best eta0: mu1 > max_i mu1_inf,i)
BIND_MU2 = 4    #: (25) mu2 > max_i mu2*_i   ((44))
BIND_PD = 5     #: (25) mu2 > max_i mu2_PD,i (the PD term, printed or corrected)
BINDING_NAMES = ("K_p > 0", "K_d > 0", "eta0 > 0", "mu1 > mu1*", "mu2 > mu2*", "mu2 > PD term")
#: Golden-section iterations for the best eta0 inside the jitted margin: 0.618^60 ~ 3e-13 of the
#: feasible interval, below float64 resolution of the (quadratic) minimum value.
DEFAULT_GOLDEN_ITERS = 60


def relative_margin(x, r):
    """Signed relative margin of the condition x > r: (x - r)/(|x| + |r|), in [-1, 1].

    It is > 0 exactly when x > r, non-decreasing in x and non-increasing in r (so the min over
    robots of the margins against r_i equals the margin against max_i r_i), and for x, r > 0 it
    equals tanh(log(x/r)/2): m = 0.1 means x ~ 1.22 r, m = 0.5 means x = 3 r, and
    log(x/r) = 2 artanh(m). Against r = 0 it is sign(x). x = r = 0 gives 0 (not satisfied).
    """
    den = jnp.abs(x) + jnp.abs(r)
    ok = den > 0
    return jnp.where(ok, (x - r) / jnp.where(ok, den, 1.0), 0.0)


def _get(g, name):
    return g[name] if isinstance(g, Mapping) else getattr(g, name)


def _golden_min(f, hi, iters):
    """Fixed-iteration golden section for min of a quasi-convex f on (0, hi); returns (x, f(x))."""
    invphi = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = jnp.zeros_like(hi), hi
    x1, x2 = b - invphi * (b - a), a + invphi * (b - a)
    f1, f2 = f(x1), f(x2)

    def body(_, s):
        a, b, x1, x2, f1, f2 = s
        left = f1 <= f2   # minimum in [a, x2]
        a_n = jnp.where(left, a, x1)
        b_n = jnp.where(left, x2, b)
        xn = jnp.where(left, b_n - invphi * (b_n - a_n), a_n + invphi * (b_n - a_n))
        fn = f(xn)
        x1_n = jnp.where(left, xn, x2)
        x2_n = jnp.where(left, x1, xn)
        f1_n = jnp.where(left, fn, f2)
        f2_n = jnp.where(left, f1, fn)
        return a_n, b_n, x1_n, x2_n, f1_n, f2_n

    a, b, x1, x2, f1, f2 = jax.lax.fori_loop(0, iters, body, (a, b, x1, x2, f1, f2))
    return jnp.where(f1 <= f2, x1, x2), jnp.minimum(f1, f2)


def theorem3_requirements(constants: BoundConstants, K_d, mu1, K=None, eta0=None,
                          variant: str = "printed", golden_iters: int = DEFAULT_GOLDEN_ITERS):
    """Pure-jnp requirements of (24)-(25) for one gain set (jit/vmap/grad-able).

    constants: :class:`BoundConstants` with (p,) arrays; K_d (p,); mu1 (); K None/(p,p)/(p,p,n);
    eta0: a fixed eta0 (scalar) or None for the best eta0 (closed-form per-robot candidates and
    a ``golden_iters``-step golden section on (0, min_i eta_max,i), the best of them).

    Returns a dict of arrays: mu1_req (max_i mu1*_i at eta0, or max_i mu1_inf,i for the best
    eta0), mu1_feasible, eta0 (the one used; NaN for the best eta0 when none is feasible),
    mu2_star_req (max_i mu2*_i), pd_req (max_i PD_i),
    mu2_req (the larger of the two), and per-robot mu1_star (p,).
    """
    check_variant(variant)
    c = constants
    p = c.M_m.shape[0]
    K_d = jnp.broadcast_to(jnp.asarray(K_d, dtype=c.M_m.dtype), (p,))
    Kc = coupling_matrix(K, p, jnp).astype(c.M_m.dtype)
    kd_ok = jnp.all(K_d > 0)
    K_ds = jnp.where(K_d > 0, K_d, 1.0)     # safe denominator; K_d <= 0 is reported separately
    M12, s22, s33 = mv_entries(c, K_ds, Kc, variant, jnp)
    c0 = c0_term(c, mu1, s22)
    cand, emax = eta0_closed_form(K_ds, M12, c0, jnp)
    hi = jnp.min(emax)

    def F(e):   # (mu2*, PD) requirements at eta0 = e, each max over robots
        M22 = c0 - 2.0 * e
        D2 = K_ds * M22 - M12**2
        ok = D2 > 0
        # Double where: the unselected branch must not produce NaN gradients (D2 -> 0).
        m2 = mu1**2 * M12**2 * M22 / (e * jnp.where(ok, D2, 1.0)) - mu1 * s33
        m2 = jnp.where(ok, m2, jnp.inf)
        return jnp.max(m2), jnp.max(pd_formula(c, mu1, e, variant))

    if eta0 is None:
        mu1_req = jnp.max(mu1_star_formula(c, K_ds, M12, s22, 0.0))
        feasible = kd_ok & (hi > 0)
        his = jnp.where(hi > 0, hi, 1.0)
        Fs = lambda e: jnp.maximum(*F(e))  # noqa: E731
        e_g, f_g = _golden_min(Fs, his, golden_iters)
        ok_c = (cand > 0) & (cand < his)
        cand_s = jnp.where(ok_c, cand, 0.5 * his)
        f_c = jnp.where(ok_c, jax.vmap(Fs)(cand_s), jnp.inf)
        k = jnp.argmin(f_c)
        use_c = f_c[k] <= f_g
        e_used = jnp.where(use_c, cand_s[k], e_g)
        e_used = jnp.where(feasible, e_used, 0.5 * his)
        m2_req, pd_req = F(e_used)
    else:
        e_used = jnp.asarray(eta0, dtype=c.M_m.dtype)
        es = jnp.where(e_used > 0, e_used, 1.0)
        mu1_req = jnp.max(mu1_star_formula(c, K_ds, M12, s22, es))
        feasible = kd_ok & (e_used > 0) & (mu1 > mu1_req)
        m2_req, pd_req = F(es)
    return dict(mu1_req=mu1_req, mu1_feasible=feasible,
                eta0=jnp.where(feasible | (eta0 is not None), e_used, jnp.nan),
                mu2_star_req=m2_req,
                pd_req=pd_req, mu2_req=jnp.maximum(m2_req, pd_req),
                mu1_star=mu1_star_formula(c, K_ds, M12, s22, jnp.where(e_used > 0, e_used, 0.0)))


def theorem3_margin(constants: BoundConstants, gains, eta0=None, variant: str = "printed",
                    golden_iters: int = DEFAULT_GOLDEN_ITERS):
    """Signed relative margin of Theorem 3 (23)-(25) for ONE gain set, and the binding condition.

    constants: :class:`BoundConstants` ((p,) arrays, scalar V_M).
    gains: :class:`~jaxsync.types.Gains` or a mapping with K_p (p,), K_d (p,), mu1 (), mu2 ()
    and K (None, (p, p) or (p, p, n); per-joint entries reduced by max over joints).
    eta0: fixed eta0, or None for the best eta0 (see :func:`theorem3_requirements`).

    margin = min over conditions of :func:`relative_margin` (actual vs required):
        K_p,i > 0 and K_d,i > 0 (margin sign(.)), eta0 > 0 (fixed eta0 only),
        mu1 > max_i mu1*_i (with the best eta0: mu1 > max_i mu1_inf,i, i.e. some eta0 exists),
        mu2 > max_i mu2*_i and mu2 > max_i PD_i (at the fixed or best eta0).
    margin > 0 exactly when Theorem 3's conditions hold (for some eta0 when eta0 is None), is in
    [-1, 1], and for positive values margin = tanh(log(actual/required)/2) of the binding
    condition. Conditions that are undefined because an earlier one fails (mu1* needs K_d > 0;
    mu2* needs mu1 > mu1*) are given margin 1 so the failing prerequisite binds.

    binding: int32 code of the condition attaining the min (ties -> lowest code):
    BIND_KP=0, BIND_KD=1, BIND_ETA0=2, BIND_MU1=3, BIND_MU2=4, BIND_PD=5 (``BINDING_NAMES``).
    """
    K_p = jnp.asarray(_get(gains, "K_p"))
    K_d = jnp.asarray(_get(gains, "K_d"))
    mu1 = jnp.asarray(_get(gains, "mu1"))
    mu2 = jnp.asarray(_get(gains, "mu2"))
    K = _get(gains, "K") if (isinstance(gains, Mapping) and "K" in gains) or \
        hasattr(gains, "K") else None
    p = constants.M_m.shape[0]
    K_p = jnp.broadcast_to(K_p, (p,))
    K_d = jnp.broadcast_to(K_d, (p,))
    req = theorem3_requirements(constants, K_d, mu1, K, eta0, variant, golden_iters)
    one = jnp.ones_like(mu1 * 1.0)
    m_kp = jnp.min(jnp.sign(K_p)) * one
    m_kd = jnp.min(jnp.sign(K_d)) * one
    m_eta = one if eta0 is None else jnp.sign(jnp.asarray(eta0)) * one
    kd_ok = jnp.all(K_d > 0)
    m_mu1 = jnp.where(kd_ok, relative_margin(mu1, req["mu1_req"]), one)
    mu2_ok = req["mu1_feasible"]
    m_mu2 = jnp.where(mu2_ok, relative_margin(mu2, jnp.where(mu2_ok, req["mu2_star_req"], 0.)),
                      one)
    pd_def = kd_ok if eta0 is not None else mu2_ok
    m_pd = jnp.where(pd_def, relative_margin(mu2, req["pd_req"]), one)
    if eta0 is not None:
        m_pd = jnp.where(jnp.asarray(eta0) > 0, m_pd, one)
    ms = jnp.stack([m_kp, m_kd, m_eta, m_mu1, m_mu2, m_pd])
    idx = jnp.argmin(ms).astype(jnp.int32)
    return ms[idx], idx


theorem3_margin_jit = jax.jit(theorem3_margin, static_argnames=("variant", "golden_iters"))
