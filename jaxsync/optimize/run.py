"""`jaxsync optimize`: the driver of differentiable gain optimisation (docs/optimize.md).

Phases, in order, each saved so that an interrupted run resumes to the same numbers:
  1. free: ``steps`` optax updates of the unconstrained parameters u (the core's
     Parametrisation: x = to_x(u) is always inside the box, so every iterate is admissible);
  2. certified (if enabled): the same number of updates from the START gains, each update
     pulled back onto the segment from the previous point by bisection in u space until the
     Theorem 3 margin (23)-(25), computed from the CONTROLLER's model, is >= 0;
  3. random search: gain sets drawn log-uniformly in the box, as many simulated trajectories
     as the free phase used, the best by training loss;
  4. validation: start, optimised, certified and random-search gains on held-out ICs and noise
     runs (other IC directions, another IC root key, noise runs from VAL_RUN_OFFSET).

A step whose loss or gradient (or update) is not finite is skipped (params and optimizer state
kept) and counted; ``max_bad_steps`` consecutive ones stop the run with :class:`StalledError`
(exit code EXIT_STALLED, docs/reliability.md). The state (u, the flattened optax state, the
history, counters, phase) is written atomically after every step to OUT/state.npz.
"""
from __future__ import annotations

import dataclasses
import io
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..runtime import atomic_write, json_safe
from ..schema import ConfigError
from .spec import OptimizeConfig, optimize_fingerprint

__all__ = ["StalledError", "run_optimize", "prepare", "gains_overrides", "VAL_RUN_OFFSET",
           "BISECT_ITERS", "STATE_FILE", "STATE_VERSION"]

#: noise run indices of the held-out batch start here (the training batch uses 0..B-1)
VAL_RUN_OFFSET = 1 << 20
#: bisection steps on the segment old -> new in u space (certified phase): the feasible point
#: found is within 2^-40 of the segment's length of the margin's zero
BISECT_ITERS = 40
STATE_FILE = "state.npz"
#: bumped when the state file's layout changes (an older one is refused, never misread)
STATE_VERSION = 1
PHASES = ("free", "certified", "random", "validate", "done")


class StalledError(Exception):
    """max_bad_steps consecutive non-finite steps: one line, exit EXIT_STALLED."""


def _poison(phase: str, step: int, loss, grad):
    """Test hook (tests/test_optimize.py monkeypatches it to inject non-finite steps)."""
    return loss, grad


def _on_step(phase: str, step: int) -> None:
    """Test hook called after each saved step (tests send SIGINT from here)."""


# --------------------------------------------------------------------------- preparation

class Prepared:
    """Everything the phases need, built once: built problem, parametrisation, loss,
    value-and-grad, batches, margin function, start point."""


def _parametrisation(cfg: OptimizeConfig, p: int):
    from .params import FreeParam, Parametrisation
    out = []
    for f in cfg.free:
        for r in (range(p) if f.per_robot else (None,)):
            out.append(FreeParam(name=f.name, robot=r, lo=f.lo, hi=f.hi))
    return Parametrisation(params=tuple(out))


def _optimizer(o):
    import optax
    lr = o.learning_rate
    if o.schedule == "constant":
        sched = optax.constant_schedule(lr)
    elif o.schedule == "cosine":
        sched = optax.cosine_decay_schedule(lr, decay_steps=o.steps, alpha=o.final_lr_fraction)
    else:
        sched = optax.exponential_decay(lr, transition_steps=o.steps,
                                        decay_rate=o.final_lr_fraction)
    if o.optimizer == "adam":
        return optax.adam(sched)
    if o.optimizer == "sgd":
        return optax.sgd(sched)
    # lbfgs: the zoom line search chooses the step (learning_rate/schedule not used)
    return optax.lbfgs()


def _indices(spec, directions):
    """IC indices c = r_idx * count + d_idx for every radius and the given directions."""
    return np.asarray([r * spec.count + d for r in range(len(spec.radii)) for d in directions],
                      np.int64)


