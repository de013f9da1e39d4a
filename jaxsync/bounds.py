"""Theorem 3 bounds: model constants, the Section V gain tuning, the optimal eta0 and a margin.

Three layers (THEORY §2, §5, §6, §10):

1. **Model constants** of one robot, from the model alone, over a joint range (default the whole
   torus [-pi, pi]^n): M_m, M_M (extreme eigenvalues of M(q), P1), C_M (max over q and unit x of
   ||C(q, x)||_2, P3) and M_pM (sup of ||Mdot(q, qdot)||_2 over ||qdot|| <= V_M, P4, with
   Mdot = C + C^T). :func:`model_constants` finds them by dense vectorised sampling (scrambled
   Sobol points in q, quasi-random unit directions) refined by L-BFGS-B from the best samples;
   every figure is an *attained* value (a lower estimate of a sup, an upper estimate of an inf,
   no certificate), and :attr:`ModelConstants.method` records how it was obtained.
   :func:`closed_form_pelican_constants` gives the Pelican values of THEORY §10 exactly.

2. **Section V tuning** (numpy/scipy, host side): mu1* of (43), mu2* of (44) at the chosen mu1,
   the PD term of (25), each maximised over robots; the least-conservative eta0 (THEORY §6) and
   the global optimum over (mu1, eta0).

3. **Theorem 3 margin** (:func:`theorem3_margin`): a pure-jnp, jit/vmap/grad-able signed margin
   for one gain set, with a fixed eta0 or the best eta0 (closed form candidates plus a
   fixed-iteration golden section; no scipy).

Variants (THEORY §5.1, §5.3 and pitfall 9), selected by ``variant``:

* ``"printed"``: (39)-(41), (43), (44) and the PD term of (25) exactly as printed.
* ``"corrected"``: the printed M_v entries with the dimensionally consistent PD term
  mu2_PD = (eta0^2 - M_m X)/M_m^2, X = eta0 mu1 + 2 V_M C_M (mu1 + eta0/M_m).
* ``"sign_safe"``: the conservative signs of §5.3 GAP 1,
  M12 = -1/2 [K_d + V_M C_M + 2 V_M sum_j K_ij (M_{i,M} C_{j,M}/M_{j,m} + C_{i,M})],
  M22 = M_m mu1 - 2 eta0 - M_pM/2 - 2 V_M C_M, M33 = eta0 (mu2 - 2 mu1 V_M C_M/M_m),
  plus the corrected PD term. A heuristic, not derived from the thesis.

Coupling gains K: (p, p) scalars or (p, p, n) per-joint diagonal entries of K_ij; a (p, p, n)
array is reduced to ``max`` over joints, i.e. the induced 2-norm ||K_ij|| of the diagonal matrix,
which is how a norm bound of sum_j K_ij(...) would enter (39). The diagonal K_ii is ignored.

Everything is a sufficient condition of a proof *sketch* (THEORY §5.3): useful as a reference
line on a heatmap, useless as a test oracle for simulated behaviour.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .codes import THM3_VARIANTS as VARIANTS
from .runtime import json_float as _f
from .types import pytree_dataclass

__all__ = [
    "VARIANTS", "BINDING_NAMES", "BIND_KP", "BIND_KD", "BIND_ETA0", "BIND_MU1", "BIND_MU2",
    "BIND_PD",
    "ModelConstants", "BoundConstants", "model_constants", "team_model_constants",
    "closed_form_pelican_constants",
    "coupling_matrix", "mv_matrix", "mu1_inf", "mu1_star", "mu2_star", "pd_term", "eta0_max",
    "optimal_eta0", "global_optimum", "tune_gains",
    "theorem3_requirements", "theorem3_margin", "relative_margin",
    "bounds_report", "format_bounds_table",
]

#: Binding-condition codes returned by :func:`theorem3_margin` (index into BINDING_NAMES).
BIND_KP = 0     #: (23) K_p,i > 0
BIND_KD = 1     #: (23) K_d,i > 0 (also (42))
BIND_ETA0 = 2   #: (23) eta0 > 0 (fixed eta0 only)
BIND_MU1 = 3    #: (24) mu1 > max_i mu1*_i   ((43); with the best eta0: mu1 > max_i mu1_inf,i)
BIND_MU2 = 4    #: (25) mu2 > max_i mu2*_i   ((44))
BIND_PD = 5     #: (25) mu2 > max_i mu2_PD,i (the PD term, printed or corrected)
BINDING_NAMES = ("K_p > 0", "K_d > 0", "eta0 > 0", "mu1 > mu1*", "mu2 > mu2*", "mu2 > PD term")

#: Defaults of the Section V procedure (THEORY §6 step 5 suggests a x1.1-2 margin on mu1*).
DEFAULT_ETA0 = 0.02
DEFAULT_MU1_FACTOR = 2.0
#: Golden-section iterations for the best eta0 inside the jitted margin: 0.618^60 ~ 3e-13 of the
#: feasible interval, below float64 resolution of the (quadratic) minimum value.
DEFAULT_GOLDEN_ITERS = 60
#: Relative x-tolerance of the host-side bounded scalar minimisations (scipy 'bounded').
_XATOL_REL = 1e-12


def _check_variant(variant):
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")


# =================================================================================================
# 1. Model constants
# =================================================================================================

@dataclass(frozen=True)
class ModelConstants:
    """Bound constants of ONE robot (THEORY §2 P1-P4), plain Python floats.

    M_m, M_M: min / max eigenvalue of M(q) over the joint range [kg m^2].
    C_M: max over q and unit x of ||C(q, x)||_2 [kg m^2] (so ||C(q,x)y|| <= C_M ||x|| ||y||).
    M_pM: sup of ||Mdot(q, qdot)||_2 over the range and ||qdot|| <= V_M [kg m^2/s].
    V_M: the velocity bound (22) used for M_pM [rad/s].
    method: how each figure was obtained (JSON-serialisable), keyed by the field names, plus
    settings and the arg-extrema.
    """

    M_m: float
    M_M: float
    C_M: float
    M_pM: float
    V_M: float
    method: dict = field(default_factory=dict, compare=False, hash=False)

    def to_dict(self) -> dict:
        return {"M_m": self.M_m, "M_M": self.M_M, "C_M": self.C_M, "M_pM": self.M_pM,
                "V_M": self.V_M, "method": self.method}


@pytree_dataclass
class BoundConstants:
    """Theorem 3 constants of a team as arrays: M_m, M_M, C_M, M_pM (p,), V_M () (common)."""

    M_m: Any
    M_M: Any
    C_M: Any
    M_pM: Any
    V_M: Any

    @classmethod
    def from_model_constants(cls, constants: Sequence[ModelConstants], dtype=None,
                             xp=jnp) -> "BoundConstants":
        """Stack per-robot :class:`ModelConstants`. V_M must agree (one common q_d, (22))."""
        constants = list(constants)
        if not constants:
            raise ValueError("need at least one ModelConstants")
        vms = [c.V_M for c in constants]
        if max(vms) - min(vms) > 1e-12 * max(1.0, max(vms)):
            raise ValueError(f"robots were given different V_M {vms}; V_M is common (22)")
        arr = (lambda v: xp.asarray(v, dtype=dtype))
        return cls(M_m=arr([c.M_m for c in constants]), M_M=arr([c.M_M for c in constants]),
                   C_M=arr([c.C_M for c in constants]), M_pM=arr([c.M_pM for c in constants]),
                   V_M=arr(vms[0]))

    @property
    def p(self) -> int:
        return int(np.shape(self.M_m)[0])


def _as_numpy_constants(constants) -> BoundConstants:
    """ModelConstants | sequence of them | BoundConstants -> BoundConstants of float64 numpy."""
    if isinstance(constants, ModelConstants):
        constants = [constants]
    if isinstance(constants, BoundConstants):
        f = lambda v: np.atleast_1d(np.asarray(v, dtype=np.float64))  # noqa: E731
        return BoundConstants(M_m=f(constants.M_m), M_M=f(constants.M_M), C_M=f(constants.C_M),
                              M_pM=f(constants.M_pM),
                              V_M=np.asarray(constants.V_M, dtype=np.float64))
    return BoundConstants.from_model_constants(constants, dtype=np.float64, xp=np)


def _normalise_q_range(q_range, n):
    """None -> [-pi, pi]^n; (lo, hi) scalars or (n,) arrays; or an (n, 2) array of pairs."""
    if q_range is None:
        lo, hi = np.full(n, -np.pi), np.full(n, np.pi)
    else:
        arr = np.asarray(q_range, dtype=np.float64)
        if arr.shape == (n, 2):
            lo, hi = arr[:, 0], arr[:, 1]
        elif arr.shape[0] == 2 and arr.ndim <= 2:
            lo, hi = np.broadcast_to(arr[0], (n,)).copy(), np.broadcast_to(arr[1], (n,)).copy()
        else:
            raise ValueError(f"q_range must be (lo, hi) or an ({n}, 2) array, got shape "
                             f"{arr.shape}")
    if np.any(hi < lo):
        raise ValueError("q_range: every lower limit must be <= the upper limit")
    return lo, hi


def _unit_directions(n, count, seed):
    """Quasi-uniform unit vectors in R^n. Only a half-sphere is needed: every quantity sampled
    along x is invariant under x -> -x (norms of matrices linear in x)."""
    if n == 1:
        return np.ones((1, 1))
    if n == 2:
        phi = (np.arange(count) + 0.5) * (np.pi / count)
        return np.stack([np.cos(phi), np.sin(phi)], axis=1)
    from scipy.stats import norm, qmc
    u = qmc.Sobol(d=n, scramble=True, seed=seed + 1).random(count)
    g = norm.ppf(np.clip(u, 1e-12, 1 - 1e-12))
    return g / np.linalg.norm(g, axis=1, keepdims=True)


def _quasi_random_q(lo, hi, count, seed):
    from scipy.stats import qmc
    sob = qmc.Sobol(d=lo.shape[0], scramble=True, seed=seed)
    m = int(math.log2(count))
    u = sob.random_base2(m) if 2**m == count else sob.random(count)
    return lo + (hi - lo) * u


def _sym_eig_extremes(S):
    """(lambda_min, lambda_max) of symmetric (..., n, n) matrices; closed form for n <= 2
    (batched LAPACK calls on many tiny matrices are slow on CPU)."""
    n = S.shape[-1]
    if n == 1:
        return S[..., 0, 0], S[..., 0, 0]
    if n == 2:
        a, b, d = S[..., 0, 0], 0.5 * (S[..., 0, 1] + S[..., 1, 0]), S[..., 1, 1]
        m, r = 0.5 * (a + d), jnp.sqrt(0.25 * (a - d) ** 2 + b**2)
        return m - r, m + r
    ev = jnp.linalg.eigvalsh(S)
    return ev[..., 0], ev[..., -1]


def _sample_chunk(robot, Q, D):
    """Per q in Q (N, n): eigen-extremes of M, and max over directions D (d, n) of ||C(q,x)||_2
    and ||C + C^T||_2, with the argmax direction index."""
    terms = jax.vmap(robot.terms)(Q)
    e_lo, e_hi = _sym_eig_extremes(terms.M)                              # (N,)
    C = jnp.einsum("qkjl,dl->qdkj", terms.Gamma, D)                      # (N, d, n, n)
    sC = jnp.sqrt(jnp.maximum(_sym_eig_extremes(jnp.swapaxes(C, -1, -2) @ C)[1], 0.0))
    m_lo, m_hi = _sym_eig_extremes(C + jnp.swapaxes(C, -1, -2))
    sMd = jnp.maximum(jnp.abs(m_lo), jnp.abs(m_hi))
    return (e_lo, e_hi, jnp.max(sC, axis=1), jnp.argmax(sC, axis=1),
            jnp.max(sMd, axis=1), jnp.argmax(sMd, axis=1))


_sample_chunk_jit = jax.jit(_sample_chunk)


def _refine_objective(robot, v, mode):
    """One smooth objective (to MINIMISE) for all four figures, so a single compiled program
    serves the whole refinement; ``mode`` is a traced one-hot (4,) selecting the figure.

    v = [q, x, y, z] (4n,). Figures, as smooth reformulations of the extreme values:
      0: y^T M y / y^T y (min -> M_m);  1: -y^T M y / y^T y (max -> M_M);
      2: -z^T C(q,x) y / (|x||y||z|): max over unit y, z of z^T C y is ||C||_2 (C_M);
      3: -y^T (C + C^T) y / (|x| y^T y): Mdot = C + C^T is symmetric, and x -> -x flips its
         sign, so the max is max ||Mdot||_2 over unit x (M_pM / V_M).
    aux: M(q), C(q, x/|x|) and the exact figures (lambda_min, lambda_max, ||C||_2, ||Mdot||_2).
    """
    n = v.shape[0] // 4
    q, x, y, z = v[:n], v[n:2 * n], v[2 * n:3 * n], v[3 * n:]
    M = robot.mass_matrix(q)
    nx = jnp.linalg.norm(x)
    C = robot.coriolis(q, x / nx)
    ray = y @ M @ y / (y @ y)
    tri = (z @ C @ y) / (jnp.linalg.norm(y) * jnp.linalg.norm(z))
    md = 2.0 * (y @ C @ y) / (y @ y)
    val = mode[0] * ray - mode[1] * ray - mode[2] * tri - mode[3] * md
    ev = jnp.linalg.eigvalsh(jax.lax.stop_gradient(M))
    Cs = jax.lax.stop_gradient(C)
    eMd = jnp.linalg.eigvalsh(Cs + Cs.T)
    sC = jnp.sqrt(jnp.maximum(jnp.linalg.eigvalsh(Cs.T @ Cs)[-1], 0.0))
    exact = jnp.stack([ev[0], ev[-1], sC, jnp.max(jnp.abs(eMd))])
    return val, (M, C, exact)


_refine_vg = jax.jit(jax.value_and_grad(_refine_objective, argnums=1, has_aux=True))


def _lbfgsb(robot, v0, mode, bounds, maxiter):
    from scipy.optimize import minimize
    modej = jnp.asarray(mode, dtype=jnp.asarray(0.0).dtype)

    def fun(v):
        (val, _), g = _refine_vg(robot, jnp.asarray(v), modej)
        return float(val), np.asarray(g, dtype=np.float64)

    res = minimize(fun, np.asarray(v0, dtype=np.float64), jac=True, method="L-BFGS-B",
                   bounds=bounds, options={"maxiter": maxiter, "ftol": 1e-15, "gtol": 1e-12})
    (_, (_, _, exact)), _ = _refine_vg(robot, jnp.asarray(res.x), modej)
    return res.x, int(res.nit), np.asarray(exact, dtype=np.float64)


def _aux_at(robot, q, x):
    n = q.shape[0]
    v = jnp.concatenate([jnp.asarray(q), jnp.asarray(x), jnp.ones(n), jnp.ones(n)])
    (_, (M, C, _)), _ = _refine_vg(robot, v, jnp.zeros(4, dtype=v.dtype))
    return np.asarray(M), np.asarray(C)


def model_constants(robot, V_M: float, q_range=None, *, n_q: int = 4096, n_dirs: int = 256,
                    n_starts: int = 8, refine: bool = True, maxiter: int = 200,
                    seed: int = 0) -> ModelConstants:
    """Model constants M_m, M_M, C_M, M_pM of ONE robot over ``q_range`` (THEORY §2, §6 step 1).

    robot: a :class:`~jaxsync.robots.RobotModel` (one robot, not a stacked team).
    V_M: velocity bound (22) [rad/s], e.g. from :func:`jaxsync.trajectory.velocity_bound`.
    q_range: None (the torus [-pi, pi]^n), (lo, hi) or an (n, 2) array [rad].
    n_q: scrambled-Sobol samples of q; n_dirs: unit directions x (half-sphere);
    n_starts: L-BFGS-B refinements from the best samples of each figure (``refine=False`` skips).

    Method: jit+vmap over the n_q x n_dirs grid gives, per q, the eigen-extremes of M(q) and the
    max over directions of ||C(q,x)||_2 and ||C(q,x) + C(q,x)^T||_2. The best ``n_starts``
    samples of each figure start an L-BFGS-B run (q within the box, other variables free) on a
    smooth reformulation: Rayleigh quotients y^T M y / y^T y; z^T C(q,x) y / (|x||y||z|) for C_M;
    y^T (C + C^T)(q,x) y / (|x| y^T y) for Mdot. The reported value is the best attained one,
    recomputed exactly (eigvalsh / 2-norm) at the optimiser's point. M_pM = V_M * that maximum,
    because Mdot is linear in qdot.
    """
    t0 = time.perf_counter()
    n = int(robot.n)
    lo, hi = _normalise_q_range(q_range, n)
    Q = _quasi_random_q(lo, hi, n_q, seed)
    D = _unit_directions(n, n_dirs, seed)
    dt = jnp.asarray(0.0).dtype
    Qj, Dj = jnp.asarray(Q, dtype=dt), jnp.asarray(D, dtype=dt)
    # Chunk q so the (chunk, d, n, n) Coriolis batch stays ~ 2^22 numbers.
    chunk = max(1, min(n_q, (1 << 22) // max(1, D.shape[0] * n * n)))
    outs = []
    for s in range(0, n_q, chunk):
        Qc = Qj[s:s + chunk]
        pad = chunk - Qc.shape[0]
        if pad:
            Qc = jnp.concatenate([Qc, jnp.broadcast_to(Qc[-1:], (pad, n))])
        o = _sample_chunk_jit(robot, Qc, Dj)
        outs.append([np.asarray(a)[:chunk - pad] for a in o])
    ev_min, ev_max, sC, iC, sMd, iMd = [np.concatenate(a) for a in zip(*outs)]

    samp = dict(M_m=float(ev_min.min()), M_M=float(ev_max.max()), C_M=float(sC.max()),
                Md=float(sMd.max()))
    best = dict(M_m=(samp["M_m"], Q[np.argmin(ev_min)], None),
                M_M=(samp["M_M"], Q[np.argmax(ev_max)], None),
                C_M=(samp["C_M"], Q[np.argmax(sC)], D[iC[np.argmax(sC)]]),
                Md=(samp["Md"], Q[np.argmax(sMd)], D[iMd[np.argmax(sMd)]]))
    grid = f"{n_q} Sobol q x {D.shape[0]} unit dirs"
    how = {k: f"sampled {n_q} Sobol q" for k in ("M_m", "M_M")}
    how.update({k: f"sampled {grid}" for k in ("C_M", "M_pM")})

    if refine and n_starts > 0:
        qb = list(zip(lo.tolist(), hi.tolist()))
        free = [(None, None)] * (3 * n)
        k = min(n_starts, n_q)
        ones = np.ones(n)
        nits = {}
        plan = (("M_m", np.argsort(ev_min)[:k], 0), ("M_M", np.argsort(-ev_max)[:k], 1),
                ("C_M", np.argsort(-sC)[:k], 2), ("Md", np.argsort(-sMd)[:k], 3))
        for key, order, m in plan:
            its = []
            mode = np.eye(4)[m]
            for i in order:
                if m < 2:
                    M, _ = _aux_at(robot, Q[i], ones)
                    w, V = np.linalg.eigh(M)
                    v0 = np.concatenate([Q[i], ones, V[:, 0] if m == 0 else V[:, -1], ones])
                else:
                    x0 = D[(iC if m == 2 else iMd)[i]]
                    _, C = _aux_at(robot, Q[i], x0)
                    if m == 2:
                        U, S, Vt = np.linalg.svd(C)
                        v0 = np.concatenate([Q[i], x0, Vt[0], U[:, 0]])
                    else:
                        w, V = np.linalg.eigh(C + C.T)
                        j = int(np.argmax(np.abs(w)))
                        # Make the extreme eigenvalue positive (Mdot is odd in x).
                        v0 = np.concatenate([Q[i], x0 if w[j] >= 0 else -x0, V[:, j], ones])
                v, it, ex = _lbfgsb(robot, v0, mode, qb + free, maxiter)
                its.append(it)
                if not np.all(np.isfinite(ex)):
                    continue
                val = float(ex[m])
                x_ = v[n:2 * n] / np.linalg.norm(v[n:2 * n]) if m >= 2 else None
                if (m == 0 and val < best[key][0]) or (m > 0 and val > best[key][0]):
                    best[key] = (val, v[:n], x_)
            nits[key] = its
        for key in ("M_m", "M_M", "C_M", "Md"):
            name = "M_pM" if key == "Md" else key
            how[name] += (f", refined by L-BFGS-B from best {k} "
                          f"(iterations {min(nits[key])}-{max(nits[key])})")
    how["M_pM"] += "; times V_M (Mdot = C + C^T is linear in qdot)"
    Md = best["Md"][0]
    method = {
        **how,
        "note": "attained values (estimates from inside; no certificate)",
        "q_range": [[float(a), float(b)] for a, b in zip(lo, hi)],
        "sampled": {"M_m": samp["M_m"], "M_M": samp["M_M"], "C_M": samp["C_M"],
                    "M_pM": samp["Md"] * float(V_M)},
        "argext": {"M_m": {"q": np.asarray(best["M_m"][1]).tolist()},
                   "M_M": {"q": np.asarray(best["M_M"][1]).tolist()},
                   "C_M": {"q": np.asarray(best["C_M"][1]).tolist(),
                           "x": np.asarray(best["C_M"][2]).tolist()},
                   "M_pM": {"q": np.asarray(best["Md"][1]).tolist(),
                            "qdot_dir": np.asarray(best["Md"][2]).tolist()}},
        "seconds": round(time.perf_counter() - t0, 3),
        "robot": type(robot).__name__,
    }
    return ModelConstants(M_m=best["M_m"][0], M_M=best["M_M"][0], C_M=best["C_M"][0],
                          M_pM=float(V_M) * Md, V_M=float(V_M), method=method)


def _robot_key(robot, q_range, kw):
    leaves, treedef = jax.tree_util.tree_flatten(robot)
    return (type(robot).__name__, str(treedef),
            tuple(np.asarray(x).tobytes() for x in leaves),
            None if q_range is None else np.asarray(q_range, dtype=np.float64).tobytes(),
            tuple(sorted(kw.items())))


def team_model_constants(robots, V_M: float, q_range=None, p: int | None = None,
                         **kw) -> list[ModelConstants]:
    """One :class:`ModelConstants` per robot (robots may differ). ``robots`` is a sequence of
    single-robot models, or one stacked model (leaves with a leading axis p) together with
    ``p``. Identical robots are computed once. ``kw`` go to :func:`model_constants`."""
    if p is not None:
        robots = [jax.tree_util.tree_map(lambda x, i=i: x[i], robots) for i in range(p)]
    cache, out = {}, []
    for r in robots:
        key = _robot_key(r, q_range, kw)
        if key not in cache:
            cache[key] = model_constants(r, V_M, q_range, **kw)
        out.append(cache[key])
    return out


#: max over unit x of ||[[-x2, -(x1 + x2)], [x1, 0]]||_2 for the Pelican (THEORY §10).
_PELICAN_SIGMA = None


def _pelican_sigma() -> float:
    """sigma* = max_{|x|=1} ||A(x)||_2, A(x) = [[-x2, -(x1+x2)], [x1, 0]].

    By symmetry of the Christoffel form (C(x)y = C(y)x) the norm of the symmetric bilinear map
    equals the max of its quadratic part: sigma*^2 = max_phi |A(x)x|^2 with x = (cos phi,
    sin phi), i.e. max_a 1 + sin(a) + sin(a)^2/2 - sin(2a)/2 (a = 2 phi), a 1-D maximisation of
    an explicit trigonometric polynomial, solved to machine precision.
    """
    global _PELICAN_SIGMA
    if _PELICAN_SIGMA is None:
        from scipy.optimize import minimize_scalar
        f = lambda a: -(1.0 + math.sin(a) + 0.5 * math.sin(a) ** 2 - 0.5 * math.sin(2 * a))  # noqa
        a = np.linspace(0, 2 * np.pi, 4097)
        k = int(np.argmin([f(x) for x in a]))
        r = minimize_scalar(f, bounds=(a[k - 1], a[k + 1]), method="bounded",
                            options={"xatol": 1e-14})
        _PELICAN_SIGMA = math.sqrt(-r.fun)
    return _PELICAN_SIGMA


def _interval_extrema(lo, hi):
    """(min cos, max cos, max |sin|) over [lo, hi]."""
    if hi - lo >= 2 * np.pi:
        return -1.0, 1.0, 1.0
    pts = [lo, hi] + [k * np.pi / 2 for k in range(int(np.ceil(lo / (np.pi / 2))),
                                                   int(np.floor(hi / (np.pi / 2))) + 1)]
    c = np.cos(pts)
    return float(c.min()), float(c.max()), float(np.abs(np.sin(pts)).max())


def closed_form_pelican_constants(robot, V_M: float, q_range=None) -> ModelConstants:
    """Exact Pelican constants (THEORY §9-§10) over ``q_range`` (default the torus).

    M(q) = A + cos(q2) B is affine in c = cos q2, so lambda_min (concave in c) and lambda_max
    (convex in c) take their extremes at the ends of the c-range; C = th2 sin q2 A(qdot) gives
    C_M = sigma* th2 max|sin q2| with sigma* = 1.644490...; Mdot = th2 sin q2 qdot2
    [[-2, -1], [-1, 0]] gives M_pM = (1 + sqrt 2) th2 V_M max|sin q2|.
    """
    th1, th2, th3, _, _ = (float(t) for t in robot.theta())
    lo, hi = _normalise_q_range(q_range, 2)
    cmin, cmax, smax = _interval_extrema(float(lo[1]), float(hi[1]))

    def eig(c):
        M = np.array([[th1 + 2 * th2 * c, th3 + th2 * c], [th3 + th2 * c, th3]])
        return np.linalg.eigvalsh(M)

    e1, e2 = eig(cmin), eig(cmax)
    sig = _pelican_sigma()
    return ModelConstants(
        M_m=float(min(e1[0], e2[0])), M_M=float(max(e1[1], e2[1])), C_M=sig * th2 * smax,
        M_pM=(1.0 + math.sqrt(2.0)) * th2 * float(V_M) * smax, V_M=float(V_M),
        method={"M_m": "closed form: lambda_min of M(cos q2) at the ends of the cos q2 range",
                "M_M": "closed form: lambda_max of M(cos q2) at the ends of the cos q2 range",
                "C_M": f"closed form: {sig:.9f} theta2 max|sin q2|",
                "M_pM": "closed form: (1 + sqrt 2) theta2 V_M max|sin q2|",
                "q_range": [[float(a), float(b)] for a, b in zip(lo, hi)],
                "robot": type(robot).__name__})


# =================================================================================================
# 2. Bound formulas (shared by the numpy tuning and the jnp margin; xp = numpy or jax.numpy)
# =================================================================================================

def coupling_matrix(K, p: int, xp=np):
    """K -> (p, p) scalar coupling with a zero diagonal.

    None -> zeros; a scalar k -> k on every off-diagonal pair; (p, p) as is; (p, p, n) per-joint
    diagonal entries -> max over joints (= ||K_ij||_2 of the diagonal matrix K_ij)."""
    if K is None:
        return xp.zeros((p, p))
    K = xp.asarray(K)
    if K.ndim == 0:
        K = K * xp.ones((p, p))
    elif K.ndim == 3:
        K = xp.max(K, axis=-1)
    if K.shape != (p, p):
        raise ValueError(f"K must be scalar, (p, p) or (p, p, n) with p={p}, got {K.shape}")
    return K * (1.0 - xp.eye(p, dtype=K.dtype))


def _m12_s22_s33(c, K_d, Kc, variant, xp):
    """M12 (39) per robot and the variant-dependent terms s22 (in M22) and s33 (M33 = eta0 (mu2
    + mu1 s33)); shapes (p,)."""
    V = c.V_M
    VC = V * c.C_M
    if variant == "sign_safe":
        br = c.M_M[:, None] * c.C_M[None, :] / c.M_m[None, :] + c.C_M[:, None]
        coup = xp.sum(Kc * br, axis=1)
        M12 = -0.5 * (K_d + VC + 2.0 * V * coup)
        return M12, -2.0 * VC, -2.0 * VC / c.M_m
    br = c.M_m[:, None] * c.C_M[None, :] / c.M_m[None, :] - c.C_M[:, None]
    coup = xp.sum(Kc * br, axis=1)
    M12 = -0.5 * (K_d - VC + 2.0 * V * coup)
    return M12, 2.0 * VC, 2.0 * VC / c.M_M


def _c0(c, mu1, s22):
    """c0 = M22 + 2 eta0 = M_m mu1 - M_pM/2 + s22 (THEORY §6)."""
    return c.M_m * mu1 - 0.5 * c.M_pM + s22


def _mu1_star(c, K_d, M12, s22, eta0):
    return (M12**2 / K_d + 2.0 * eta0 + 0.5 * c.M_pM - s22) / c.M_m


def _mu2_star(K_d, M12, s33, c0, mu1, eta0):
    M22 = c0 - 2.0 * eta0
    D2 = K_d * M22 - M12**2
    return mu1**2 * M12**2 * M22 / (eta0 * D2) - mu1 * s33, D2


def _pd(c, mu1, eta0, variant):
    X = eta0 * mu1 + 2.0 * c.V_M * c.C_M * (mu1 + eta0 / c.M_m)
    if variant == "printed":
        return (eta0**2 - X) / c.M_m**2
    return (eta0**2 - c.M_m * X) / c.M_m**2


def _eta0_closed(K_d, M12, c0, xp):
    """Per-robot eta0*(mu1) = (c0 - b sqrt(c0/K))/2 and the feasible end eta_max (THEORY §6)."""
    b = xp.abs(M12)
    c0p = xp.maximum(c0, 0.0)
    return 0.5 * (c0p - b * xp.sqrt(c0p / K_d)), 0.5 * (c0 - M12**2 / K_d)


# ---- host-side (numpy / scipy) Section V procedure ----------------------------------------------

def _prep(constants, K_d, K, variant):
    _check_variant(variant)
    c = _as_numpy_constants(constants)
    p = c.p
    K_d = np.broadcast_to(np.asarray(K_d, dtype=np.float64), (p,)).copy()
    Kc = coupling_matrix(K, p, np).astype(np.float64)
    M12, s22, s33 = _m12_s22_s33(c, K_d, Kc, variant, np)
    return c, K_d, Kc, M12, s22, s33


def mv_matrix(constants, K_d, mu1, mu2, eta0, K=None, variant="printed") -> np.ndarray:
    """M_vi of (37) for every robot, (p, 3, 3), with entries (38)-(41) of ``variant``."""
    c, K_d, Kc, M12, s22, s33 = _prep(constants, K_d, K, variant)
    M22 = _c0(c, mu1, s22) - 2.0 * eta0
    M33 = eta0 * (mu2 + mu1 * s33)
    z = np.zeros_like(M12)
    return np.stack([np.stack([K_d, M12, mu1 * M12], -1), np.stack([M12, M22, z], -1),
                     np.stack([mu1 * M12, z, M33], -1)], -2)


def mu1_star(constants, K_d, K=None, eta0=DEFAULT_ETA0, variant="printed") -> np.ndarray:
    """mu*_{1,i} of (43) per robot, (p,) [1/s]; the condition (24) is mu1 > max of these."""
    c, K_d, Kc, M12, s22, _ = _prep(constants, K_d, K, variant)
    return _mu1_star(c, K_d, M12, s22, eta0)


def mu1_inf(constants, K_d, K=None, variant="printed") -> np.ndarray:
    """mu*_{1,i} in the limit eta0 -> 0, (p,): the smallest mu1 for which some eta0 > 0 works."""
    return mu1_star(constants, K_d, K, 0.0, variant)


def mu2_star(constants, K_d, mu1, K=None, eta0=DEFAULT_ETA0, variant="printed") -> np.ndarray:
    """mu*_{2,i} of (44) at the chosen mu1, (p,) [1/s^2]; +inf where mu1 <= mu*_{1,i} (Delta2
    <= 0, no mu2 makes M_v positive definite)."""
    c, K_d, Kc, M12, s22, s33 = _prep(constants, K_d, K, variant)
    m2, D2 = _mu2_star(K_d, M12, s33, _c0(c, mu1, s22), mu1, eta0)
    return np.where((D2 > 0) & (eta0 > 0), m2, np.inf)


def pd_term(constants, mu1, eta0=DEFAULT_ETA0, variant="printed") -> np.ndarray:
    """PD term of (25) per robot, (p,) [1/s^2]: printed for ``"printed"``, corrected (THEORY
    §5.1) otherwise."""
    _check_variant(variant)
    return _pd(_as_numpy_constants(constants), mu1, eta0, variant)


def eta0_max(constants, K_d, mu1, K=None, variant="printed") -> float:
    """Upper end of the feasible eta0 interval (0, min_i eta_max,i) at mu1 (mu1 > mu1*(eta0))."""
    c, K_d, Kc, M12, s22, _ = _prep(constants, K_d, K, variant)
    _, emax = _eta0_closed(K_d, M12, _c0(c, mu1, s22), np)
    return float(np.min(emax))


def _mu2_required(c, K_d, M12, s22, s33, mu1, eta0, variant):
    """max_i max(mu2*_i, PD_i) at (mu1, eta0); +inf if infeasible. Returns (req, mu2*, pd)."""
    m2, D2 = _mu2_star(K_d, M12, s33, _c0(c, mu1, s22), mu1, eta0)
    m2 = np.where((D2 > 0) & (eta0 > 0), m2, np.inf)
    pd = _pd(c, mu1, eta0, variant)
    return float(max(np.max(m2), np.max(pd))), m2, pd


def optimal_eta0(constants, K_d, mu1, K=None, variant="printed") -> dict:
    """Least-conservative eta0 at the chosen mu1 (THEORY §6).

    Minimises F(eta0) = max_i max(mu2*_i(eta0), PD_i(eta0)) over (0, min_i eta_max,i). Each
    mu2*_i is quasi-convex with the closed-form minimiser eta0*_i = (c0 - b sqrt(c0/K))/2; F is
    evaluated at those candidates and minimised by bounded scalar minimisation (scipy, Brent),
    and the best point is returned (for identical robots the closed form is exact).

    Returns dict(eta0, mu2 (= F at eta0), method, eta0_max, candidates); eta0 = None and mu2 =
    inf when mu1 <= max_i mu1_inf,i (no feasible eta0).
    """
    from scipy.optimize import minimize_scalar
    c, K_d, Kc, M12, s22, s33 = _prep(constants, K_d, K, variant)
    c0 = _c0(c, mu1, s22)
    cand, emax = _eta0_closed(K_d, M12, c0, np)
    hi = float(np.min(emax))
    if not hi > 0:
        return dict(eta0=None, mu2=math.inf, method="infeasible: mu1 <= max mu1_inf",
                    eta0_max=hi, candidates=[])
    F = lambda e: _mu2_required(c, K_d, M12, s22, s33, mu1, e, variant)[0]  # noqa: E731
    best_e, best_f, how = None, math.inf, ""
    for e in cand:
        if 0 < e < hi:
            f = F(float(e))
            if f < best_f:
                best_e, best_f, how = float(e), f, "closed form (THEORY §6)"
    if c.p > 1 or best_e is None:
        r = minimize_scalar(F, bounds=(0.0, hi), method="bounded",
                            options={"xatol": _XATOL_REL * hi, "maxiter": 500})
        if r.fun < best_f * (1 - 1e-13):
            best_e, best_f, how = float(r.x), float(r.fun), "bounded scalar minimisation"
    return dict(eta0=best_e, mu2=best_f, method=how, eta0_max=hi,
                candidates=[float(e) for e in cand])


def global_optimum(constants, K_d, K=None, variant="printed", n_grid: int = 161) -> dict:
    """Global minimum of the mu2 requirement over (mu1, eta0) (THEORY §6 and §10).

    G(mu1) = min_eta0 F(mu1, eta0) (:func:`optimal_eta0`) on mu1 in (max_i mu1_inf,i, inf):
    a log-spaced scan of mu1 = mu1_inf (1 + 10^t), t in [-4, 3], then bounded scalar
    minimisation between the neighbours of the best grid point. Returns dict(mu1, eta0, mu2).
    """
    from scipy.optimize import minimize_scalar
    m_inf = float(np.max(mu1_inf(constants, K_d, K, variant)))
    c, K_d_, *_ = _prep(constants, K_d, K, variant)
    scale = m_inf if m_inf > 0 else float(np.max(K_d_) / np.min(c.M_m))
    base = max(m_inf, 0.0)
    ts = np.linspace(-4.0, 3.0, n_grid)
    G = lambda t: optimal_eta0(constants, K_d, base + scale * 10.0**t, K, variant)["mu2"]  # noqa
    vals = np.array([G(t) for t in ts])
    k = int(np.argmin(vals))
    lo_t, hi_t = ts[max(k - 1, 0)], ts[min(k + 1, n_grid - 1)]
    r = minimize_scalar(G, bounds=(lo_t, hi_t), method="bounded", options={"xatol": 1e-10})
    t = float(r.x) if r.fun <= vals[k] else float(ts[k])
    mu1 = base + scale * 10.0**t
    o = optimal_eta0(constants, K_d, mu1, K, variant)
    return dict(mu1=mu1, eta0=o["eta0"], mu2=o["mu2"], mu1_inf=m_inf,
                method=f"log scan of {n_grid} mu1 values + bounded minimisation; inner: "
                       f"{o['method']}")


def tune_gains(constants, K_d, K=None, variant="printed", eta0=DEFAULT_ETA0,
               mu1=None, mu1_factor=DEFAULT_MU1_FACTOR) -> dict:
    """The Section V procedure (THEORY §6 steps 5-6) at a fixed eta0.

    mu1 defaults to ``mu1_factor`` x max_i mu1*_i (THEORY §10 uses 2). Returns per-robot and
    maximal mu1_inf, mu1*, mu2*, PD terms, and the mu2 requirement with which term binds."""
    m1s = mu1_star(constants, K_d, K, eta0, variant)
    m1i = mu1_inf(constants, K_d, K, variant)
    mu1_used = float(mu1_factor * np.max(m1s)) if mu1 is None else float(mu1)
    m2s = mu2_star(constants, K_d, mu1_used, K, eta0, variant)
    pd = pd_term(constants, mu1_used, eta0, variant)
    req = max(float(np.max(m2s)), float(np.max(pd)))
    return dict(eta0=float(eta0), mu1_inf=m1i, mu1_inf_max=float(np.max(m1i)), mu1_star=m1s,
                mu1_star_max=float(np.max(m1s)), mu1=mu1_used,
                mu1_rule="given" if mu1 is not None else f"{mu1_factor:g} x max mu1*",
                mu2_star=m2s, mu2_star_max=float(np.max(m2s)), pd_term=pd,
                pd_term_max=float(np.max(pd)), mu2_required=req,
                mu2_binding="PD term" if np.max(pd) > np.max(m2s) else "mu2*")


# =================================================================================================
# 3. Jittable Theorem 3 margin
# =================================================================================================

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
    _check_variant(variant)
    c = constants
    p = c.M_m.shape[0]
    K_d = jnp.broadcast_to(jnp.asarray(K_d, dtype=c.M_m.dtype), (p,))
    Kc = coupling_matrix(K, p, jnp).astype(c.M_m.dtype)
    kd_ok = jnp.all(K_d > 0)
    K_ds = jnp.where(K_d > 0, K_d, 1.0)     # safe denominator; K_d <= 0 is reported separately
    M12, s22, s33 = _m12_s22_s33(c, K_ds, Kc, variant, jnp)
    c0 = _c0(c, mu1, s22)
    cand, emax = _eta0_closed(K_ds, M12, c0, jnp)
    hi = jnp.min(emax)

    def F(e):   # (mu2*, PD) requirements at eta0 = e, each max over robots
        M22 = c0 - 2.0 * e
        D2 = K_ds * M22 - M12**2
        ok = D2 > 0
        # Double where: the unselected branch must not produce NaN gradients (D2 -> 0).
        m2 = mu1**2 * M12**2 * M22 / (e * jnp.where(ok, D2, 1.0)) - mu1 * s33
        m2 = jnp.where(ok, m2, jnp.inf)
        return jnp.max(m2), jnp.max(_pd(c, mu1, e, variant))

    if eta0 is None:
        mu1_req = jnp.max(_mu1_star(c, K_ds, M12, s22, 0.0))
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
        mu1_req = jnp.max(_mu1_star(c, K_ds, M12, s22, es))
        feasible = kd_ok & (e_used > 0) & (mu1 > mu1_req)
        m2_req, pd_req = F(es)
    return dict(mu1_req=mu1_req, mu1_feasible=feasible,
                eta0=jnp.where(feasible | (eta0 is not None), e_used, jnp.nan),
                mu2_star_req=m2_req,
                pd_req=pd_req, mu2_req=jnp.maximum(m2_req, pd_req),
                mu1_star=_mu1_star(c, K_ds, M12, s22, jnp.where(e_used > 0, e_used, 0.0)))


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


_theorem3_margin_jit = jax.jit(theorem3_margin, static_argnames=("variant", "golden_iters"))


# =================================================================================================
# 4. Report
# =================================================================================================

def _fl(a):
    return [_f(v) for v in np.asarray(a, dtype=np.float64).ravel()]


def bounds_report(constants_list, gains=None, K=None, variant: str = "printed",
                  eta0: float = DEFAULT_ETA0, mu1_factor: float = DEFAULT_MU1_FACTOR) -> dict:
    """Plain (JSON-serialisable) report of the Theorem 3 bounds for one team.

    constants_list: per-robot :class:`ModelConstants` (or a :class:`BoundConstants`).
    gains: :class:`~jaxsync.types.Gains` or a mapping with K_d (required), and optionally K_p,
    mu1, mu2 (and K, used when ``K`` is None). Missing mu1 -> ``mu1_factor`` x max mu1*.
    Non-finite values (infeasible requirements) are reported as None.
    """
    _check_variant(variant)
    c = _as_numpy_constants(constants_list)
    p = c.p
    g = {} if gains is None else (dict(gains) if isinstance(gains, Mapping) else
                                  {k: getattr(gains, k) for k in ("K_p", "K_d", "mu1", "mu2", "K")
                                   if hasattr(gains, k)})
    if K is None:
        K = g.get("K")
    if "K_d" not in g:
        raise ValueError("gains must give K_d (the bounds depend on it)")
    K_d = np.broadcast_to(np.asarray(g["K_d"], dtype=np.float64), (p,))
    Kc = coupling_matrix(None if K is None else np.asarray(K, dtype=np.float64), p, np)
    tun = tune_gains(c, K_d, Kc, variant, eta0, g.get("mu1"), mu1_factor)
    mu1 = tun["mu1"]
    opt = optimal_eta0(c, K_d, mu1, Kc, variant)
    glob = global_optimum(c, K_d, Kc, variant)
    rep = {
        "variant": variant, "p": p, "V_M": float(c.V_M), "eta0": float(eta0),
        "K_coupling": Kc.tolist(), "K_d": K_d.tolist(),
        "constants": ([x.to_dict() for x in constants_list]
                      if not isinstance(constants_list, BoundConstants) else
                      [{"M_m": float(c.M_m[i]), "M_M": float(c.M_M[i]), "C_M": float(c.C_M[i]),
                        "M_pM": float(c.M_pM[i]), "V_M": float(c.V_M), "method": {}}
                       for i in range(p)]),
        "mu1_inf": _fl(tun["mu1_inf"]), "mu1_inf_max": _f(tun["mu1_inf_max"]),
        "mu1_star": _fl(tun["mu1_star"]), "mu1_star_max": _f(tun["mu1_star_max"]),
        "mu1": mu1, "mu1_rule": tun["mu1_rule"],
        "mu2_star": _fl(tun["mu2_star"]), "mu2_star_max": _f(tun["mu2_star_max"]),
        "pd_term": _fl(tun["pd_term"]), "pd_term_max": _f(tun["pd_term_max"]),
        "mu2_required": _f(tun["mu2_required"]), "mu2_binding": tun["mu2_binding"],
        "eta0_opt": {"eta0": _f(opt["eta0"]), "mu2": _f(opt["mu2"]), "method": opt["method"],
                     "eta0_max": _f(opt["eta0_max"])},
        "global_optimum": {"mu1": _f(glob["mu1"]), "eta0": _f(glob["eta0"]),
                           "mu2": _f(glob["mu2"]), "method": glob["method"]},
    }
    if "mu2" in g and g["mu2"] is not None:
        K_p = np.broadcast_to(np.asarray(g.get("K_p", 1.0), dtype=np.float64), (p,))
        bc = BoundConstants(M_m=jnp.asarray(c.M_m), M_M=jnp.asarray(c.M_M),
                            C_M=jnp.asarray(c.C_M), M_pM=jnp.asarray(c.M_pM),
                            V_M=jnp.asarray(c.V_M))
        gj = dict(K_p=jnp.asarray(K_p), K_d=jnp.asarray(K_d), mu1=jnp.asarray(mu1),
                  mu2=jnp.asarray(float(g["mu2"])), K=jnp.asarray(Kc))
        res = {}
        for label, e in (("fixed_eta0", jnp.asarray(float(eta0))), ("best_eta0", None)):
            m, b = _theorem3_margin_jit(bc, gj, e, variant=variant)
            res[label] = {"satisfied": bool(m > 0), "margin": float(m),
                          "log_ratio": float(2 * np.arctanh(np.clip(float(m), -1 + 1e-16,
                                                                    1 - 1e-16))),
                          "binding_code": int(b), "binding": BINDING_NAMES[int(b)]}
        lm = np.linalg.eigvalsh(mv_matrix(c, K_d, mu1, float(g["mu2"]), eta0, Kc, variant))[:, 0]
        rep["gains"] = {"K_p": K_p.tolist(), "K_d": K_d.tolist(), "mu1": mu1,
                        "mu2": float(g["mu2"])}
        rep["theorem3"] = res
        rep["lambda_min_Mv"] = _fl(lm)
    return rep


def _fmt(x, w=12):
    if x is None:
        return "-".rjust(w)
    if isinstance(x, str):
        return x.rjust(w)
    ax = abs(x)
    s = f"{x:.4g}" if (ax == 0 or 1e-3 <= ax < 1e6) else f"{x:.4e}"
    return s.rjust(w)


def format_bounds_table(report: dict) -> str:
    """Readable text rendering of :func:`bounds_report`."""
    r = report
    p = r["p"]
    lines = [f"Theorem 3 bounds  (variant: {r['variant']}, p = {p}, V_M = {r['V_M']:.6g} rad/s,"
             f" eta0 = {r['eta0']:g})", ""]
    head = "robot".ljust(8) + "".join(_fmt(h) for h in ("M_m", "M_M", "C_M", "M_pM", "K_d",
                                                        "mu1_inf", "mu1*", "mu2*", "PD term"))
    lines += [head, "-" * len(head)]
    for i in range(p):
        c = r["constants"][i]
        lines.append(f"{i}".ljust(8) + "".join(_fmt(v) for v in (
            c["M_m"], c["M_M"], c["C_M"], c["M_pM"], r["K_d"][i], r["mu1_inf"][i],
            r["mu1_star"][i], r["mu2_star"][i], r["pd_term"][i])))
    lines.append("max".ljust(8) + _fmt(None) * 5 + "".join(_fmt(v) for v in (
        r["mu1_inf_max"], r["mu1_star_max"], r["mu2_star_max"], r["pd_term_max"])))
    lines += ["",
              f"mu1 = {r['mu1']:.6g} ({r['mu1_rule']})  ->  mu2 > {_fmt(r['mu2_required'], 0)}"
              f"  (binding: {r['mu2_binding']})",
              f"optimal eta0 at this mu1: eta0* = {_fmt(r['eta0_opt']['eta0'], 0)}  ->  "
              f"mu2 > {_fmt(r['eta0_opt']['mu2'], 0)}  [{r['eta0_opt']['method']}]",
              f"global optimum: mu1 = {_fmt(r['global_optimum']['mu1'], 0)}, eta0 = "
              f"{_fmt(r['global_optimum']['eta0'], 0)}, mu2 = "
              f"{_fmt(r['global_optimum']['mu2'], 0)}"]
    if "theorem3" in r:
        g = r["gains"]
        lines += ["", f"given gains: K_p = {g['K_p']}, K_d = {g['K_d']}, mu1 = {g['mu1']:.6g}, "
                      f"mu2 = {g['mu2']:.6g}"]
        for label, t in r["theorem3"].items():
            lines.append(f"  {label:<10}: {'SATISFIED' if t['satisfied'] else 'VIOLATED':<9} "
                         f"margin = {t['margin']:+.4f} (log ratio {t['log_ratio']:+.4f}), "
                         f"binding: {t['binding']}")
        lines.append("  lambda_min(M_v) per robot: "
                     + ", ".join(_fmt(v, 0) for v in r["lambda_min_Mv"]))
    c0 = r["constants"][0].get("method", {})
    if c0:
        lines += ["", "how the constants were obtained (robot 0):"]
        lines += [f"  {k}: {c0[k]}" for k in ("M_m", "M_M", "C_M", "M_pM") if k in c0]
    return "\n".join(lines)
