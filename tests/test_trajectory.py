"""Desired trajectories (jaxsync/trajectory.py): the analytic derivatives against automatic
differentiation of q_d(t)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsync.trajectory import Constant, PelicanBenchmark, Sinusoids

#: The analytic q_dot_d, q_ddot_d and jvp's derivatives of q_d are different formulas for the
#: same numbers: round-off of terms up to ~10 rad/s^2 (a few hundred ulps, float64).
DERIVATIVE_ATOL = 1e-12

TIMES = jnp.linspace(0.0, 5.0, 41)


def _kinds():
    sinus = Sinusoids(offset=jnp.asarray([0.3, -0.2]), amp=jnp.asarray([[0.2, 0.05], [0.1, 0.3]]),
                      freq=jnp.asarray([[1.5, 7.0], [2.0, 0.5]]),
                      phase=jnp.asarray([[0.0, 1.0], [0.4, -0.3]]))
    return {"pelican": PelicanBenchmark.default(dtype=jnp.float64), "sinusoids": sinus,
            "constant": Constant(q=jnp.asarray([0.1, -0.4]))}


KINDS = ("pelican", "sinusoids", "constant")


@pytest.mark.parametrize("kind", KINDS)
def test_derivatives_are_those_of_q_d(kind):
    """q_dot_d and q_ddot_d of evaluate(t) equal the first and second time derivatives of its
    q_d(t) by forward-mode autodiff."""
    traj = _kinds()[kind]
    q = lambda t: traj.evaluate(t)[0]                                   # noqa: E731
    dq = lambda t: jax.jvp(q, (t,), (jnp.ones_like(t),))[1]              # noqa: E731
    ddq = lambda t: jax.jvp(dq, (t,), (jnp.ones_like(t),))[1]            # noqa: E731
    got = jax.vmap(traj.evaluate)(TIMES)
    np.testing.assert_allclose(got[1], jax.vmap(dq)(TIMES), rtol=0, atol=DERIVATIVE_ATOL)
    np.testing.assert_allclose(got[2], jax.vmap(ddq)(TIMES), rtol=0, atol=DERIVATIVE_ATOL)


def test_velocity_bound_is_cached_on_disk(tmp_path, monkeypatch):
    """V_M (22) is cached beside the model constants, keyed by a content hash of the
    trajectory, t_max and the sample count: the second sweep reads the same bits; another
    horizon, another trajectory, a corrupt entry or JAXSYNC_NO_CONSTANTS_CACHE compute again."""
    import jaxsync.trajectory as T
    monkeypatch.setenv("JAXSYNC_CACHE_DIR", str(tmp_path / "xla"))
    calls = []
    real = T._velocity_bound
    monkeypatch.setattr(T, "_velocity_bound", lambda *a: calls.append(a[1:]) or real(*a))
    traj = _kinds()["pelican"]
    a = T.velocity_bound(traj, 5.0, samples=2001)
    files = list((tmp_path / "constants").glob("V_M-*.json"))
    assert len(calls) == 1 and len(files) == 1
    assert T.velocity_bound(traj, 5.0, samples=2001) == a and len(calls) == 1
    assert a == real(traj, 5.0, 2001)                      # the cached value is the computed one
    T.velocity_bound(traj, 4.0, samples=2001)
    T.velocity_bound(_kinds()["sinusoids"], 5.0, samples=2001)
    assert len(calls) == 3
    files[0].write_text("{not json")
    assert T.velocity_bound(traj, 5.0, samples=2001) == a and len(calls) == 4
    monkeypatch.setenv("JAXSYNC_NO_CONSTANTS_CACHE", "1")
    T.velocity_bound(traj, 5.0, samples=2001)
    assert len(calls) == 5
    assert T.velocity_bound(_kinds()["constant"], 5.0) == 0.0 and len(calls) == 5