def prepare(cfg: OptimizeConfig) -> Prepared:
    import jax
    import jax.numpy as jnp

    from .. import bounds as B
    from ..build import build
    from ..trajectory import velocity_bound
    from .gradients import value_and_grad
    from .objective import Weights, make_batch, make_loss
    from .params import gains_from_x, start_values

    o = cfg.opt
    P = Prepared()
    P.cfg = cfg
    P.built = b = build(cfg.base)
    P.par = par = _parametrisation(cfg, b.p)
    x0 = np.asarray(start_values(par, b.gains, b.pattern), np.float64)
    for fp, xi in zip(par.params, x0):
        if not (fp.lo < xi < fp.hi):
            raise ConfigError(f"optimize.free.{fp.name}: the start value {fp.label} = {xi:g} "
                              f"(from the base config) is not inside the box ({fp.lo:g}, "
                              f"{fp.hi:g})", key=f"optimize.free.{fp.name}")
    P.x0 = x0
    P.u0 = np.asarray(par.to_u(x0), np.float64)
    P.weights = Weights(**{k: float(v) for k, v in o.weights.items()})
    P.n_steps = cfg.n_steps
    loss_fn = make_loss(b, par, P.weights, n_steps=P.n_steps,
                        straight_through=o.straight_through)
    P.loss_fn = loss_fn
    P.vg = value_and_grad(loss_fn, o.gradient)
    spec = cfg.initial
    n_tr = o.batch.ics
    tr_idx = np.repeat(_indices(spec, range(n_tr)), o.batch.noise_runs)
    P.train = make_batch(b, spec, jax.random.PRNGKey(spec.seed), tr_idx, run_offset=0)
    val_spec = dataclasses.replace(spec, seed=o.validation.seed)
    va_idx = _indices(spec, range(n_tr, n_tr + o.validation.ics))
    P.val = make_batch(b, val_spec, jax.random.PRNGKey(o.validation.seed), va_idx,
                       run_offset=VAL_RUN_OFFSET)
    P.B = int(tr_idx.size)
    P.B_val = int(va_idx.size)
    P.opt = _optimizer(o)
    P.gains_of = lambda x: gains_from_x(par, b.gains, b.pattern, x)
    # Theorem 3 constants from the CONTROLLER's model (as the sweep engine's per_gain_theorem3)
    T = cfg.base.simulation.T
    V_M = velocity_bound(b.problem.trajectory, T)
    consts = B.team_model_constants(b.problem.model.robot, V_M, p=b.p)
    bc = B.BoundConstants.from_model_constants(consts)
    cs = o.certified

    def margin(u):
        g = P.gains_of(par.to_x(u))
        return B.theorem3_margin(bc, dict(K_p=g.K_p, K_d=g.K_d, mu1=g.mu1, mu2=g.mu2, K=g.K),
                                 eta0=cs.eta0, variant=cs.variant)
    P.margin = jax.jit(margin)
    # its gradient in u: the normal of the certified set's boundary, for _certify's slide
    P.margin_grad = jax.jit(jax.grad(lambda u: margin(u)[0]))
    # one compiled loss for every batch of a shape (training, validation, random search, a
    # grid): the batch is an argument, not a constant folded into the program
    P.loss_jit = jax.jit(loss_fn)
    P.train_loss = lambda u: P.loss_jit(u, P.train)
    P.val_loss = lambda u: P.loss_jit(u, P.val)[0]
    P.step = _make_step(P)
    P.jnp = jnp
    return P


def _value_fn(P):
    """The training loss as a function of u alone, reverse-differentiable whatever the
    gradient mode: its VJP is the core's gradient (forward or reverse), so optax's zoom line
    search (which calls jax.value_and_grad on it) gets the same gradients as the steps."""
    import jax

    @jax.custom_vjp
    def f(u):
        return P.loss_fn(u, P.train)[0]

    def fwd(u):
        (loss, _), g = P.vg(u, P.train)
        return loss, g

    def bwd(g, ct):
        return (ct * g,)
    f.defvjp(fwd, bwd)
    return f


