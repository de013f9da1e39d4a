"""Optimize files: the YAML of `jaxsync optimize` (docs/optimize.md), loaded and validated like a
sweep file (jaxsync.sweep.spec) by the schema engine of jaxsync.schema.

An optimize file::

    name: optimize_pelican
    base: ../configs/pelican_pair.yaml   # run config (path relative to this file, or inline)
    set: {simulation.dt: 0.002}          # dotted overrides of the base
    initial:                             # the sweep IC family (InitialSpec, sample_ic); count is
      family: realistic                  # set here from optimize.batch.ics + validation.ics
      radii: [0.2]
      seed: 0
    optimize:
      T: 2.0                             # loss horizon [s] (n_steps = T / simulation.dt)
      free:                              # the free gains: name -> box (lo > 0, hi > lo or null)
        K_p: {lo: 1.0, hi: 300.0}        # shared by all robots (per_robot: false)
        K_d: {lo: 0.1, hi: 50.0, per_robot: true}
        mu1: {lo: 1.0, hi: 2000.0}
      weights: {ise_e: 1.0, ise_pair: 1.0, effort: 1.0e-4}   # the core's Weights
      batch: {ics: 4, noise_runs: 1}     # training batch: ics directions per radius x noise runs
      optimizer: adam                    # adam | sgd | lbfgs (optax.lbfgs, zoom line search)
      learning_rate: 0.05
      schedule: constant                 # constant | cosine | exponential
      final_lr_fraction: 0.1             # cosine / exponential: lr at the last step / lr
      steps: 40
      gradient: auto                     # auto | forward | reverse
      max_bad_steps: 5                   # consecutive non-finite steps before stopping
      certified: {enabled: false, variant: printed, eta0: null}
      validation: {ics: 8, seed: 1}
      random_search: true
      seed: 0                            # seed of the random search

Nothing here imports jax (the CLI loads the file before jax is set up). Every error is one
line naming the key (``file:line: optimize.free.K_p.lo: must be > 0, got 0.0``).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Optional

from .. import _yaml
from ..codes import THM3_VARIANTS
from ..config import RunConfig, to_dict
from ..schema import (ConfigError, apply_overrides, copy_tree, describe, error, key_location,
                      parse_override_text, section, setting, suggest, to_float, validate)
from ..sweep.spec import InitialSpec, SweepFile, Thm3Spec, _load_base

__all__ = ["OptimizeFile", "OptimizeSection", "OptimizeConfig", "FreeSpec", "FREE_NAMES",
           "WEIGHT_NAMES", "OPTIMIZERS", "SCHEDULES", "GRADIENT_MODES", "PER_ROBOT_NAMES",
           "load_optimize_config", "load_optimize_string", "optimize_from_mapping",
           "optimize_fingerprint", "MAX_STEPS", "MAX_BATCH"]

#: the gains a run may free (docs/optimize.md, "Parametrisation")
FREE_NAMES = ("K_p", "K_d", "mu1", "mu2", "coupling")
#: the gains that may have one value per robot (mu1, mu2 are common to the team, eq. (16))
PER_ROBOT_NAMES = ("K_p", "K_d", "coupling")
#: the fields of the core's objective.Weights (tests/test_optimize.py checks they agree)
WEIGHT_NAMES = ("ise_e", "ise_pair", "itae", "effort", "saturation", "observer", "velocity",
                "ultimate", "window", "divergence")
OPTIMIZERS = ("adam", "sgd", "lbfgs")
SCHEDULES = ("constant", "cosine", "exponential")
GRADIENT_MODES = ("auto", "forward", "reverse")
#: most optimisation steps per phase (the history is kept in memory and in the state file)
MAX_STEPS = 100_000
#: most trajectories in one batch (ics x radii x noise runs): one batch is one vmap
MAX_BATCH = 1_000_000


@dataclass(frozen=True)
class BatchSpec:
    ics: int = setting(4, "int", "training IC directions per radius", check="positive",
                       max=MAX_BATCH)
    noise_runs: int = setting(1, "int", "noise realisations per training IC (sampled loop)",
                              check="positive", max=MAX_BATCH)


@dataclass(frozen=True)
class CertifiedSpec:
    enabled: bool = setting(False, "bool", "run the certified phase (Theorem 3 margin >= 0)")
    variant: str = setting("printed", "str", "Theorem 3 bound variant (jaxsync.bounds)",
                           choices=THM3_VARIANTS)
    eta0: Optional[float] = setting(None, "float", "fixed eta0 for the margin (null = best eta0)",
                                    check="positive")


@dataclass(frozen=True)
class ValidationSpec:
    ics: int = setting(8, "int", "held-out IC directions per radius", check="positive",
                       max=MAX_BATCH)
    seed: int = setting(1, "int", "seed of the held-out ICs' root key", check="nonneg",
                        max=2**32 - 1)


@dataclass(frozen=True)
class OptimizeSection:
    T: Optional[float] = setting(None, "float", "loss horizon [s] (null: the base's "
                                 "simulation.T)", check="positive")
    free: Any = setting(None, "any", "free gains: name -> {lo, hi, per_robot}")
    weights: Optional[dict] = setting(None, "mapping", "objective weights (the core's Weights)",
                                      keys=WEIGHT_NAMES)
    batch: BatchSpec = section(BatchSpec, "training batch")
    optimizer: str = setting("adam", "str", "optax optimizer", choices=OPTIMIZERS)
    learning_rate: float = setting(0.05, "float", "learning rate (step size in u space)",
                                   check="positive", max=1e6)
    schedule: str = setting("constant", "str", "learning-rate schedule", choices=SCHEDULES)
    final_lr_fraction: float = setting(0.1, "float", "cosine/exponential: final lr / lr",
                                       check="positive", max=1.0)
    steps: int = setting(40, "int", "optimisation steps per phase", check="positive",
                         max=MAX_STEPS)
    gradient: str = setting("auto", "str", "gradient mode (docs/gradients.md)",
                            choices=GRADIENT_MODES)
    max_bad_steps: int = setting(5, "int", "consecutive non-finite steps before stopping",
                                 check="positive", max=MAX_STEPS)
    straight_through: bool = setting(True, "bool", "encoder quantization in the gradient: a "
                                     "straight-through surrogate (docs/gradients.md); false: "
                                     "round()'s zero derivative")
    certified: CertifiedSpec = section(CertifiedSpec, "certified phase")
    validation: ValidationSpec = section(ValidationSpec, "held-out validation")
    random_search: bool = setting(True, "bool", "random-search baseline with the same "
                                  "simulation budget")
    seed: int = setting(0, "int", "seed of the random search", check="nonneg", max=2**32 - 1)


@dataclass(frozen=True)
class OptimizeFile:
    name: str = setting("optimize", "str", "name of the study")
    description: str = setting("", "str", "free text")
    base: Any = setting(None, "any", "run config path (relative to this file) or inline mapping")
    set: Any = setting(None, "any", "overrides of the base config: dotted key -> value")
    initial: InitialSpec = section(InitialSpec, "initial-condition family (count: set from "
                                   "optimize.batch.ics + optimize.validation.ics)")
    optimize: OptimizeSection = section(OptimizeSection, "the optimisation")


@dataclass(frozen=True)
class FreeSpec:
    """One free gain as written: name, per_robot, box [lo, hi] (hi may be inf)."""

    name: str
    per_robot: bool
    lo: float
    hi: float


@dataclass(frozen=True)
class OptimizeConfig:
    """A resolved optimize file: ``base`` the validated RunConfig (``set:`` applied),
    ``initial`` with count = train + validation directions, ``free`` a tuple of FreeSpec,
    ``opt`` the validated optimize section (``opt.weights`` a dict of floats)."""

    name: str
    description: str
    base: RunConfig
    initial: InitialSpec
    free: tuple
    opt: OptimizeSection
    source: Optional[str] = field(default=None, compare=False)

    @property
    def n_steps(self) -> int:
        T = self.opt.T if self.opt.T is not None else self.base.simulation.T
        return max(1, int(round(T / self.base.simulation.dt)))


def _free_from(raw_opt, loc) -> tuple:
    if raw_opt is None or not isinstance(raw_opt, Mapping):
        raise error("optimize.free", "required: a mapping of gain name -> {lo, hi, per_robot}",
                    loc)
    oloc = key_location(raw_opt, "free", loc)
    fr = raw_opt.get("free")
    if fr is None:
        raise error("optimize.free", "required: a mapping of gain name -> {lo, hi, per_robot} "
                    f"(names: {', '.join(FREE_NAMES)})", oloc)
    if not isinstance(fr, Mapping) or not fr:
        raise error("optimize.free", f"expected a non-empty mapping of gain name -> {{lo, hi, "
                    f"per_robot}}, got {describe(fr)}", oloc)
    out = []
    for name, spec in fr.items():
        key = f"optimize.free.{name}"
        kloc = key_location(fr, name, oloc)
        if name not in FREE_NAMES:
            s = suggest(name, FREE_NAMES) if isinstance(name, str) else None
            raise error(key, f"unknown free gain {name!r} ("
                        + (f"did you mean {s}?" if s else f"free gains: {', '.join(FREE_NAMES)}")
                        + ")", kloc)
        if not isinstance(spec, Mapping):
            raise error(key, f"expected {{lo: ..., hi: ..., per_robot: ...}}, got "
                        f"{describe(spec)}", kloc)
        for k in spec:
            if k not in ("lo", "hi", "per_robot"):
                s = suggest(k, ("lo", "hi", "per_robot")) if isinstance(k, str) else None
                raise error(f"{key}.{k}", f"unknown key {k!r} ("
                            + (f"did you mean {s}?" if s else "keys: lo, hi, per_robot") + ")",
                            key_location(spec, k, kloc))
        if "lo" not in spec:
            raise error(f"{key}.lo", "required: the lower end of the box (> 0: every gain stays "
                        "admissible)", kloc)
        lo = to_float(spec["lo"], f"{key}.lo", key_location(spec, "lo", kloc))
        if lo <= 0:
            raise error(f"{key}.lo", f"must be > 0 (a floor that keeps the gain admissible), got "
                        f"{lo!r}", key_location(spec, "lo", kloc))
        hv = spec.get("hi")
        if hv is None:
            hi = math.inf
        else:
            hi = to_float(hv, f"{key}.hi", key_location(spec, "hi", kloc))
            if not hi > lo:
                raise error(f"{key}.hi", f"must be > lo = {lo!r}, got {hi!r}",
                            key_location(spec, "hi", kloc))
        pr = spec.get("per_robot", False)
        if not isinstance(pr, bool):
            raise error(f"{key}.per_robot", f"expected true or false, got {describe(pr)}",
                        key_location(spec, "per_robot", kloc))
        if pr and name not in PER_ROBOT_NAMES:
            raise error(f"{key}.per_robot", f"{name} is common to the team (eq. (16)); only "
                        f"{', '.join(PER_ROBOT_NAMES)} may be per robot",
                        key_location(spec, "per_robot", kloc))
        out.append(FreeSpec(name=name, per_robot=pr, lo=lo, hi=hi))
    return tuple(out)


def _apply_optimize_overrides(raw, overrides: Iterable):
    """``set.KEY=v`` goes into the set: mapping (its key is a dotted path of the base);
    ``optimize.free.K_p.lo=...`` into the free mapping; the rest through the schema."""
    out = copy_tree(raw)
    if isinstance(overrides, str):
        overrides = [overrides]
    rest = []
    for ov in overrides:
        head = ov.split("=", 1)[0].strip() if isinstance(ov, str) else ""
        if head.startswith("set.") or head.startswith("optimize.free."):
            keypath, value, where = parse_override_text(ov, "optimize.steps=10")
            segs = keypath.split(".")
            if segs[0] == "set":
                node, k = out, "set"
                target = node.get("set")
                if target is None or not isinstance(target, Mapping):
                    target = _yaml.LineDict(loc=where)
                    out["set"] = target
                    out.key_locs["set"] = where
                kk = ".".join(segs[1:])
                target[kk] = value
                if isinstance(target, _yaml.LineDict):
                    target.key_locs[kk] = where
                continue
            opt = out.get("optimize")
            if opt is None:
                opt = _yaml.LineDict(loc=where)
                out["optimize"] = opt
            node = opt
            for s in segs[1:-1]:
                child = node.get(s)
                if child is None:
                    child = _yaml.LineDict(loc=where)
                    node[s] = child
                elif not isinstance(child, Mapping):
                    raise ConfigError(f"cannot override inside {keypath}: {s} is "
                                      f"{describe(child)}", key=keypath, location=where)
                node = child
            node[segs[-1]] = value
            if isinstance(node, _yaml.LineDict):
                node.key_locs[segs[-1]] = where
        else:
            rest.append(ov)
    return apply_overrides(out, rest, OptimizeFile) if rest else out


def optimize_from_mapping(raw, base_dir: str = ".", overrides: Iterable = (),
                          source: Optional[str] = None) -> OptimizeConfig:
    """Validate an optimize mapping (a file base relative to ``base_dir``) with ``overrides``
    applied. Raises :class:`ConfigError` (one line)."""
    if not isinstance(raw, Mapping):
        raise ConfigError(f"an optimize file must be a mapping, got {describe(raw)}")
    if not isinstance(raw, _yaml.LineDict):
        raw = copy_tree(raw)
    raw = _apply_optimize_overrides(raw, overrides)
    loc = raw.loc if isinstance(raw, _yaml.LineDict) else None
    raw_opt = raw.get("optimize")
    if raw_opt is None:
        raise error("optimize", "required: the optimize section (free gains, weights, steps ...)",
                    loc)
    if isinstance(raw_opt, Mapping) and "free" in raw_opt:
        # validated by _free_from; the schema passes it through ("any")
        pass
    of = validate(OptimizeFile, raw)
    if raw.get("initial") is not None and isinstance(raw["initial"], Mapping) \
            and "count" in raw["initial"]:
        raise error("initial.count", "is set from optimize.batch.ics + optimize.validation.ics "
                    "(leave it out)", key_location(raw["initial"], "count", loc))
    free = _free_from(raw_opt, key_location(raw, "optimize", loc))
    names = [f.name for f in free]
    # the sweep's base loader: set: applied, errors keep their file:line (no verdict/engine)
    shim = dataclasses.replace(SweepFile(), verdict=None)
    base, _ = _load_base(raw, shim, base_dir, loc)
    o = of.optimize
    if "coupling" in names and base.robots.count < 2:
        raise error("optimize.free.coupling", "a single robot has no coupling",
                    key_location(raw_opt, "free", loc))
    if o.certified.enabled and base.controller.type != "observer":
        raise error("optimize.certified.enabled", "Theorem 3 certifies the observer-based "
                    "controller only (controller.type: observer)",
                    key_location(raw_opt, "certified", loc))
    if o.T is not None and o.T < base.simulation.dt:
        raise error("optimize.T", f"shorter than one output step simulation.dt = "
                    f"{base.simulation.dt!r} s", key_location(raw_opt, "T", loc))
    weights = dict(o.weights or {})
    for k, v in weights.items():
        if not isinstance(v, float) or not math.isfinite(v) or v < 0:
            raise error(f"optimize.weights.{k}", f"must be a number >= 0, got {v!r}",
                        key_location(raw_opt, "weights", loc))
    o = dataclasses.replace(o, weights=weights)
    n_dir = o.batch.ics + o.validation.ics
    initial = dataclasses.replace(of.initial, count=n_dir,
                                  radii=tuple(float(r) for r in of.initial.radii))
    return OptimizeConfig(name=of.name, description=of.description, base=base,
                          initial=initial, free=free, opt=o, source=source)


def load_optimize_config(path, overrides: Iterable = ()) -> OptimizeConfig:
    """Load, override and validate an optimize file (``base:`` relative to it)."""
    try:
        raw = _yaml.load_file(path, require_mapping=True)
    except _yaml.YAMLInputError as e:
        raise ConfigError(e.problem, location=e.location) from None
    src = os.fspath(path)
    return optimize_from_mapping(raw, os.path.dirname(os.path.abspath(src)), overrides,
                                 source=src)


def load_optimize_string(text: str, base_dir: str = ".", overrides: Iterable = ()):
    try:
        raw = _yaml.load_string(text, source="<optimize>", require_mapping=True)
    except _yaml.YAMLInputError as e:
        raise ConfigError(e.problem, location=e.location) from None
    return optimize_from_mapping(raw, base_dir, overrides)


def _plain(x):
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, float) and math.isinf(x):
        return "inf"
    return x


def optimize_fingerprint(cfg: OptimizeConfig) -> str:
    """sha256 (16 hex digits) of everything result-affecting: the resolved base, the IC spec,
    the free gains and the optimize section (a state file of another fingerprint is refused)."""
    d = {"base": to_dict(cfg.base), "initial": dataclasses.asdict(cfg.initial),
         "free": [dataclasses.asdict(f) for f in cfg.free],
         "opt": dataclasses.asdict(cfg.opt)}
    d["base"].pop("name", None)
    d["base"].pop("description", None)
    text = json.dumps(_plain(d), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
