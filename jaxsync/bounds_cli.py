"""`jaxsync bounds`: Theorem 3 constants and the Section V gain bounds for one run config.

Orchestration only (the maths is :mod:`jaxsync.bounds`): config -> the controller's model team,
the desired trajectory and the gains (:mod:`jaxsync.build`) -> per-robot model constants
(:func:`~jaxsync.bounds.team_model_constants`, identical robots computed once) with V_M from
:func:`~jaxsync.trajectory.velocity_bound` over [0, simulation.T] -> :func:`~jaxsync.bounds.
bounds_report` -> a text report on stdout and, optionally, the same report as JSON.

The bounds are a *design tool*: they are computed from the CONTROLLER's model of the plant
(``model:`` in the config), which is what a designer knows, not from the plant itself.

Robustness: once the config is valid, nothing the numbers do makes this command crash: an
infeasible requirement (e.g. mu1 below mu1*, no eta0 > 0 left) is reported as "infeasible"
(None in the JSON, which is written with ``allow_nan=False``), and a failing step is reported
as an error value with the rest of the report still produced. Non-finite ``eta0`` is bad input
(exit 2); eta0 <= 0 is reported as a violated condition (23) by :func:`bounds_for_config`, while
the command line refuses it (`--eta0` must be a finite number > 0, exit 2).
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from .codes import THM3_VARIANT_MEANINGS
from .runtime import atomic_write, json_float, json_safe

__all__ = ["bounds_for_config", "compute_bounds", "format_bounds_report", "NOTES"]

#: Header lines of every report (text and JSON).
NOTES = (
    "constants are sampled+refined ATTAINED values of the controller's model (dense Sobol "
    "sampling refined by L-BFGS-B): estimates from inside, not certificates",
    "Theorem 3 gives SUFFICIENT conditions only (of a proof sketch, docs/bounds.md, 'Gaps in "
    "the proof sketch'): gains that violate them may well converge, and the conditions are no "
    "test oracle for simulations",
    "the bounds are a design tool: they use the CONTROLLER's model team, not the plant",
)

INFEASIBLE = "infeasible"


# ---- helpers ------------------------------------------------------------------------------------

def _err(exc) -> str:
    return f"{type(exc).__name__}: {exc}"


def _v(x, fmt="{:.4g}", none=INFEASIBLE, unit=""):
    """A number as text (``unit`` appended), or ``none`` when missing/non-finite."""
    x = json_float(x)
    if x is None:
        return none
    ax = abs(x)
    txt = f"{x:.4e}" if ax != 0 and not 1e-3 <= ax < 1e6 else fmt.format(x)
    return txt + (f" {unit}" if unit else "")


def _short_method(mc) -> str:
    m = mc.get("method") or {}
    if not m:
        return "-"
    refined = any("L-BFGS-B" in str(m.get(k, "")) for k in ("M_m", "M_M", "C_M", "M_pM"))
    how = "sampled+refined (L-BFGS-B)" if refined else "sampled"
    if m.get("M_m", "").startswith("closed form"):
        how = "closed form"
    sec = m.get("seconds")
    return how + (f", {sec:.2f} s" if isinstance(sec, (int, float)) else "")


# ---- computation --------------------------------------------------------------------------------

def compute_bounds(cfg, variant: str = "printed", eta0: float = 0.02) -> dict:
    """The JSON-safe bounds report of a validated :class:`~jaxsync.config.RunConfig`.

    Keys: everything of :func:`jaxsync.bounds.bounds_report` (when it could be computed), plus
    ``config``, ``notes``, ``source`` (model team, V_M's horizon, coupling), ``robots`` (which
    robot's constants were computed, which reused), ``summary`` (the headline figures, with
    "infeasible" where a requirement cannot be met), ``errors`` (failed steps) and ``seconds``.
    Raises :class:`~jaxsync.config.ConfigError` only for bad input (what build rejects).
    """
    import jax
    import jax.numpy as jnp

    from . import bounds as B
    from .build import build_gains, build_robot_team, build_trajectory
    from .trajectory import velocity_bound

    B.check_variant(variant)
    t0 = time.perf_counter()
    dtype = jnp.float64
    p = int(cfg.robots.count)
    # Bad input (ConfigError) propagates from these three: exit 2 in the CLI.
    _plant, model, exact, n = build_robot_team(cfg, dtype)
    traj = build_trajectory(cfg, n, dtype)
    _, gains = build_gains(cfg, p, n, dtype)

    errors = []
    T = float(cfg.simulation.T)
    mc = cfg.model
    model_desc = ("exact model: the controller's model equals the plant" if exact else
                  f"controller's model: mass_scale {mc.mass_scale:g}, friction_scale "
                  f"{mc.friction_scale:g}" + (", explicit params" if mc.params else "")
                  + " (differs from the plant)")
    rep = {
        "config": {"name": cfg.name, "description": cfg.description,
                   "controller": cfg.controller.type},
        "notes": list(NOTES),
        "variant": variant,
        "variant_doc": THM3_VARIANT_MEANINGS[variant],
        "eta0": float(eta0),
        "p": p, "n": int(n),
        "source": {
            "team": "model", "exact_model": bool(exact), "model": model_desc,
            "family": cfg.robots.family,
            "q_range": "whole torus [-pi, pi]^n",
            "V_M": f"sup ||q_dot_d(t)|| over t in [0, T = {T:g} s] (trajectory "
                   f"{cfg.trajectory.kind}; sampled + bounded maximisation)",
            "coupling": f"{cfg.coupling.topology} x {cfg.gains.coupling:g} from the built gains "
                        f"(K_ij per joint reduced by max over joints)",
        },
    }

    # -- V_M --
    try:
        V_M = float(velocity_bound(traj, T))
        if not math.isfinite(V_M):
            raise FloatingPointError(f"V_M = {V_M}")
    except Exception as exc:                         # noqa: BLE001 - reported as a value
        errors.append(f"V_M: {_err(exc)}")
        V_M = math.inf
    rep["V_M"] = V_M

    # -- per-robot model constants (identical robots computed once) --
    robots = [jax.tree_util.tree_map(lambda a, i=i: a[i], model.robot) for i in range(p)]
    constants = None
    if math.isfinite(V_M):
        try:
            constants = B.team_model_constants(robots, V_M)
        except Exception as exc:                     # noqa: BLE001
            errors.append(f"model constants: {_err(exc)}")
    if constants is not None:
        first = []
        for i, c in enumerate(constants):
            j = next(k for k in range(i + 1) if constants[k] is c)
            first.append(j)
        rep["robots"] = [{"robot": i, "computed": first[i] == i,
                          "same_as": None if first[i] == i else first[i]} for i in range(p)]

    gd = dict(K_p=np.asarray(gains.K_p, dtype=np.float64),
              K_d=np.asarray(gains.K_d, dtype=np.float64),
              mu1=float(gains.mu1), mu2=float(gains.mu2))
    K = np.asarray(gains.K, dtype=np.float64)

    # -- the Section V report (jaxsync.bounds) --
    if constants is not None:
        try:
            with np.errstate(all="ignore"):
                br = B.bounds_report(constants, gd, K=K, variant=variant, eta0=float(eta0))
            rep.update({k: v for k, v in br.items() if k not in rep or k in ("V_M", "eta0")})
        except Exception as exc:                     # noqa: BLE001
            errors.append(f"bounds: {_err(exc)}")
            rep["constants"] = [c.to_dict() for c in constants]
    rep["K_d"] = gd["K_d"].tolist()
    rep["summary"] = _summary(rep, gd, eta0)
    rep["errors"] = errors
    rep["seconds"] = round(time.perf_counter() - t0, 3)
    return json_safe(rep)


def _summary(rep: dict, gd: dict, eta0: float) -> dict:
    """Headline figures with explicit "infeasible" strings instead of None."""
    def val(x):
        x = json_float(x)
        return INFEASIBLE if x is None else x

    s = {"mu1_given": gd["mu1"], "mu2_given": gd["mu2"], "eta0": float(eta0)}
    if "mu1_star_max" not in rep:
        s["status"] = "unavailable (see errors)"
        return s
    s.update({
        "mu1_inf": val(rep.get("mu1_inf_max")),
        "mu1_star": val(rep.get("mu1_star_max")),
        "mu2_star_at_mu1": val(rep.get("mu2_star_max")),
        "pd_term_at_mu1": val(rep.get("pd_term_max")),
        "mu2_required_at_mu1": val(rep.get("mu2_required")),
        "mu2_binding": rep.get("mu2_binding"),
        "eta0_opt": val(rep["eta0_opt"].get("eta0")),
        "mu2_star_at_eta0_opt": val(rep["eta0_opt"].get("mu2")),
        "global_optimum": {k: val(rep["global_optimum"].get(k)) for k in ("mu1", "eta0", "mu2")},
    })
    th = rep.get("theorem3") or {}
    s["theorem3"] = {
        label: {"satisfied": bool(t.get("satisfied")), "margin": val(t.get("margin")),
                "binding": t.get("binding"),
                "eta0": (val(rep["eta0_opt"].get("eta0")) if label == "best_eta0"
                         else float(eta0))}
        for label, t in th.items()}
    s["status"] = "ok"
    return s


# ---- text ---------------------------------------------------------------------------------------

def format_bounds_report(rep: dict) -> str:
    """Text rendering: header, per-robot constants, the jaxsync.bounds table, the summary."""
    from .bounds import format_bounds_table

    src = rep["source"]
    L = [f"jaxsync bounds: {rep['config']['name']}  (Theorem 3, Section V gain bounds)",
         f"variant: {rep['variant']}  -- {rep['variant_doc']}",
         f"constants from the CONTROLLER's model team ({src['model']}), over the "
         f"{src['q_range']}",
         f"V_M = {_v(rep.get('V_M'), '{:.6g}', 'unavailable')} rad/s: {src['V_M']}",
         f"coupling K: {src['coupling']}"]
    L += [f"NOTE: {note}" for note in rep["notes"]]
    if rep["config"].get("controller") != "observer":
        L.append(f"NOTE: this config runs controller {rep['config']['controller']!r}; Theorem 3 "
                 f"is about the observer-based controller (14)-(16), whose gains mu1, mu2 are "
                 f"used here as given")
    cons = rep.get("constants")
    if cons:
        L += ["", "model constants per robot (P1-P4, docs/bounds.md#model-constants)"]
        head = ("robot".ljust(7) + "".join(h.rjust(12) for h in
                                           ("M_m", "M_M", "C_M", "M_pM", "V_M")) + "   method")
        L += [head, "-" * len(head)]
        robots = rep.get("robots") or [{"computed": True}] * len(cons)
        for i, c in enumerate(cons):
            how = (_short_method(c) if robots[i]["computed"] else
                   f"same model as robot {robots[i]['same_as']} (computed once)")
            L.append(f"{i}".ljust(7) + "".join(_v(c.get(k), none="-").rjust(12) for k in
                                               ("M_m", "M_M", "C_M", "M_pM", "V_M"))
                     + "   " + how)
        L.append("units: M_m, M_M, C_M [kg m^2], M_pM [kg m^2/s], V_M [rad/s]")
    if "mu1_star_max" in rep:
        L += ["", format_bounds_table(rep)]
    s = rep["summary"]
    L += ["", f"summary (variant {rep['variant']}):"]
    if s.get("status") != "ok":
        L.append(f"  bounds unavailable: {s.get('status')}")
    else:
        e0 = _v(s["eta0"], "{:g}")
        mu1 = _v(s["mu1_given"], "{:.6g}")
        no_mu2 = "infeasible (no mu2 makes M_v > 0 at this mu1, eta0)"
        req = s["mu2_required_at_mu1"]
        L += [
            f"  mu1* (43) at eta0 = {e0}: {_v(s['mu1_star'], unit='1/s')}  (mu1_inf, the "
            f"eta0 -> 0 limit: {_v(s['mu1_inf'], unit='1/s')})",
            f"  mu2* (44) at mu1 = {mu1}, eta0 = {e0}: {_v(s['mu2_star_at_mu1'], unit='1/s^2')};"
            f"  PD term {_v(s['pd_term_at_mu1'], unit='1/s^2')}",
            f"    -> required: " + (no_mu2 if json_float(req) is None else
                                    f"mu2 > {_v(req, unit='1/s^2')} (binding: "
                                    f"{s['mu2_binding']})"),
            f"  least-conservative eta0 at mu1 = {mu1}: " + (
                f"eta0* = {_v(s['eta0_opt'])} -> mu2* = "
                f"{_v(s['mu2_star_at_eta0_opt'], unit='1/s^2')}"
                if json_float(s["eta0_opt"]) is not None else
                "infeasible (mu1 <= mu1_inf: no eta0 > 0 works)"),
            "  global optimum over (mu1, eta0): mu1 = {}, eta0 = {}, mu2 = {}".format(
                *(_v(s["global_optimum"][k]) for k in ("mu1", "eta0", "mu2"))),
        ]
        th = s.get("theorem3") or {}
        if th:
            L.append(f"  the config's gains (mu1 = {_v(s['mu1_given'], '{:.6g}')}, mu2 = "
                     f"{_v(s['mu2_given'], '{:.6g}')}) and Theorem 3 (23)-(25):")
            for label, what in (("best_eta0", "best eta0"), ("fixed_eta0", "fixed eta0")):
                t = th.get(label)
                if not t:
                    continue
                verdict = "SATISFIED" if t["satisfied"] else "NOT satisfied"
                m = t["margin"]
                ms = f"{m:+.4f}" if isinstance(m, float) else str(m)
                L.append(f"    with the {what:<10} (eta0 = {_v(t['eta0'], none='none')}): "
                         f"{verdict}, signed margin {ms}, binding condition: {t['binding']}")
            L.append("    (margin = (actual - required)/(|actual| + |required|) of the binding "
                     "condition; > 0 iff satisfied; sufficient conditions only)")
    for e in rep.get("errors") or []:
        L.append(f"  ERROR (reported, not raised): {e}")
    L.append(f"  ({rep.get('seconds', 0):.1f} s)")
    return "\n".join(L)


# ---- entry point --------------------------------------------------------------------------------

def bounds_for_config(cfg, variant: str = "printed", json_path=None, eta0: float = 0.02) -> int:
    """`jaxsync bounds`: print the report of a validated config; write it as JSON to
    ``json_path`` (atomic, ``allow_nan=False``) when given. Returns the exit code (0).

    Expects float64 enabled (the CLI does it). Bad input raises ConfigError/CliError (exit 2);
    an unwritable ``json_path`` raises OSError naming it (exit 3), after the text report is
    printed (the CLI checks the path before computing).
    """
    from .config import ConfigError

    try:
        eta0 = float(eta0)
    except (TypeError, ValueError):
        raise ConfigError(f"--eta0: expected a number, got {eta0!r}") from None
    if not math.isfinite(eta0):
        raise ConfigError(f"--eta0: must be finite, got {eta0!r}")
    rep = compute_bounds(cfg, variant=variant, eta0=eta0)
    print(format_bounds_report(rep))
    if json_path is not None:
        write_json_report(Path(json_path), json.dumps(rep, indent=2, allow_nan=False) + "\n")
        print(f"wrote {json_path}")
    return 0


def write_json_report(path: Path, text: str) -> None:
    """Atomic write of the JSON report; an OSError names ``path`` (the user's), never the
    temp file beside it."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, text)
    except OSError as exc:
        raise OSError(exc.errno, f"cannot write {path}: {exc.strerror or exc}") from None
