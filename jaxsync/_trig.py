"""sin and cos together, written in elementwise jnp so that XLA vectorises them.

Why: on CPU, XLA lowers float64 ``sin``/``cos`` to scalar libm calls (measured 9.4 ns per
element against 2.4 ns for ``exp``) and its fusion pass recomputes them in every fusion that
needs them; in the two-Pelican sweep kernel they were about 60 % of the run time (perf, issue
4). Here one range reduction serves both functions, and everything is multiply/add/select,
which XLA turns into AVX loops and which rounds identically at every batch size.

Algorithm (fdlibm's, Sun Microsystems 1993, as in glibc and musl):
- k = rint(x * 2/pi), r = x - k pi/2 with pi/2 split into three parts (Cody-Waite): the first
  product is exact and the first difference exact (Sterbenz) for |k| < 2^20, so r carries
  at most one rounding for |x| < ~1.6e6. Beyond that the reduction loses accuracy
  progressively (at |x| = 1e10 the result is still in [-1, 1] but has few correct digits);
  joint angles never get there in a run that has not already blown up (cap 1e10, metrics.py).
- kernels on [-pi/4, pi/4]: fdlibm's __kernel_sin / __kernel_cos minimax polynomials (degree
  13 and 14, error < 1 ulp) in float64; the Cephes sinf / cosf polynomials in float32.
- quadrant k mod 4 selects (+-sin r, +-cos r).
Accuracy (tests/test_trig.py, against numpy's libm in float64): float64 <= 2 ulp on |x| <= 1e4
and absolute error <= 1e-9 at |x| ~ 1e10; float32 <= 2 ulp on |x| <= 2 and absolute error
<= 1.2e-7 (about one float32 eps) on |x| <= 1e3 (the float32 reduction constants are not exact
splits, so near the zeros of sin at large |x| the RELATIVE error grows). NaN and +-inf give
NaN like jnp.sin; |x| > 1e15 gives (0, 1); sin(-0) is +0.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

__all__ = ["sincos"]

# pi/2 = PIO2_1 + PIO2_2 + PIO2_2T (+ O(1e-32)); PIO2_1, PIO2_2 have 33 significant bits.
_PIO2_1 = 1.57079632673412561417e+00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_2T = 2.02226624879595063154e-21
# float32: pi/2 = 1.5703125 + 4.837512969970703125e-4 + 7.549789948768648e-8 (Cephes DP1-3 x 2)
_F_PIO2 = (1.5703125, 4.837512969970703125e-4, 7.549789948768648e-8)

_S64 = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
        2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_C64 = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
        -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)
_S32 = (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4)
_C32 = (4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5)


#: |x| above which sincos returns (0, 1) (float64: the reduction error reaches ~0.1 at 1e15).
_X_MAX = 1e15


def _horner(z, coeffs):
    acc = coeffs[-1]
    for c in reversed(coeffs[:-1]):
        acc = c + z * acc
    return acc


def sincos(x):
    """(sin x, cos x) elementwise, same dtype as x (float32 or float64)."""
    x = jnp.asarray(x)
    dt = x.dtype
    if dt not in (jnp.float32, jnp.float64):
        raise TypeError(f"sincos needs float32 or float64, got {dt}")
    # Beyond _X_MAX the reduction has no correct digit left: return (0, 1) there (bounded,
    # meaningless) rather than overflow; inf * 0 keeps inf -> NaN, and NaN stays NaN.
    x = jnp.where(jnp.abs(x) > _X_MAX, x * 0.0, x)
    if dt == jnp.float64:
        k = jnp.round(x * (2.0 / np.pi))
        r = (x - k * _PIO2_1) - k * _PIO2_2
        r = r - k * _PIO2_2T
        z = r * r
        # __kernel_sin(r, 0): r + r^3 (S1 + z (S2 + ...)).
        s = r + (z * r) * _horner(z, _S64)
        # __kernel_cos(r, 0): w + (((1 - w) - hz) + z * z C(z)), w = 1 - z/2 (keeps the
        # rounding of 1 - z/2 out of the result).
        hz = 0.5 * z
        w = 1.0 - hz
        c = w + (((1.0 - w) - hz) + (z * z) * _horner(z, _C64))
    else:
        two_over_pi = np.float32(2.0 / np.pi)
        k = jnp.round(x * two_over_pi)
        a, b, cc = (np.float32(v) for v in _F_PIO2)
        r = ((x - k * a) - k * b) - k * cc
        z = r * r
        s = r + (z * r) * _horner(z, tuple(np.float32(v) for v in _S32))
        c = (np.float32(1.0) - np.float32(0.5) * z) + (z * z) * _horner(
            z, tuple(np.float32(v) for v in _C32))
    # quadrant m = k mod 4 (in floating point: exact for |k| < 2^53, NaN stays NaN).
    m = k - 4.0 * jnp.floor(0.25 * k)
    swap = (m == 1.0) | (m == 3.0)
    sin_x = jnp.where(swap, c, s)
    cos_x = jnp.where(swap, s, c)
    sin_x = jnp.where(m >= 2.0, -sin_x, sin_x)
    cos_x = jnp.where((m == 1.0) | (m == 2.0), -cos_x, cos_x)
    return sin_x, cos_x
