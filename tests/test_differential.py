"""B5: the jaxsync estimated-state vector field against an independent NumPy implementation of (6),
(14)-(16), (19), (47) and the Lemma 2 solve (benchmarks/numpy_reference.py, written from
docs/equations.md, "One field evaluation", without sharing code), on 20 random admissible gain/state
sets, float64."""
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import helpers as H
from jaxsync.closed_loop import estimated_state_field, make_context
from jaxsync.types import Friction, Gains, State

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import numpy_reference as R  # noqa: E402

#: rtol of test B5 (docs/reliability.md) for float64 (the two implementations differ only in
#: operation order).
RTOL = 1e-8


@pytest.mark.parametrize("seed", range(20))
def test_field_matches_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    p = 2
    y = rng.normal(size=(4, p, 2)) * np.array([1.0, 2.0, 1.0, 2.0])[:, None, None]
    K = rng.uniform(0, 5, size=(p, p, 2)) * (1 - np.eye(p))[:, :, None]
    Kp, Kd = rng.uniform(1, 30, p), rng.uniform(0.2, 5, p)
    mu1, mu2 = rng.uniform(5, 300), rng.uniform(50, 5e4)
    fc = float(rng.integers(0, 2))
    F = dict(B_v=rng.uniform(0, 3, 2), B_f1=rng.uniform(0, 8, 2), w1=rng.uniform(1, 60, 2),
             B_f2=-rng.uniform(0, 1, 2), w2=rng.uniform(0.5, 5, 2))
    t = float(rng.uniform(0, 5))
    ref = R.field(t, y, dict(th=R.pelican_theta(), Kp=Kp, Kd=Kd, mu1=mu1, mu2=mu2, K=K, fc=fc, F=F))
    fr = H.stack([Friction(**{k: jnp.asarray(v) for k, v in F.items()})] * p)
    prob = H.problem(plant=H.pelican_team(friction=fr))
    g = Gains(K_p=jnp.asarray(Kp), K_d=jnp.asarray(Kd), mu1=jnp.asarray(mu1), mu2=jnp.asarray(mu2),
              K=jnp.asarray(K), friction_comp=jnp.asarray(fc))
    d, _ = estimated_state_field(jnp.asarray(t), State(*[jnp.asarray(y[i]) for i in range(4)]),
                                 make_context(prob, g))
    got = np.stack([np.asarray(d.q), np.asarray(d.q_dot), np.asarray(d.q_hat), np.asarray(d.v_hat)])
    np.testing.assert_allclose(got, ref, rtol=RTOL, atol=RTOL * np.max(np.abs(ref)))
