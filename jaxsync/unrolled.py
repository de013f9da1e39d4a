"""The estimated-state closed loop in unrolled component form: the sweep engine's kernel.

Same equations, same order of operations as :func:`jaxsync.closed_loop.estimated_state_field`
((14)-(16), (19) with the Lemma 2 solve, (47), plant (2), THEORY §4.2), written on nested
Python lists of 0-d arrays instead of small (p, n) arrays: ``q[i][k]`` is joint k of robot i.

Why a second form of the same field: under ``vmap`` every 0-d array becomes a (B,) vector and
every operation here is elementwise, so XLA fuses a whole RK4 stage into a few loops over the
batch. The array form turns its tiny einsums into batched ``dot_general``s with transposes
around them and was measured 1.6-1.9x slower per step (issue 4). Elementwise code also rounds
identically whatever the batch size or device count (no reductions whose order XLA may choose),
which is what makes the sweep's results bitwise independent of chunk size.

The array form stays the readable reference; tests/test_unrolled.py checks the two agree to
round-off for random states, gains, p in {2, 3}, mismatched models, friction and disturbances.

Layout: a state is a tuple (q, q_dot, q_hat, v_hat) of p x n lists. The loop of p robots and n
joints is unrolled at trace time (p, n static and small: 2 x 2 for the Pelican team, 2 x 4 for
the CFT stand-in).
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ._components import cdiff, solve as _solve, split, stack
from ._linalg import SINGULAR_RTOL
from .integrate import rk4_step
from .types import State, pytree_dataclass, static_field

__all__ = ["split", "stack", "UContext", "make_ucontext", "ufield", "state_to_lists",
           "lists_to_state", "urk4_step", "team_terms_lists", "cdiff", "flat_field"]


def state_to_lists(y: State):
    return (split(y.q), split(y.q_dot), split(y.q_hat), split(y.v_hat))


def lists_to_state(Y) -> State:
    return State(q=stack(Y[0]), q_dot=stack(Y[1]), q_hat=stack(Y[2]), v_hat=stack(Y[3]))


def _robot(team_robot, i):
    return jax.tree_util.tree_map(lambda a: a[i], team_robot)


class Terms(NamedTuple):
    """One robot's q-dependent terms as lists: M n x n, Gamma n x n x n, g n."""

    M: Any
    Gamma: Any
    g: Any


def team_terms_lists(team, q):
    """Terms of every robot at q (p x n lists), each robot's model evaluated on its own q_i.
    A model may provide ``terms_lists(q_list) -> (M, Gamma, g)`` in list form, with Python
    0.0 for structural zeros of Gamma (skipped in the contractions); otherwise its array
    ``terms`` are split."""
    out = []
    for i, qi in enumerate(q):
        robot = _robot(team.robot, i)
        if hasattr(robot, "terms_lists"):
            out.append(Terms(*robot.terms_lists(qi)))
        else:
            t = robot.terms(jnp.stack(qi))
            out.append(Terms(split(t.M), split(t.Gamma), split(t.g)))
    return out


def _is_zero(a) -> bool:
    return isinstance(a, float) and a == 0.0


@pytree_dataclass
class UContext:
    """Per-run constants in component form (see :func:`make_ucontext`); a pytree whose
    ``exact_model`` flag is static (compile-time), like Problem's."""

    K: Any          # p x p x n coupling gains K_ij (per joint)
    Kbar: Any       # p x n   sum_j K_ij
    M_c_inv: Any    # n x p x p
    K_p: Any        # p
    K_d: Any        # p
    mu1: Any
    mu2: Any
    fc: Any         # friction_comp
    plant: Any      # Team (arrays, robot leaves with leading p)
    model: Any      # Team
    plant_fr: Any   # p dicts of n-lists (B_v, B_f1, w1, B_f2, w2)
    model_fr: Any
    trajectory: Any
    dist: Any       # (d0, amp, omega, phase) p x n lists
    exact_model: bool = static_field(default=False)
    plant_frictionless: bool = static_field(default=False)
    model_frictionless: bool = static_field(default=False)