def _make_step(P):
    """One optax step, jitted: (u, opt_state) -> (loss, alive, grad, u_new, state_new,
    linesearch evaluations). The caller decides whether to accept it."""
    import jax
    import jax.numpy as jnp
    import optax

    lbfgs = P.cfg.opt.optimizer == "lbfgs"
    vf = _value_fn(P) if lbfgs else None

    def step(u, state, batch):
        (loss, aux), g = P.vg(u, batch)
        # optax mixes its int32 step count with floats (bias correction, schedules): standard
        # promotion for the optimizer's own arithmetic, whatever the caller's setting
        with jax.numpy_dtype_promotion("standard"):
            if lbfgs:
                upd, new = P.opt.update(g, state, u, value=loss, grad=g, value_fn=vf)
                n_ls = optax.tree_utils.tree_get(new, "num_linesearch_steps")
            else:
                upd, new = P.opt.update(g, state, u)
                n_ls = jnp.zeros((), jnp.int32)
            u_new = optax.apply_updates(u, upd)
        alive = aux["n_alive"] / jnp.asarray(P.B, loss.dtype)
        return loss, alive, g, u_new, new, n_ls
    jstep = jax.jit(step)
    return lambda u, state: jstep(u, state, P.train)


# --------------------------------------------------------------------------- state file

def _save_state(path: Path, st: dict) -> None:
    buf = io.BytesIO()
    arrays = {}
    for k, v in st.items():
        if k == "opt_leaves":
            for i, leaf in enumerate(v):
                arrays[f"opt_leaf_{i}"] = np.asarray(leaf)
            arrays["n_opt_leaves"] = np.asarray(len(v))
        elif isinstance(v, list):
            arrays[k] = np.asarray(v, np.float64) if v else np.zeros((0,), np.float64)
        else:
            arrays[k] = np.asarray(v)
    np.savez(buf, **arrays)
    atomic_write(path, buf.getvalue())


def _load_state(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    n = int(d.pop("n_opt_leaves", 0))
    d["opt_leaves"] = [d.pop(f"opt_leaf_{i}") for i in range(n)]
    return d


_LISTS = ("hist_loss", "hist_grad", "hist_alive", "hist_x", "cert_loss", "cert_grad",
          "cert_alive", "cert_x", "cert_margin", "rs_losses")


def _fresh_state(P, fingerprint: str) -> dict:
    import jax
    leaves = jax.tree_util.tree_leaves(P.opt.init(P.jnp.asarray(P.u0)))
    st = dict(version=STATE_VERSION, fingerprint=fingerprint, phase="free", step=0, bad=0,
              n_bad=0, n_sims=0, u=P.u0.copy(), opt_leaves=[np.asarray(x) for x in leaves])
    for k in _LISTS:
        st[k] = []
    return st


def _restore(P, d: dict, fingerprint: str, path: Path) -> dict:
    if int(d.get("version", -1)) != STATE_VERSION:
        raise ConfigError(f"{path}: a state file of another version; pass --overwrite to "
                          "start afresh")
    if str(d["fingerprint"]) != fingerprint:
        raise ConfigError(f"{path}: holds the state of another optimisation (config "
                          "changed); pass --overwrite to start afresh or -o another folder")
    st = {k: v for k, v in d.items()}
    st["phase"] = str(d["phase"])
    for k in ("step", "bad", "n_bad", "n_sims", "version"):
        st[k] = int(d[k])
    st["fingerprint"] = str(d["fingerprint"])
    k = len(P.u0)
    for name in _LISTS:
        a = np.asarray(d[name], np.float64)
        st[name] = [r for r in (a.reshape(-1, k) if name.endswith("_x") else a.reshape(-1))]
        st[name] = [np.asarray(r) if name.endswith("_x") else float(r) for r in st[name]]
    for name in ("u", "u_free", "u_cert", "u_rs"):
        if name in d:
            st[name] = np.asarray(d[name], np.float64)
    return st


def _opt_state(P, st):
    import jax
    tmpl = P.opt.init(P.jnp.asarray(P.u0))
    treedef = jax.tree_util.tree_structure(tmpl)
    leaves = [P.jnp.asarray(x) for x in st["opt_leaves"]]
    return jax.tree_util.tree_unflatten(treedef, leaves)


# --------------------------------------------------------------------------- the loop

def _fmt_x(P, x) -> str:
    return " ".join(f"{fp.label}={float(v):.4g}" for fp, v in zip(P.par.params, x))


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _finite(*xs) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(x)))) for x in xs)


