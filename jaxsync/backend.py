"""The two ways the closed-loop equations are evaluated: on small arrays, or per component.

The equations of the closed loop (:mod:`jaxsync.closed_loop`) and of the online observations
(:mod:`jaxsync.metrics`) are written ONCE, in array notation (``q - q_hat``, ``K_d[:, None] *
s_dot``), against one of the two backends defined here (see docs/equations.md, "One definition,
two backends"):

``ARRAY``
    values are ``jnp`` arrays of shape (p, n), (n,), (p,) or (); contractions are einsums. The
    readable form, used by tests and by callers that hold a :class:`~jaxsync.types.State`.

``COMPONENT``
    values are *tiles*: numpy object arrays whose elements are 0-d jax arrays (Python ``0.0``
    for a structural zero of a robot's Christoffel symbols). numpy's object-array arithmetic
    applies ``+ - *`` element by element with broadcasting, so the same expression traces to
    one scalar operation per component, and contractions are unrolled sums in a fixed order.
    Under ``vmap`` every operation is then elementwise on (B,) vectors: XLA fuses a whole RK4
    stage into a few loops over the batch, and rounding cannot depend on the batch size or the
    device count (no reduction whose order XLA chooses). This is the kernel of ``simulate``
    and of the sweep engine.

A backend is a module-level object with the operations below; everything that is not plain
elementwise arithmetic goes through it. Tiles never leave a field evaluation: the state that
flows through the time loop is a tuple of nested lists (a pytree), converted by
:meth:`Component.tile` and :meth:`Component.untile` at trace time (no jax operations).
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._linalg import SINGULAR_RTOL, inertia_ok, spd_solve, unrolled_spd_solve
from .coupling import coupling_difference, solve_coupled
from .robots.friction import friction_slope, friction_torque

__all__ = ["ARRAY", "COMPONENT", "Array", "Component", "split", "stack", "Terms"]


def split(a):
    """An array of static shape -> nested lists of 0-d arrays (a 0-d array stays itself)."""
    a = jnp.asarray(a)
    if a.ndim == 0:
        return a
    return [split(a[i]) for i in range(a.shape[0])]


def stack(lst):
    """Inverse of :func:`split`."""
    if isinstance(lst, (list, tuple)):
        return jnp.stack([stack(x) for x in lst])
    return lst


def _is_zero(a) -> bool:
    """A structural zero: a Python 0.0 put in place of a component known to vanish."""
    return isinstance(a, float) and a == 0.0


class Terms(NamedTuple):
    """One robot's q-dependent terms in component form: M (n, n) tile, Gamma n x n x n nested
    lists (Python 0.0 for structural zeros, skipped), g (n,) tile."""

    M: Any
    Gamma: Any
    g: Any


def _robot(team_robot, i):
    return jax.tree_util.tree_map(lambda a: a[i], team_robot)


def _fixed_sum(terms):
    """terms[0] + terms[1] + ... left to right (Python's sum, which starts from int 0; 0 + x
    is x for every float x but -0.0, so the leading 0 is kept as it always was)."""
    return sum(terms)


class Array:
    """Array backend: (p, n) jnp arrays, einsum contractions, vmap over robots."""

    name = "array"

    # --------------------------------------------------------------- conversion (identity)
    @staticmethod
    def tile(x):
        return jnp.asarray(x) if not isinstance(x, (tuple, list)) else jnp.asarray(stack(x))

    @staticmethod
    def untile(x):
        return x

    @staticmethod
    def stack_rows(x):
        """A (p,) value as a (p,) jnp array."""
        return x

    @staticmethod
    def pack(a):
        """How a context leaf is stored (once per run, outside the time loop): as the array."""
        return jnp.asarray(a)

    @staticmethod
    def coupling_sums(K):
        """Kbar_il = sum_{j != i} K_ijl, (p, n) (K_ii = 0)."""
        return jnp.sum(K, axis=1)

    @staticmethod
    def view(x):
        """A stored context leaf as a value of this backend (no operation)."""
        return x

    @staticmethod
    def state_in(y):
        """A State -> (q, q_dot, q_hat, v_hat)."""
        return y.q, y.q_dot, y.q_hat, y.v_hat

    @staticmethod
    def from_array(a):
        """A (p, n) jnp array -> a value of this backend (itself)."""
        return a

    @staticmethod
    def to_array(x):
        """A value of this backend (or an untiled one) -> the (p, n) jnp array (itself)."""
        return x

    @staticmethod
    def loop_state(y):
        """A State -> the state the time loop carries (the State itself)."""
        return y

    @staticmethod
    def loop_positions(Y):
        """The joint positions q (p, n) of the loop state."""
        return Y.q

    @staticmethod
    def loop_blocks(Y):
        """The loop state's four blocks (q, q_dot, q_hat, v_hat), each a (p, n) array."""
        return Y.q, Y.q_dot, Y.q_hat, Y.v_hat

    @staticmethod
    def state_out(q, q_dot, q_hat, v_hat):
        from .types import State
        return State(q=q, q_dot=q_dot, q_hat=q_hat, v_hat=v_hat)

    @staticmethod
    def desired(trajectory, t):
        """(q_d, q_dot_d, q_ddot_d) at t, each (n,)."""
        return trajectory.evaluate(t)

    @staticmethod
    def scalar(x):
        return jnp.asarray(x)

    broadcast_to = staticmethod(jnp.broadcast_to)

    # ------------------------------------------------------------------- elementwise maths
    sin = staticmethod(jnp.sin)
    sqrt = staticmethod(jnp.sqrt)

    # --------------------------------------------------------------------- robots' terms
    @staticmethod
    def terms(team, q):
        """Stacked RobotTerms of the team at q (p, n): M (p, n, n), Gamma (p, n, n, n), g (p, n)."""
        return jax.vmap(lambda robot, qi: robot.terms(qi))(team.robot, q)

    @staticmethod
    def mass(terms):
        return terms.M

    @staticmethod
    def gravity(terms):
        return terms.g

    @staticmethod
    def coriolis(terms, x, y):
        """C_i(q_i, x_i) y_i = sum_jl Gamma_i[k, j, l] x_il y_ij for every robot: (p, n)."""
        return jnp.einsum("pkjl,pl,pj->pk", terms.Gamma, x, y)

    @staticmethod
    def matvec(M, x):
        """M_i x_i for every robot: (p, n)."""
        return jnp.einsum("pkj,pj->pk", M, x)

    @staticmethod
    def solve(terms, b):
        """M_i(q_i)^-1 b_i for every robot (M SPD): (p, n)."""
        return jax.vmap(spd_solve)(terms.M, b)

    @staticmethod
    def solve_shifted(terms, D, b):
        """(M_i(q_i) + diag(D_i))^-1 b_i for every robot, D (p, n) >= 0: (p, n)."""
        return jax.vmap(spd_solve)(terms.M + jax.vmap(jnp.diag)(D), b)

    @staticmethod
    def inertia_ok(terms):
        """() bool: every robot's M numerically SPD (SINGULAR_INERTIA otherwise)."""
        return jnp.all(jax.vmap(inertia_ok)(terms.M))

    @staticmethod
    def friction(fr, v, frictionless: bool):
        """f_i(v_i) (3) for every robot (p, n) from Friction leaves (p, n), or None when the
        team is statically frictionless (its f is then left out, not evaluated as zeros)."""
        if frictionless:
            return None
        return friction_torque(fr, v)

    @staticmethod
    def friction_slope(fr, v, frictionless: bool):
        """df_i/dv_i, the diagonal friction Jacobian (p, n), or None when frictionless."""
        if frictionless:
            return None
        return friction_slope(fr, v)

    # -------------------------------------------------------------------------- coupling
    @staticmethod
    def cdiff(c, x):
        """sum_{j != i} K_ij (x_i - x_j) for every i: (p, n)."""
        return coupling_difference(c.K, x)

    @staticmethod
    def coupled_solve(c, y):
        """x with M_c x = y (Lemma 2), per joint, with M_c^-1 factored once per gain set."""
        return solve_coupled(c.M_c_inv, y)

    @staticmethod
    def full_state_solve(c, plant_terms, model_terms, b):
        """q_ddot of the full-state loop (see :func:`_joint_solve`)."""
        return _joint_solve(c.K, plant_terms.M, model_terms.M, b)

    # ---------------------------------------------------------------------- observations
    @staticmethod
    def sumsq_rows(x):
        """sum_k x_ik^2 for every row i: (p,)."""
        return jnp.sum(x * x, axis=-1)

    @staticmethod
    def absmax_rows(x):
        """max_k |x_ik| for every row i: (p,)."""
        return jnp.max(jnp.abs(x), axis=-1)

    @staticmethod
    def sumsq_blocks(*blocks):
        """sum over all components of every block of its square: ()."""
        return sum(jnp.sum(b * b) for b in blocks)

    @staticmethod
    def rows(x, pairs):
        """The differences x_i - x_j for the listed pairs (i, j): (P, n)."""
        return jnp.stack([x[i] - x[j] for i, j in pairs]) if pairs else jnp.zeros((0,) + x.shape[1:], x.dtype)


