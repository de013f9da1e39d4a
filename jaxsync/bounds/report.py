"""A plain (JSON-serialisable) report of the Theorem 3 bounds of one team, and its text
table: the model constants, the Section V tuning and, for given gains, the margin.
"""
from __future__ import annotations

from typing import Mapping

import jax.numpy as jnp
import numpy as np

from ..runtime import json_float as _f
from .constants import BoundConstants, as_numpy_constants
from .formulas import check_variant, coupling_matrix
from .margin import BINDING_NAMES, theorem3_margin_jit
from .tuning import (DEFAULT_ETA0, DEFAULT_MU1_FACTOR, global_optimum, mv_matrix, optimal_eta0,
                     tune_gains)

__all__ = ["bounds_report", "format_bounds_table"]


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
    check_variant(variant)
    c = as_numpy_constants(constants_list)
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
            m, b = theorem3_margin_jit(bc, gj, e, variant=variant)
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