def _run_phase(P, st, phase: str, state_path: Path, stop, prefix: str):
    """The optax loop of the free or certified phase, from st['step']; returns an exit code
    (0 done, 128+signum interrupted) or raises StalledError."""
    o = P.cfg.opt
    certified = phase == "certified"
    hl, hg, ha, hx = (("cert_loss", "cert_grad", "cert_alive", "cert_x") if certified else
                      ("hist_loss", "hist_grad", "hist_alive", "hist_x"))
    u = P.jnp.asarray(st["u"])
    ostate = _opt_state(P, st)
    while st["step"] < o.steps:
        k = st["step"]
        loss, alive, g, u_new, new_state, n_ls = P.step(u, ostate)
        loss_h, g_h = _poison(phase, k, float(loss), np.asarray(g))
        st["n_sims"] += P.B * (1 + int(n_ls)) if not certified else 0
        ok = _finite(loss_h, g_h, u_new)
        x = np.asarray(P.par.to_x(u))
        gn = float(np.linalg.norm(g_h)) if _finite(g_h) else float("nan")
        if ok:
            st["bad"] = 0
            u_acc = u_new
            extra = ""
            if certified:
                u_acc, m = _certify(P, u, u_new)
                st["cert_margin"].append(m)
                extra = f" margin {m:.3g}"
            u, ostate = u_acc, new_state
        else:
            st["bad"] += 1
            st["n_bad"] += 1
            extra = "  (non-finite: skipped, params kept)"
        st[hl].append(float(loss_h))
        st[hg].append(gn)
        st[ha].append(float(alive))
        st[hx].append(x)
        st["step"] = k + 1
        st["u"] = np.asarray(u)
        import jax
        st["opt_leaves"] = [np.asarray(v) for v in jax.tree_util.tree_leaves(ostate)]
        _log(f"{prefix}[{phase}] step {k + 1}/{o.steps}: loss {float(loss_h):.6g}, grad "
             f"{gn:.3g}, alive {float(alive):.2f}, {_fmt_x(P, x)}{extra}")
        if st["bad"] >= o.max_bad_steps:
            _save_state(state_path, st)
            raise StalledError(f"{phase} phase: {st['bad']} consecutive non-finite steps "
                               f"(optimize.max_bad_steps = {o.max_bad_steps}) at step {k + 1};"
                               f" last finite gains: {_fmt_x(P, np.asarray(P.par.to_x(u)))}; a "
                               "smaller learning_rate or a tighter box helps (state kept in "
                               f"{state_path})")
        _save_state(state_path, st)
        _on_step(phase, k + 1)
        if stop is not None and stop.requested:
            return stop.exit_code
    return 0