class Component:
    """Component backend: tiles of 0-d arrays, unrolled contractions in a fixed order."""

    name = "component"

    # ---------------------------------------------------------------------- conversion
    @staticmethod
    def tile(x):
        """Nested lists (or a jnp array of static shape, or a 0-d value) -> a tile."""
        if not isinstance(x, (list, tuple)):
            x = jnp.asarray(x)
            if x.ndim == 0:
                out = np.empty((), dtype=object)
                out[()] = x
                return out
            x = split(x)
        shape = []
        probe = x
        while isinstance(probe, (list, tuple)):
            shape.append(len(probe))
            probe = probe[0] if len(probe) else None
        out = np.empty(tuple(shape), dtype=object)
        for idx in np.ndindex(*shape):
            v = x
            for i in idx:
                v = v[i]
            out[idx] = v
        return out

    @staticmethod
    def untile(a):
        """A tile -> nested lists of 0-d arrays (a 0-d tile -> its element)."""
        if isinstance(a, np.ndarray):
            return a.tolist() if a.ndim else a[()]
        return a

    @staticmethod
    def stack_rows(x):
        """A (p,) tile as a (p,) jnp array."""
        return jnp.stack(list(x))

    @staticmethod
    def pack(a):
        """How a context leaf is stored: split into nested lists of 0-d arrays ONCE per run,
        outside the time loop, so a field evaluation does no indexing of its own."""
        return split(a)

    @staticmethod
    def coupling_sums(K):
        """Kbar_il = sum_{j != i} K_ijl from the split K (p x p x n lists), summed j in order."""
        p, n = len(K), len(K[0][0])
        return [[_fixed_sum(K[i][j][l] for j in range(p) if j != i) if p > 1 else 0.0 * K[i][i][l]
                 for l in range(n)] for i in range(p)]

    @staticmethod
    def view(x):
        """A stored (split) context leaf as a tile (Python restructuring only)."""
        return Component.tile(x)

    @staticmethod
    def state_in(Y):
        """The kernel state (q, q_dot, q_hat, v_hat) of p x n lists -> four (p, n) tiles."""
        return tuple(Component.tile(b) for b in Y)

    @staticmethod
    def from_array(a):
        """A (p, n) jnp array -> a tile (split into its 0-d components)."""
        return Component.tile(split(a))

    @staticmethod
    def to_array(x):
        """A tile (or untiled nested lists) -> the (p, n) jnp array of its components."""
        return stack(Component.untile(x))

    @staticmethod
    def loop_state(y):
        """A State -> the state the time loop carries: (q, q_dot, q_hat, v_hat) of p x n
        lists of 0-d arrays."""
        return (split(y.q), split(y.q_dot), split(y.q_hat), split(y.v_hat))

    @staticmethod
    def loop_positions(Y):
        """The joint positions q (p, n) of the loop state, as one array."""
        return stack(Y[0])

    @staticmethod
    def loop_blocks(Y):
        """The loop state's four blocks (q, q_dot, q_hat, v_hat), each p x n lists."""
        return Y

    @staticmethod
    def state_out(q, q_dot, q_hat, v_hat):
        return tuple(Component.untile(b) for b in (q, q_dot, q_hat, v_hat))

    @staticmethod
    def desired(trajectory, t):
        return tuple(Component.tile(a) for a in trajectory.evaluate(t))

    scalar = tile

    broadcast_to = staticmethod(np.broadcast_to)

    # ------------------------------------------------------------------- elementwise maths
    sin = staticmethod(np.frompyfunc(jnp.sin, 1, 1))

    @staticmethod
    def sqrt(x):
        return jnp.sqrt(x)

    # --------------------------------------------------------------------- robots' terms
    @staticmethod
    def terms(team, q):
        """Per-robot Terms at q ((p, n) tile), each robot's model on its own q_i. A model may
        provide ``terms_lists(q_list) -> (M, Gamma, g)`` in list form, with Python 0.0 for
        structural zeros of Gamma (skipped in the contractions); otherwise its array ``terms``
        are split."""
        out = []
        for i in range(q.shape[0]):
            robot = _robot(team.robot, i)
            qi = list(q[i])
            if hasattr(robot, "terms_lists"):
                M, Gamma, g = robot.terms_lists(qi)
            else:
                t = robot.terms(jnp.stack(qi))
                M, Gamma, g = split(t.M), split(t.Gamma), split(t.g)
            out.append(Terms(Component.tile(M), Gamma, Component.tile(g)))
        return out

    @staticmethod
    def mass(terms):
        """M_i(q_i) of every robot as one (p, n, n) tile."""
        return _per_robot(terms, "M")

    @staticmethod
    def gravity(terms):
        """g_i(q_i) of every robot as one (p, n) tile."""
        return _per_robot(terms, "g")

    @staticmethod
    def _coriolis1(T: Terms, x, y):
        """C(q, x) y [k] = sum_j (sum_l Gamma[k][j][l] x_l) y_j, one robot; zero Gamma skipped."""
        n = len(x)
        out = np.empty((n,), dtype=object)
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
            out[k] = acc if acc is not None else 0.0 * x[0]
        return out

    @staticmethod
    def coriolis(terms, x, y):
        out = np.empty(x.shape, dtype=object)
        for i, T in enumerate(terms):
            out[i] = Component._coriolis1(T, x[i], y[i])
        return out

    @staticmethod
    def matvec(M, x):
        p, n = x.shape
        out = np.empty((p, n), dtype=object)
        for i in range(p):
            for k in range(n):
                out[i, k] = _fixed_sum(M[i, k, j] * x[i, j] for j in range(n))
        return out

    @staticmethod
    def solve(terms, b):
        out = np.empty(b.shape, dtype=object)
        for i, T in enumerate(terms):
            out[i] = Component.tile(unrolled_spd_solve(T.M, list(b[i])))
        return out

    @staticmethod
    def solve_shifted(terms, D, b):
        out = np.empty(b.shape, dtype=object)
        n = b.shape[1]
        for i, T in enumerate(terms):
            M = [[T.M[k][j] + D[i, k] if j == k else T.M[k][j] for j in range(n)]
                 for k in range(n)]
            out[i] = Component.tile(unrolled_spd_solve(M, list(b[i])))
        return out

    @staticmethod
    def inertia_ok(terms):
        ok = _inertia_ok1(terms[0].M)
        for T in terms[1:]:
            ok = ok & _inertia_ok1(T.M)
        return ok

    @staticmethod
    def friction(fr, v, frictionless: bool):
        """f(v) (3) per robot and joint from the context's friction tiles, or None."""
        if frictionless:
            return None
        return friction_torque(fr, v, tanh=_tile_tanh)

    @staticmethod
    def friction_slope(fr, v, frictionless: bool):
        if frictionless:
            return None
        return friction_slope(fr, v, tanh=_tile_tanh)

    # -------------------------------------------------------------------------- coupling
    @staticmethod
    def cdiff(c, x):
        """Kbar_i x_i - sum_j K_ij x_j per joint (sums over j in order)."""
        p, n = x.shape
        out = np.empty((p, n), dtype=object)
        for i in range(p):
            for l in range(n):
                out[i, l] = c.Kbar[i, l] * x[i, l] - _fixed_sum(c.K[i, j, l] * x[j, l]
                                                               for j in range(p))
        return out

    @staticmethod
    def coupled_solve(c, y):
        p, n = y.shape
        out = np.empty((p, n), dtype=object)
        for i in range(p):
            for l in range(n):
                out[i, l] = _fixed_sum(c.M_c_inv[l, i, j] * y[j, l] for j in range(p))
        return out

    @staticmethod
    def full_state_solve(c, plant_terms, model_terms, b):
        """The joint (p n) system has no structure to unroll profitably: it is assembled and
        solved as arrays (LU, :func:`_joint_solve`) and split back."""
        arr = lambda t: stack(t.tolist())
        return Component.tile(_joint_solve(arr(c.K), arr(Component.mass(plant_terms)),
                                           arr(Component.mass(model_terms)), arr(b)))

    # ---------------------------------------------------------------------- observations
    @staticmethod
    def sumsq_rows(x):
        out = np.empty((x.shape[0],), dtype=object)
        for i in range(x.shape[0]):
            out[i] = _fixed_sum(v * v for v in x[i])
        return out

    @staticmethod
    def absmax_rows(x):
        out = np.empty((x.shape[0],), dtype=object)
        for i in range(x.shape[0]):
            m = jnp.abs(x[i, 0])
            for k in range(1, x.shape[1]):
                m = jnp.maximum(m, jnp.abs(x[i, k]))
            out[i] = m
        return out

    @staticmethod
    def sumsq_blocks(*blocks):
        """One running sum, component by component, the blocks' squares interleaved:
        0.0 + a_00^2 + b_00^2 + ... + a_01^2 + ... (the order the kernel has always used)."""
        total = 0.0
        for idx in np.ndindex(*blocks[0].shape):
            for b in blocks:
                total = total + b[idx] * b[idx]
        return total

    @staticmethod
    def rows(x, pairs):
        out = np.empty((len(pairs), x.shape[1]), dtype=object)
        for r, (i, j) in enumerate(pairs):
            out[r] = x[i] - x[j]
        return out


