"""Small builders shared by the tests (pytrees straight from code, no YAML)."""
import jax
import jax.numpy as jnp

from jaxsync.coupling import coupling_gains, topology_pattern
from jaxsync.metrics import Thresholds
from jaxsync.robots import Pelican, no_friction
from jaxsync.trajectory import PelicanBenchmark
from jaxsync.types import Disturbance, Friction, Gains, Problem, State, Team

P, N = 2, 2


def stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def pelican_team(scales=(1.0, 1.0), friction=None):
    robots = [Pelican.default() if s == 1.0 else Pelican.default().scaled(s) for s in scales]
    fr = friction if friction is not None else stack([no_friction(N)] * len(scales))
    return Team(robot=stack(robots), friction=fr)


def illustrative_friction(p=P):
    """Friction values quoted for the Pelican but unverified (docs/conventions.md#robot-families),
    only as illustrative data."""
    f = Friction(B_v=jnp.array([2.288, 0.175]), B_f1=jnp.array([7.17, 1.734]),
                 w1=jnp.array([50.0, 50.0]), B_f2=jnp.zeros(2), w2=jnp.zeros(2))
    return stack([f] * p)


def zero_disturbance(p=P, n=N):
    z = jnp.zeros((p, n))
    return Disturbance(z, z, z, z)


def problem(plant=None, model=None, disturbance=None, trajectory=None):
    plant = plant if plant is not None else pelican_team()
    exact = model is None
    return Problem(plant=plant, model=plant if exact else model,
                   trajectory=trajectory if trajectory is not None else PelicanBenchmark.default(),
                   disturbance=disturbance if disturbance is not None else zero_disturbance(),
                   exact_model=exact)


def gains(K_p=10.0, K_d=1.0, mu1=50.25, mu2=6700.0, k=1.0, topology="all_to_all", p=P, n=N,
          fc=1.0, master=0):
    K = coupling_gains(jnp.asarray(topology_pattern(topology, p, master=master)), jnp.asarray(k), n)
    return Gains(K_p=jnp.full((p,), K_p), K_d=jnp.full((p,), K_d), mu1=jnp.asarray(mu1),
                 mu2=jnp.asarray(mu2), K=K, friction_comp=jnp.asarray(fc))


#: initial errors [rad] of the worked example (docs/bounds.md#worked-example-two-pelicans)
E0 = jnp.array([[0.3, -0.2], [-0.2, 0.4]])
THR = Thresholds(tol_abs=1e-3, tol_rel=1e-3, window=1.0, cap=1e10)


def state(e0=E0, z0=None, q_tilde0=None, trajectory=None):
    traj = trajectory if trajectory is not None else PelicanBenchmark.default()
    q_d, q_dot_d, _ = traj.evaluate(jnp.zeros(()))
    q = q_d + e0
    q_dot = jnp.broadcast_to(q_dot_d, e0.shape)
    z0 = jnp.zeros_like(e0) if z0 is None else z0
    q_tilde0 = jnp.zeros_like(e0) if q_tilde0 is None else q_tilde0
    return State(q=q, q_dot=q_dot, q_hat=q - q_tilde0, v_hat=q_dot - z0)