def _certify(P, u_old, u_new):
    """(u, margin) for the certified phase's step u_old -> u_new (u_old feasible): u_new if its
    Theorem 3 margin is >= 0. Otherwise the step SLIDES along the boundary: its component along
    the margin's gradient at u_old (the outward normal n, when the step points outward) is
    removed, d_t = d - (d . n / n . n) n, and the point of the segment u_old -> u_old + d_t with
    margin >= 0 is found by BISECT_ITERS bisection steps (a plain bisection along d stalls as
    soon as the iterate reaches the boundary: every later step points out of the set and is cut
    to nothing). If the slide gets nowhere, the bisection along d itself. A non-finite margin
    counts as infeasible; the result never has a negative margin."""
    m = float(P.margin(u_new)[0])
    if m >= 0:
        return u_new, m
    d = np.asarray(u_new - u_old, dtype=float)
    n = np.asarray(P.margin_grad(u_old), dtype=float)
    dirs = []
    nn = float(n @ n)
    if np.isfinite(nn) and nn > 0 and float(d @ n) < 0:
        dirs.append(d - (float(d @ n) / nn) * n)
    dirs.append(d)
    best_u, best_m, best_len = u_old, float(P.margin(u_old)[0]), 0.0
    for dd in dirs:
        dd = P.jnp.asarray(dd)
        lo, hi = 0.0, 1.0
        if float(P.margin(u_old + dd)[0]) >= 0:
            lo = 1.0
        else:
            for _ in range(BISECT_ITERS):
                mid = 0.5 * (lo + hi)
                if float(P.margin(u_old + mid * dd)[0]) >= 0:
                    lo = mid
                else:
                    hi = mid
        length = lo * float(np.linalg.norm(np.asarray(dd)))
        if length > best_len:
            u = u_old + lo * dd
            mu = float(P.margin(u)[0])
            if mu >= 0:
                best_u, best_m, best_len = u, mu, length
    assert best_m >= 0, "the certified step left the feasible set"   # u_old is feasible
    return best_u, best_m