def make_ucontext(problem, gains, M_c_inv) -> UContext:
    K = split(gains.K)
    p = len(K)
    n = len(K[0][0])
    Kbar = [[sum(K[i][j][l] for j in range(p) if j != i) if p > 1 else 0.0 * K[i][i][l]
             for l in range(n)] for i in range(p)]

    def fr_lists(team):
        f = team.friction
        return [dict(B_v=split(f.B_v[i]), B_f1=split(f.B_f1[i]), w1=split(f.w1[i]),
                     B_f2=split(f.B_f2[i]), w2=split(f.w2[i])) for i in range(p)]

    d = problem.disturbance
    return UContext(K=K, Kbar=Kbar, M_c_inv=split(M_c_inv), K_p=split(gains.K_p),
                    K_d=split(gains.K_d), mu1=gains.mu1, mu2=gains.mu2, fc=gains.friction_comp,
                    plant=problem.plant, model=problem.model, plant_fr=fr_lists(problem.plant),
                    model_fr=fr_lists(problem.model), trajectory=problem.trajectory,
                    dist=(split(d.d0), split(d.amp), split(d.omega), split(d.phase)),
                    exact_model=problem.exact_model,
                    plant_frictionless=problem.plant.frictionless,
                    model_frictionless=problem.model.frictionless)


# ----------------------------------------------------------------- the pieces, per component
def _coriolis(T: Terms, x, y):
    """C(q, x) y [k] = sum_j sum_l Gamma[k][j][l] x_l y_j   (one robot, lists of n)."""
    n = len(x)
    out = []
    for k in range(n):
        acc = None
        for j in range(n):
            terms = [T.Gamma[k][j][l] * x[l] for l in range(n) if not _is_zero(T.Gamma[k][j][l])]
            if not terms:
                continue
            row = terms[0]
            for t_ in terms[1:]:
                row = row + t_
            acc = row * y[j] if acc is None else acc + row * y[j]
        out.append(acc if acc is not None else 0.0 * x[0])
    return out


def _inertia_ok(M):
    """As _linalg.inertia_ok, per robot (n = 2 closed form; n > 2 leading minors via the
    Cholesky pivots, all > SINGULAR_RTOL-scaled)."""
    n = len(M)
    tr = sum(M[k][k] for k in range(n)) / n
    finite = jnp.all(jnp.isfinite(jnp.stack([M[a][b] for a in range(n) for b in range(n)])))
    if n == 1:
        return finite & (tr > 0)
    if n == 2:
        det = M[0][0] * M[1][1] - M[0][1] * M[1][0]
    else:
        # det from the unrolled LDL^T pivots (no LAPACK): product of the pivots d_j.
        Lm = [[None] * n for _ in range(n)]
        d = [None] * n
        for j in range(n):
            d[j] = M[j][j] - sum(Lm[j][k] * Lm[j][k] * d[k] for k in range(j))
            for i in range(j + 1, n):
                Lm[i][j] = (M[i][j] - sum(Lm[i][k] * Lm[j][k] * d[k] for k in range(j))) / d[j]
        det = d[0]
        for j in range(1, n):
            det = det * d[j]
    return finite & (tr > 0) & (det > SINGULAR_RTOL * tr**n)


def _friction(fr, v, frictionless: bool):
    """f(v) (3) per joint, or None when the team is statically frictionless."""
    if frictionless:
        return None
    return [fr["B_v"][k] * v[k] + fr["B_f1"][k] * jnp.tanh(fr["w1"][k] * v[k])
            + fr["B_f2"][k] * jnp.tanh(fr["w2"][k] * v[k]) for k in range(len(v))]


