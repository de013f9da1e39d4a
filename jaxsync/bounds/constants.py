"""Model constants of Theorem 3: M_m, M_M (extreme eigenvalues of M(q)), C_M (the Coriolis
bound) and M_pM (the bound on Mdot) of one robot over a joint range, found by dense
vectorised sampling refined by L-BFGS-B (attained values, no certificate), or in closed form
for the Pelican; and their stacked team form :class:`BoundConstants`. See docs/bounds.md.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..types import pytree_dataclass

__all__ = ["ModelConstants", "BoundConstants", "as_numpy_constants", "model_constants",
           "team_model_constants", "closed_form_pelican_constants"]


@dataclass(frozen=True)
class ModelConstants:
    """Bound constants of ONE robot (properties P1-P4, docs/bounds.md), plain Python floats.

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


def as_numpy_constants(constants) -> BoundConstants:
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
    """Model constants M_m, M_M, C_M, M_pM of ONE robot over ``q_range`` (docs/bounds.md).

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
            cache[key] = _disk_cached(key, V_M, lambda r=r: model_constants(r, V_M, q_range, **kw))
        out.append(cache[key])
    return out


#: Environment variable that turns the on-disk cache of model constants (and of the velocity
#: bound V_M) off (any non-empty value).
NO_CONSTANTS_CACHE_ENV = "JAXSYNC_NO_CONSTANTS_CACHE"


def _source_digest() -> str:
    """sha256 of every module of the installed jaxsync package: a cached constant is only
    reused by the code that computed it (any change to the sampling, the refinement or a robot's
    terms changes the key)."""
    global _SOURCE_DIGEST
    if _SOURCE_DIGEST is None:
        import hashlib
        from pathlib import Path
        root = Path(__file__).resolve().parents[1]
        h = hashlib.sha256()
        for f in sorted(root.rglob("*.py")):
            h.update(f.relative_to(root).as_posix().encode())
            h.update(f.read_bytes())
        _SOURCE_DIGEST = h.hexdigest()
    return _SOURCE_DIGEST


_SOURCE_DIGEST = None


def disk_cached(parts, compute, encode, decode, prefix: str = ""):
    """``compute()`` from the on-disk cache of constants (``constants/`` next to the XLA
    compilation cache, docs/bounds.md "Model constants"), or computed and stored there.
    ``parts`` (bytes or str) identify the value; the key is their content hash with the
    default float type and the package's source. ``encode(value)`` gives what is stored (JSON),
    ``decode(stored)`` the value back (a KeyError, ValueError or TypeError there counts as a
    corrupt entry). A missing, unreadable or corrupt entry is recomputed; a cache that cannot be
    written is skipped (it is an optimisation; a run never fails for it);
    ``JAXSYNC_NO_CONSTANTS_CACHE`` turns it off."""
    import hashlib
    import json
    import os
    from pathlib import Path

    from ..runtime import atomic_write, default_cache_dir
    if os.environ.get(NO_CONSTANTS_CACHE_ENV):
        return compute()
    h = hashlib.sha256()
    for part in (*parts, str(jnp.asarray(0.0).dtype), _source_digest()):
        h.update(part if isinstance(part, bytes) else str(part).encode())
        h.update(b"\0")
    path = Path(default_cache_dir()).parent / "constants" / f"{prefix}{h.hexdigest()}.json"
    try:
        return decode(json.loads(path.read_text()))
    except (OSError, ValueError, KeyError, TypeError):
        pass
    value = compute()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, json.dumps(encode(value)))
    except (OSError, TypeError, ValueError):
        pass
    return value


def _disk_cached(key, V_M: float, compute) -> ModelConstants:
    """The model constants of one robot through :func:`disk_cached`. The sampled search costs
    seconds per robot and gives the same numbers for the same robot, range, settings, velocity
    bound, default float type and code, so those are the key."""
    def decode(d):
        return ModelConstants(M_m=float(d["M_m"]), M_M=float(d["M_M"]), C_M=float(d["C_M"]),
                              M_pM=float(d["M_pM"]), V_M=float(d["V_M"]), method=d["method"])
    return disk_cached((*key[:2], *key[2], key[3] or b"", repr(key[4]), float(V_M).hex()),
                       compute, lambda mc: mc.to_dict(), decode)


#: max over unit x of ||[[-x2, -(x1 + x2)], [x1, 0]]||_2 for the Pelican (docs/bounds.md).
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
    """Exact Pelican constants (docs/bounds.md) over ``q_range`` (default the torus).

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