def _random_search(P, st, state_path: Path, stop, prefix: str):
    """Gain sets log-uniform in the box (hi = inf: up to RS_INF_FACTOR x the start value), as
    many as the free phase's simulated trajectories / batch size, one at a time through the
    same compiled loss as the validation."""
    n_sets = max(1, st["n_sims"] // P.B)
    X = rs_points(P, n_sets)
    U = np.stack([np.asarray(P.par.to_u(x), np.float64) for x in X])
    done = len(st["rs_losses"])
    while done < n_sets:
        st["rs_losses"].append(float(P.train_loss(P.jnp.asarray(U[done]))[0]))
        done = len(st["rs_losses"])
        finite = [v for v in st["rs_losses"] if math.isfinite(v)]
        _log(f"{prefix}[random] {done}/{n_sets} gain sets, best loss "
             f"{min(finite) if finite else float('nan'):.6g}")
        _save_state(state_path, st)
        _on_step("random", done)
        if stop is not None and stop.requested and done < n_sets:
            return stop.exit_code
    losses = np.asarray(st["rs_losses"])
    best = int(np.argmin(np.where(np.isfinite(losses), losses, np.inf)))
    st["u_rs"] = U[best]
    st["rs_best_loss"] = float(losses[best])
    st["rs_n_sims"] = n_sets * P.B
    return 0


#: random search with an unbounded box (hi = inf): draws up to this factor times the start value
RS_INF_FACTOR = 100.0


def rs_points(P, n_sets: int) -> np.ndarray:
    """(n_sets, k) gain values, log-uniform in the box, from optimize.seed (numpy PCG64)."""
    rng = np.random.Generator(np.random.PCG64(P.cfg.opt.seed))
    lo = np.asarray([fp.lo for fp in P.par.params])
    hi = np.asarray([fp.hi if math.isfinite(fp.hi) else RS_INF_FACTOR * max(x, fp.lo)
                     for fp, x in zip(P.par.params, P.x0)])
    r = rng.uniform(size=(n_sets, len(lo)))
    # strictly inside the box (to_u of an end point is infinite)
    r = np.clip(r, 1e-9, 1 - 1e-9)
    return np.exp(np.log(lo) + r * (np.log(hi) - np.log(lo)))


# --------------------------------------------------------------------------- outputs

def gains_overrides(P, x) -> dict:
    """Dotted override keys of the run config for gains x (gains.K_p/K_d as per-robot lists,
    gains.mu1/mu2 floats, gains.coupling a float, or coupling.matrix when per robot)."""
    g = P.gains_of(P.jnp.asarray(x))
    names = {fp.name for fp in P.par.params}
    per_robot_c = any(fp.name == "coupling" and fp.robot is not None for fp in P.par.params)
    out = {}
    if "K_p" in names:
        out["gains.K_p"] = [float(v) for v in np.asarray(g.K_p)]
    if "K_d" in names:
        out["gains.K_d"] = [float(v) for v in np.asarray(g.K_d)]
    if "mu1" in names:
        out["gains.mu1"] = float(g.mu1)
    if "mu2" in names:
        out["gains.mu2"] = float(g.mu2)
    if "coupling" in names:
        if per_robot_c:
            out["coupling.topology"] = "explicit"
            out["coupling.matrix"] = np.asarray(g.K, float).tolist()
            out["gains.coupling"] = 1.0
        else:
            xi = [float(v) for fp, v in zip(P.par.params, x) if fp.name == "coupling"][0]
            out["gains.coupling"] = xi
    return out


def _cfg_with(P, x):
    """The base RunConfig with gains x applied through the run-config validator."""
    from ..config import RunConfig, to_dict
    from ..schema import apply_overrides, validate
    ovs = [(k, v, "optimized gains") for k, v in gains_overrides(P, x).items()]
    return validate(RunConfig, apply_overrides(to_dict(P.cfg.base), ovs, RunConfig))


def _save_figure(plt, fig, out: Path, stem: str) -> list:
    """Lay out, write OUT/stem.png and .pdf, close; returns the names written."""
    fig.tight_layout()
    for ext in ("png", "pdf"):
        fig.savefig(out / f"{stem}.{ext}")
    plt.close(fig)
    return [f"{stem}.png", f"{stem}.pdf"]


def _figures(P, st, out: Path, results: dict) -> list:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..build import build
    from ..runner import simulate_built
    written = []
    # loss history
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ax.semilogy(np.arange(1, len(st["hist_loss"]) + 1), st["hist_loss"], label="free")
    if st["cert_loss"]:
        ax.semilogy(np.arange(1, len(st["cert_loss"]) + 1), st["cert_loss"],
                    label="certified (Theorem 3 margin >= 0)")
    if "rs_best_loss" in st:
        ax.axhline(float(st["rs_best_loss"]), color="k", ls=":",
                   label=f"random search best ({int(st['rs_n_sims'])} trajectories)")
    ax.set_xlabel("step")
    ax.set_ylabel("training loss")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title(f"{P.cfg.name}: training loss")
    written += _save_figure(plt, fig, out, "loss_history")
    # gain trajectories
    k = len(P.par.params)
    fig, axes = plt.subplots(k, 1, figsize=(6.4, 1.8 * k + 0.8), sharex=True, squeeze=False)
    H = np.asarray(st["hist_x"]).reshape(-1, k)
    C = np.asarray(st["cert_x"]).reshape(-1, k)
    for i, fp in enumerate(P.par.params):
        a = axes[i, 0]
        a.semilogy(np.arange(1, len(H) + 1), H[:, i], label="free")
        if len(C):
            a.semilogy(np.arange(1, len(C) + 1), C[:, i], label="certified")
        a.set_ylabel(fp.label)
        a.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend()
    axes[-1, 0].set_xlabel("step")
    fig.suptitle(f"{P.cfg.name}: gains per step")
    written += _save_figure(plt, fig, out, "gains")
    # closed loop: start vs optimised on the base config's own initial condition
    runs = {"start": P.x0, "optimized": np.asarray(P.par.to_x(P.jnp.asarray(st["u_free"])))}
    if "u_cert" in st:
        runs["certified"] = np.asarray(P.par.to_x(P.jnp.asarray(st["u_cert"])))
    trs = {}
    for name, x in runs.items():
        b = build(_cfg_with(P, x))
        _, tr = simulate_built(b)
        trs[name] = tr
    fig, axes = plt.subplots(2, 1, figsize=(6.4, 5.6), sharex=True)
    for name, tr in trs.items():
        t = tr["t"]
        e = tr["q"] - tr["q_d"][:, None, :]
        track = np.sqrt(np.sum(e ** 2, axis=(1, 2)))
        p = e.shape[1]
        sync = np.zeros_like(track)
        for i in range(p):
            for j in range(i + 1, p):
                sync += np.sum((tr["q"][:, i] - tr["q"][:, j]) ** 2, axis=-1)
        axes[0].semilogy(t, np.maximum(track, 1e-12), label=name)
        axes[1].semilogy(t, np.maximum(np.sqrt(sync), 1e-12), label=name)
    axes[0].set_ylabel("tracking ||e|| [rad]")
    axes[1].set_ylabel("synchronisation ||e_ij|| [rad]")
    axes[1].set_xlabel("t [s]")
    for a in axes:
        a.grid(True, which="both", alpha=0.3)
        a.legend()
    fig.suptitle(f"{P.cfg.name}: closed loop, start vs optimised gains (base IC)")
    written += _save_figure(plt, fig, out, "closed_loop")
    return written


def _yaml_gains(d: dict, head: str) -> str:
    from .. import _yaml
    return head + _yaml.dump(d)


def validation_table(v: dict) -> str:
    rows = [("start", v["start"]["loss"], ""), ("optimized", v["optimized"]["loss"], "")]
    if v.get("certified") is not None:
        rows.append(("certified", v["certified"]["loss"],
                     f"margin {v['certified']['margin']:.3g}"))
    if v.get("random_search") is not None:
        rows.append(("random_search", v["random_search"]["loss"],
                     f"{v['random_search']['n_simulations']} trajectories"))
    lines = ["validation (held-out ICs and noise runs):", f"  {'gains':<14} {'loss':>12}"]
    for name, loss, note in rows:
        lines.append(f"  {name:<14} {loss:>12.6g}  {note}".rstrip())
    return "\n".join(lines)


def _finish(P, st, out: Path, figure: bool, written: list) -> dict:
    x_of = lambda u: np.asarray(P.par.to_x(P.jnp.asarray(u)))
    val = {}
    val["start"] = {"loss": float(P.val_loss(P.jnp.asarray(P.u0))), "gains":
                    dict(zip([fp.label for fp in P.par.params], map(float, P.x0)))}
    xo = x_of(st["u_free"])
    val["optimized"] = {"loss": float(P.val_loss(P.jnp.asarray(st["u_free"]))),
                        "gains": gains_overrides(P, xo)}
    if "u_cert" in st:
        m = float(P.margin(P.jnp.asarray(st["u_cert"]))[0])
        val["certified"] = {"loss": float(P.val_loss(P.jnp.asarray(st["u_cert"]))),
                            "gains": gains_overrides(P, x_of(st["u_cert"])), "margin": m}
    else:
        val["certified"] = None
    if "u_rs" in st:
        val["random_search"] = {"loss": float(P.val_loss(P.jnp.asarray(st["u_rs"]))),
                                "n_simulations": int(st["rs_n_sims"]),
                                "train_loss": float(st["rs_best_loss"]),
                                "gains": gains_overrides(P, x_of(st["u_rs"]))}
    else:
        val["random_search"] = None
    summary = {
        "name": P.cfg.name,
        "history": [float(v) for v in st["hist_loss"]],
        "validation": val,
        "history_certified": [float(v) for v in st["cert_loss"]],
        "grad_norm": [float(v) for v in st["hist_grad"]],
        "alive_fraction": [float(v) for v in st["hist_alive"]],
        "gain_history": {fp.label: [float(r[i]) for r in st["hist_x"]]
                         for i, fp in enumerate(P.par.params)},
        "non_finite_steps": int(st["n_bad"]),
        "n_simulations_free": int(st["n_sims"]),
        "batch": {"train_trajectories": P.B, "validation_trajectories": P.B_val,
                  "n_steps": P.n_steps, "dt": P.built.dt},
        "free": [fp.label for fp in P.par.params],
        "optimizer": P.cfg.opt.optimizer, "gradient": P.cfg.opt.gradient,
    }
    head = (f"# jaxsync optimize {P.cfg.name}: optimised gains (free phase) as dotted run-config "
            "keys; use with jaxsync run CONFIG --set-file THIS\n")
    atomic_write(out / "gains.yaml", _yaml_gains(gains_overrides(P, xo), head))
    written.append("gains.yaml")
    if "u_cert" in st:
        head = (f"# jaxsync optimize {P.cfg.name}: certified gains (Theorem 3 margin "
                f"{val['certified']['margin']:.4g} >= 0)\n")
        atomic_write(out / "gains_certified.yaml",
                     _yaml_gains(gains_overrides(P, x_of(st["u_cert"])), head))
        written.append("gains_certified.yaml")
    if figure:
        written.extend(_figures(P, st, out, val))
    atomic_write(out / "summary.json", json.dumps(json_safe(summary), indent=2))
    written.append("summary.json")
    return summary


def run_optimize(cfg: OptimizeConfig, out: Path, *, overwrite: bool = False,
                 figure: bool = True, written: list | None = None, prefix: str = "",
                 prepared: Prepared | None = None):
    """Run (or resume) the optimisation into ``out``. Returns (exit code, summary or None).
    Raises ConfigError (exit 2) for a state of another config, StalledError.

    prepared: a :func:`prepare` result to reuse (its compiled functions), for a ``cfg`` that
    differs from the one it was made for only in what the loop reads (steps, max_bad_steps,
    certified, random_search, seed); tests use it to compile once."""
    from ..sweep.store import GracefulInterrupt
    written = [] if written is None else written
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    state_path = out / STATE_FILE
    fp = optimize_fingerprint(cfg)
    with GracefulInterrupt() as stop:
        if prepared is None:
            P = prepare(cfg)
        else:
            P = prepared
            P.cfg = cfg
        if state_path.exists() and not overwrite:
            st = _restore(P, _load_state(state_path), fp, state_path)
            _log(f"{prefix}resuming from {state_path}: phase {st['phase']}, step {st['step']}")
        else:
            st = _fresh_state(P, fp)
        if cfg.opt.certified.enabled:
            m0 = float(P.margin(P.jnp.asarray(P.u0))[0])
            if not m0 >= 0:
                raise ConfigError(f"optimize.certified.enabled: the start gains are not "
                                  f"certified by Theorem 3 (margin {m0:.3g} < 0, variant "
                                  f"{cfg.opt.certified.variant}); choose start gains in the base "
                                  "config that satisfy it (jaxsync bounds) or disable the "
                                  "certified phase", key="optimize.certified.enabled")
        if st["phase"] == "free":
            code = _run_phase(P, st, "free", state_path, stop, prefix)
            if code:
                return code, None
            st["u_free"] = st["u"].copy()
            if cfg.opt.certified.enabled:
                st.update(phase="certified", step=0, bad=0, u=P.u0.copy())
                import jax
                st["opt_leaves"] = [np.asarray(v) for v in jax.tree_util.tree_leaves(
                    P.opt.init(P.jnp.asarray(P.u0)))]
            else:
                st["phase"] = "random"
            _save_state(state_path, st)
        if st["phase"] == "certified":
            code = _run_phase(P, st, "certified", state_path, stop, prefix)
            if code:
                return code, None
            st["u_cert"] = st["u"].copy()
            st["phase"] = "random"
            _save_state(state_path, st)
        if st["phase"] == "random":
            if cfg.opt.random_search:
                code = _random_search(P, st, state_path, stop, prefix)
                if code:
                    return code, None
            st["phase"] = "validate"
            _save_state(state_path, st)
        summary = _finish(P, st, out, figure, written)
        st["phase"] = "done"
        _save_state(state_path, st)
        return 0, summary