def ufield(t, Y, c: UContext):
    """Estimated-state closed loop, component form. Y = (q, q_dot, q_hat, v_hat) p x n lists.
    Returns (dY, aux) with aux = dict(tau=p x n applied torque, x=p x n d/dt v_hat,
    M_ok=() plant inertia SPD for every robot)."""
    q, q_dot, q_hat, v_hat = Y
    p, n = len(q), len(q[0])
    q_d, q_dot_d, q_ddot_d = (split(a) for a in c.trajectory.evaluate(t))
    plant_T = team_terms_lists(c.plant, q)
    model_T = plant_T if c.exact_model else team_terms_lists(c.model, q)
    q_tilde = [[q[i][k] - q_hat[i][k] for k in range(n)] for i in range(p)]
    cq = cdiff(c, q)
    s = [[q[i][k] - q_d[k] + cq[i][k] for k in range(n)] for i in range(p)]
    cv = cdiff(c, v_hat)
    q_dot_r = [[q_dot_d[k] - cv[i][k] for k in range(n)] for i in range(p)]
    s_dot = [[v_hat[i][k] - q_dot_r[i][k] for k in range(n)] for i in range(p)]
    # Lemma 2: y_i = q_ddot_d + mu2 q_tilde_i - M_i^-1 [C_i(v_hat) s_dot + K_d s_dot + K_p s].
    rhs = []
    for i in range(p):
        Cs = _coriolis(model_T[i], v_hat[i], s_dot[i])
        b = [Cs[k] + c.K_d[i] * s_dot[i][k] + c.K_p[i] * s[i][k] for k in range(n)]
        Mb = _solve(model_T[i].M, b)
        rhs.append([q_ddot_d[k] + c.mu2 * q_tilde[i][k] - Mb[k] for k in range(n)])
    x = [[sum(c.M_c_inv[l][i][j] * rhs[j][l] for j in range(p)) for l in range(n)]
         for i in range(p)]
    cx = cdiff(c, x)
    d0, amp, om, ph = c.dist
    dq_hat, q_ddot, tau_f = [], [], []
    for i in range(p):
        T = model_T[i]
        qdd_r = [q_ddot_d[k] - cx[i][k] for k in range(n)]
        Cq = _coriolis(T, v_hat[i], q_dot_r[i])
        tau = [sum(T.M[k][j] * qdd_r[j] for j in range(n)) + Cq[k] + T.g[k]
               - c.K_d[i] * s_dot[i][k] - c.K_p[i] * s[i][k] for k in range(n)]
        fm = _friction(c.model_fr[i], v_hat[i], c.model_frictionless)
        tf = tau if fm is None else [tau[k] + c.fc * fm[k] for k in range(n)]
        tau_f.append(tf)
        dq_hat.append([v_hat[i][k] + c.mu1 * q_tilde[i][k] for k in range(n)])
        P = plant_T[i]
        Cp = _coriolis(P, q_dot[i], q_dot[i])
        fp = _friction(c.plant_fr[i], q_dot[i], c.plant_frictionless)
        rhs_p = [tf[k] + (d0[i][k] + amp[i][k] * jnp.sin(om[i][k] * t + ph[i][k]))
                 - Cp[k] - P.g[k] for k in range(n)]
        if fp is not None:
            rhs_p = [rhs_p[k] - fp[k] for k in range(n)]
        q_ddot.append(_solve(P.M, rhs_p))
    M_ok = _inertia_ok(plant_T[0].M)
    for i in range(1, p):
        M_ok = M_ok & _inertia_ok(plant_T[i].M)
    return (q_dot, q_ddot, dq_hat, x), dict(tau=tau_f, x=x, M_ok=M_ok)


def urk4_step(t, Y, h, c: UContext):
    """One classical RK4 step of the component-form field (integrate.rk4_step on the list
    pytree, the same arithmetic as for the array form); returns (Y_next, aux at t)."""
    return rk4_step(ufield, t, Y, h, c)


def flat_field(t, v, c: UContext, p: int, n: int):
    """ufield on a flat state vector v (4 p n,) in the order of jax.flatten_util.ravel_pytree
    of a State (q, q_dot, q_hat, v_hat, each row-major (p, n)); returns the flat derivative.
    For the Jacobian of the closed loop (step-size rule)."""
    m = p * n
    Y = tuple([[v[b * m + i * n + k] for k in range(n)] for i in range(p)] for b in range(4))
    dY, _ = ufield(t, Y, c)
    return jnp.stack([dY[b][i][k] for b in range(4) for i in range(p) for k in range(n)])
