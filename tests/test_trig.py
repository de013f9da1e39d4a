"""jaxsync._trig.sincos against numpy's libm (the sweep kernel's sin/cos,
docs/sweeps.md, "Why the kernel is written the way it is")."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsync._trig import sincos

_f = jax.jit(sincos)


def _ulps(got, ref, dtype):
    ref = np.asarray(ref, np.float64)
    return np.abs(np.asarray(got, np.float64) - ref) / np.spacing(np.abs(ref).astype(dtype)).astype(np.float64)


def _points(dtype, R, n=200_000):
    """Uniform on [-R, R], a fine grid on [-7, 7], and points around k pi/2 (|k| <= 40)."""
    rng = np.random.default_rng(3)
    near = (np.arange(-40, 41) * (np.pi / 2))[:, None] + np.array([-1e-9, 0.0, 1e-9])
    return np.concatenate([rng.uniform(-R, R, n), np.linspace(-7.0, 7.0, 20_001),
                           near.ravel()]).astype(dtype)


def test_float64_within_2_ulp():
    # 2 ulp: fdlibm's kernels are < 1 ulp, plus one rounding of the reduced argument.
    x = _points(np.float64, 1e4)
    s, c = _f(jnp.asarray(x))
    assert np.max(_ulps(s, np.sin(x), np.float64)) <= 2.0
    assert np.max(_ulps(c, np.cos(x), np.float64)) <= 2.0


def test_float64_large_arguments_absolute():
    # |x| ~ 1e10 (the blow-up cap): k > 2^20, the first product is no longer exact; the
    # absolute error stays ~ ulp(x) * 1e-6 relative, here <= 1e-9.
    x = np.random.default_rng(4).uniform(1e9, 1e10, 10_000)
    s, c = _f(jnp.asarray(x))
    assert np.max(np.abs(np.asarray(s) - np.sin(x))) <= 1e-9
    assert np.max(np.abs(np.asarray(c) - np.cos(x))) <= 1e-9


def test_float32():
    x = _points(np.float32, 1e3)
    s, c = _f(jnp.asarray(x))
    ref_s, ref_c = np.sin(x.astype(np.float64)), np.cos(x.astype(np.float64))
    # absolute error about one float32 eps (1.19e-7) on |x| <= 1e3 ...
    assert np.max(np.abs(np.asarray(s, np.float64) - ref_s)) <= 1.2e-7
    assert np.max(np.abs(np.asarray(c, np.float64) - ref_c)) <= 1.2e-7
    # ... and <= 2 ulp near the origin (|k| <= 1; further out the float32 reduction constants,
    # which are not exact splits of pi/2, cost relative accuracy near the zeros of sin).
    small = np.abs(x) <= 2.0
    assert np.max(_ulps(np.asarray(s)[small], ref_s[small], np.float32)) <= 2.0
    assert np.max(_ulps(np.asarray(c)[small], ref_c[small], np.float32)) <= 2.0
    assert s.dtype == jnp.float32 and c.dtype == jnp.float32


def test_special_values():
    s, c = _f(jnp.asarray([np.nan, np.inf, -np.inf, 0.0, -0.0, 1e300]))
    s, c = np.asarray(s), np.asarray(c)
    assert np.all(np.isnan(s[:3])) and np.all(np.isnan(c[:3]))      # like jnp.sin
    assert s[3] == 0.0 and c[3] == 1.0 and s[4] == 0.0 and c[4] == 1.0  # (sign of -0 not kept)
    assert (s[5], c[5]) == (0.0, 1.0)                                # documented beyond 1e15


def test_pythagoras_and_derivative():
    x = jnp.asarray(np.linspace(-20, 20, 4001))
    s, c = _f(x)
    np.testing.assert_allclose(np.asarray(s**2 + c**2), 1.0, rtol=0, atol=4 * np.finfo(float).eps)
    # d/dx sin = cos through jax.grad of the polynomial form (the Jacobian of the closed loop
    # differentiates it): to ~1e-15 against numpy's cos.
    ds = jax.vmap(jax.grad(lambda v: sincos(v)[0]))(x)
    np.testing.assert_allclose(np.asarray(ds), np.cos(np.asarray(x)), rtol=0, atol=1e-14)


def test_rejects_integers():
    with pytest.raises(TypeError, match="float32 or float64"):
        sincos(jnp.asarray([1, 2], jnp.int32))