_tile_tanh = np.frompyfunc(jnp.tanh, 1, 1)


def _per_robot(terms, name: str):
    """The per-robot tiles ``getattr(T, name)`` of a list of Terms stacked into one tile."""
    first = getattr(terms[0], name)
    out = np.empty((len(terms),) + first.shape, dtype=object)
    for i, T in enumerate(terms):
        out[i] = getattr(T, name)
    return out


def _joint_solve(K, M_plant, M_model, b):
    """q_ddot of the full-state loop: M_i q_ddot_i + M^_i (L q_ddot)_i = b_i for all i, one
    (p n) x (p n) linear system; (L x)_i = sum_j K_ij (x_i - x_j) (docs/equations.md).
    K (p, p, n); M_plant, M_model (p, n, n); b (p, n)."""
    p, n = b.shape
    eye_p = jnp.eye(p, dtype=K.dtype)
    L = eye_p[:, :, None] * jnp.sum(K, axis=1)[:, None, :] - K
    A = (eye_p[:, None, :, None] * M_plant[:, :, None, :]
         + M_model[:, :, None, :] * L[:, None, :, :])          # (p, n, p, n)
    return jnp.linalg.solve(A.reshape(p * n, p * n), b.reshape(p * n)).reshape(p, n)


def _inertia_ok1(M):
    """As _linalg.inertia_ok on an (n, n) tile: finite, positive trace and det(M) above
    SINGULAR_RTOL (trace/n)^n; det in closed form for n = 2, else from unrolled LDL^T pivots."""
    n = M.shape[0]
    tr = _fixed_sum(M[k, k] for k in range(n)) / n
    finite = jnp.all(jnp.isfinite(jnp.stack([M[a, b] for a in range(n) for b in range(n)])))
    if n == 1:
        return finite & (tr > 0)
    if n == 2:
        det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    else:
        Lm = [[None] * n for _ in range(n)]
        d = [None] * n
        for j in range(n):
            d[j] = M[j, j] - _fixed_sum(Lm[j][k] * Lm[j][k] * d[k] for k in range(j))
            for i in range(j + 1, n):
                Lm[i][j] = (M[i, j] - _fixed_sum(Lm[i][k] * Lm[j][k] * d[k] for k in range(j))) / d[j]
        det = d[0]
        for j in range(1, n):
            det = det * d[j]
    return finite & (tr > 0) & (det > SINGULAR_RTOL * tr**n)


ARRAY = Array()
COMPONENT = Component()
