"""Sweep files: schema, loading, fingerprint, index space, initial conditions, size guard.

A sweep file (YAML, read by the same strict loader and schema-driven validator as a run config,
``jaxsync.config``)::

    name: quickstart
    description: ...
    base: ../configs/pelican_pair.yaml   # a run config path (relative to this file) or an
                                         # inline mapping of a run config
    set:                                 # optional overrides of the base, dotted keys
      simulation.T: 6.0
    axes:                                # swept axes; order = index order (first = outermost)
      gains.mu1: {geomspace: [10, 1.0e4, 16]}   # [start, stop, num], log spaced
      gains.mu2: {linspace: [100, 1.0e4, 16]}   # [start, stop, num], evenly spaced
      # or {list: [1, 2, 5]}
    combine: grid                        # grid (cartesian) | zip (all axes the same length)
    initial:
      family: full                       # full | realistic (docs/sweeps.md, IC families)
      radii: [0.1, 0.5, 1.0]             # error-space radii
      count: 8                           # directions per radius
      seed: 0
      scale: {e: 1.0, e_dot: 1.0, q_tilde: 1.0, z: 1.0}   # nominal unit of each block
    verdict: {tol_abs: 1.0e-3, tol_vel: 1.0e-2, tol_rel: 1.0e-3, window: 1.0}  # optional
    thm3: {variant: printed, eta0: null} # per-gain Theorem 3 margin (null = best eta0)
    engine: {chunk_size: 256, substeps: auto}

Semantics
---------
- ``base`` is loaded and validated as a run config (``load_run_config`` rules) after ``set:``,
  ``verdict:`` and ``engine.substeps`` are applied to it as overrides (in that order, so the
  explicit sections win over ``set:``). Errors keep their key path: with the base file's
  ``file:line`` for a file base, prefixed ``base.`` for an inline base; ``set:`` entries are
  reported at their line in the sweep file.
- ``engine.substeps`` (RK4 steps per dt, or auto) replaces the base's ``simulation.substeps``
  when given; it is the only result-affecting engine setting. ``engine.chunk_size`` is not.
- Sweepable paths (:data:`SWEEPABLE`): ``gains.K_p``, ``gains.K_d`` (one scalar per gain set:
  a K_p/K_d sweep sets **all robots alike**, replacing a per-robot base list), ``gains.mu1``,
  ``gains.mu2``, ``gains.coupling``, and ``gains.scale``: a joint factor s multiplying K_d,
  mu1 and mu2 together (effective K_d = s K_d, mu1 = s mu1, mu2 = s mu2, with K_d, mu1, mu2
  from the base or from their own axes). It is the semi-global scaling study (gap 3 of
  docs/bounds.md, "Gaps in the proof sketch"; step 6 of docs/sweeps.md, "An honest procedure
  for empirical regions"): Theorem 3 predicts a growing region only when all three grow.
  Values are checked like the base field (gains > 0, coupling >= 0, scale > 0, finite).
- Axes: each a one-key mapping ``{geomspace|linspace|list: ...}``; ranges ascend (start <=
  stop; a geomspace needs start > 0), ``num >= 1``; an empty axis is "axis gains.mu2 has 0
  points" (test A8 of docs/reliability.md). Values must be distinct. At most
  :data:`MAX_AXIS_POINTS` per axis (checked from the integers, before anything is allocated).
  No axes = one gain set (the base).
- Index space (see ``jaxsync.sweep``): gain index a (lexicographic over the axes, first axis
  outermost; zip: the same index into every axis), initial-condition index
  c = r_idx * count + d_idx, global index g = a * n_ic + c.
- Initial conditions: ``sample_ic`` draws the direction of IC c = r_idx * count + d_idx from
  ``fold_in(root_key, d_idx)``, so an IC does not depend on chunking or devices (test E3
  of docs/reliability.md, "Test catalogue"), every gain set sees the same ICs, and every
  radius the same directions.

CLI overrides (``load_sweep_config(path, overrides)``) use the config module's strict rules:
``initial.count=4``, ``combine=zip``, ``axes.gains.mu1.geomspace=[10,100,4]`` (replaces that
axis' spec; a new path appends an axis), ``axes.gains.mu1={list: [1, 2]}``, ``axes.gains.mu1=``
(null: drops the axis), ``set.simulation.T=6`` (a base override), ``verdict.window=2``.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shutil
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Optional

import numpy as np

from .. import _yaml
from ..codes import RESULT_FIELDS, SAMPLED_AXES, SWEEPABLE, THM3_VARIANTS
from ..config import RunConfig, drop_continuous_unused, joint_count, resolve_config_paths, to_dict
from ..schema import (ConfigError, apply_overrides, check_float, copy_tree, describe, error,
                      key_location, parse_override_text, register_rules, section, setting,
                      suggest, to_float, to_int, validate)

__all__ = [
    "SweepConfig", "SweepFile", "Axis", "InitialSpec", "ICScale", "Thm3Spec", "EngineSpec",
    "SWEEPABLE", "SPACINGS", "COMBINES", "IC_FAMILIES", "THM3_VARIANTS", "MAX_AXIS_POINTS",
    "MAX_IC", "THROUGHPUT_STEPS_PER_S", "FINGERPRINT_VERSION",
    "load_sweep_config", "load_sweep_string", "sweep_from_mapping", "sweep_fingerprint",
    "config_dict", "dump_sweep_yaml",
    "n_gain_points", "n_ic", "n_total", "grid_shape", "dims", "axis_lengths", "gain_values",
    "ic_radii",
    "ic_root_key", "ic_radius_direction", "sample_ic", "sample_ics", "state_from_xi",
    "estimate", "check_size",
]

SPACINGS = ("geomspace", "linspace", "list")
COMBINES = ("grid", "zip")
IC_FAMILIES = ("full", "realistic")
#: Most points one axis may have (its values are allocated at load: 8 MB at most).
MAX_AXIS_POINTS = 1_000_000
#: Most initial conditions (len(radii) * count); c must fit fold_in's 32-bit data.
MAX_IC = 2**31 - 1
#: Bytes of working memory per trajectory and state number in a chunk: the RK4 stages, the
#: state, the metric accumulators (about 12 copies of the 4 p n state, float64).
_WORK_COPIES = 12
#: Assumed throughput for the run-time estimate: trajectory-RK4-steps per second (one RK4
#: step of one (gain set, IC) trajectory). Measured 4.5e6 /s for a frictionless Pelican pair
#: (p = 2, n = 2, float64, batch 10 000, 2 host devices) on the 2-core development CPU
#: (benchmarks/sweep_throughput.py); friction, smaller batches and bigger teams are slower, so
#: the estimate assumes 2e6. It is for the refusal message only (order of magnitude).
THROUGHPUT_STEPS_PER_S = 2.0e6
#: Bumped when the canonical content of the fingerprint changes meaning, or when the same
#: config would compute different numbers: 2 = unrolled kernel with the vectorised sincos
#: (results differ from 1 at round-off level) and the fail_var / raw_status result fields. A
#: sweep folder of another version is refused like a changed config, never mixed. 3 = dt is a
#: traced argument of the chunk program (it was folded in as a constant; round-off level).
#: 4 = the per-trajectory sums (IC direction norm, ISE over robots, decay-rate fit) are
#: fixed-order adds (jaxsync/_fixed_order.py) instead of XLA row reductions, whose order
#: depended on the batch size (round-off level). 5 = every time loop compiled whole, without
#: loop-invariant code motion (jaxsync.runtime.LOOP_FLAGS; round-off level).
FINGERPRINT_VERSION = 5

_SCALE_META = dict(kind="float", check="positive", max=1e100,
                   max_why="larger factors overflow float64 in the closed loop",
                   doc="joint factor on K_d, mu1 and mu2 (semi-global scaling)")


# --- the schema ----------------------------------------------------------------------------

@dataclass(frozen=True)
class ICScale:
    """Nominal unit of each error block: 1 rad, 1 rad/s
    (docs/sweeps.md#initial-condition-families)."""

    e: float = setting(1.0, "float", "nominal unit of e = q - q_d [rad]", check="positive")
    e_dot: float = setting(1.0, "float", "nominal unit of e_dot [rad/s]", check="positive")
    q_tilde: float = setting(1.0, "float", "nominal unit of q_tilde = q - q_hat [rad]", check="positive")
    z: float = setting(1.0, "float", "nominal unit of z = q_dot - v_hat [rad/s]", check="positive")


@dataclass(frozen=True)
class InitialSpec:
    """The initial-condition family: ``len(radii) * count`` ICs, c = r_idx * count + d_idx.
    ``radii`` is a tuple after loading (the spec is hashable, a static jit argument)."""

    family: str = setting("full", "str", "full (all of e, e_dot, q_tilde, z random) or realistic "
                          "(q_hat = q, v_hat = 0: q_tilde = 0, z = q_dot)", choices=IC_FAMILIES)
    radii: Any = setting([0.5], "array", "error-space radii (in nominal units)", shape=("r",),
                         check="positive")
    count: int = setting(8, "int", "directions per radius", check="positive", max=10**7)
    seed: int = setting(0, "int", "seed of the IC root key", check="nonneg", max=2**32 - 1)
    scale: ICScale = section(ICScale, "nominal unit of each block")


@dataclass(frozen=True)
class Thm3Spec:
    variant: str = setting("printed", "str", "Theorem 3 bound variant (jaxsync.bounds)",
                           choices=THM3_VARIANTS)
    eta0: Optional[float] = setting(None, "float", "fixed eta0 for the margin (null = best eta0)",
                                    check="positive")


@dataclass(frozen=True)
class EngineSpec:
    chunk_size: int = setting(256, "int", "runs per jit(vmap) call, split over the devices (not "
                              "result-affecting; about 1000 per device is the fastest on CPU, "
                              "smaller chunks save progress more often)",
                              check="positive", max=2**24)
    substeps: Any = setting(None, "int_or_auto", "RK4 steps per dt or auto; replaces the base's "
                            "simulation.substeps (null = keep it)")


@dataclass(frozen=True)
class SweepFile:
    """The sweep file as written (validated field by field); :class:`SweepConfig` is the
    resolved form."""

    name: str = setting("sweep", "str", "name of the sweep")
    description: str = setting("", "str", "free text")
    base: Any = setting(None, "any", "run config path (relative to the sweep file) or inline mapping")
    set: Any = setting(None, "any", "overrides of the base config: dotted key -> value")
    axes: Any = setting(None, "any", "swept axes: dotted path -> {geomspace|linspace|list: ...}")
    combine: str = setting("grid", "str", "grid (cartesian product) or zip (same index into every "
                           "axis)", choices=COMBINES)
    initial: InitialSpec = section(InitialSpec, "initial-condition family")
    verdict: Optional[dict] = setting(None, "mapping", "verdict thresholds (replace the base's)",
                                      keys=("tol_abs", "tol_vel", "tol_rel", "window"))
    thm3: Thm3Spec = section(Thm3Spec, "per-gain Theorem 3 margin options")
    engine: EngineSpec = section(EngineSpec, "engine settings")


def _sweep_checks(tree: dict, path: str, where) -> None:
    ic = tree["initial"]
    total = len(ic["radii"]) * ic["count"]
    if total > MAX_IC:
        raise error("initial.count", f"len(radii) * count = {total} initial conditions is more "
                    f"than {MAX_IC}", where("initial.count") or where("initial.radii"))


register_rules(SweepFile, _sweep_checks)


@dataclass(frozen=True, eq=False)
class Axis:
    """One swept axis: ``path`` (dotted, e.g. gains.mu1), ``name`` (short: mu1, the results
    dim), ``values`` (float64, read-only), ``spacing`` (geomspace|linspace|list) and ``args``
    (the spec as written: (start, stop, num) or the list; used to dump it back)."""

    path: str
    name: str
    values: np.ndarray
    spacing: str
    args: tuple = ()

    def __len__(self) -> int:
        return int(self.values.shape[0])

    def __eq__(self, other):
        if not isinstance(other, Axis):
            return NotImplemented
        return (self.path, self.spacing, self.args) == (other.path, other.spacing, other.args) \
            and np.array_equal(self.values, other.values)

    def __hash__(self):
        return hash((self.path, self.spacing, self.values.tobytes()))


@dataclass(frozen=True)
class SweepConfig:
    """A resolved sweep: ``base`` is the validated RunConfig with ``set:``/``verdict:``/
    ``engine.substeps`` applied; ``engine.substeps`` is resolved (= base.simulation.substeps).
    ``source``/``base_source`` are the file paths (never fingerprinted)."""

    name: str
    description: str
    base: RunConfig
    axes: tuple
    combine: str
    initial: InitialSpec
    thm3: Thm3Spec
    engine: EngineSpec
    source: Optional[str] = field(default=None, compare=False)
    base_source: Optional[str] = field(default=None, compare=False)

    @property
    def verdict(self):
        return self.base.verdict

    def axis(self, path_or_name: str) -> Axis:
        for a in self.axes:
            if path_or_name in (a.path, a.name):
                return a
        raise KeyError(path_or_name)


# --- loading -------------------------------------------------------------------------------

def _unknown_axis(key, full: str, loc) -> ConfigError:
    s = None
    if isinstance(key, str):
        s = suggest(key, SWEEPABLE)
        if s is None:
            short = {p.split(".", 1)[1]: p for p in SWEEPABLE}
            s = short.get(key) or (short.get(suggest(key, list(short)) or ""))
    hint = f"did you mean {s}?" if s else f"sweepable: {', '.join(SWEEPABLE)}"
    return ConfigError(f"{full}: unknown sweep axis {key!r} ({hint})", key=full, location=loc)


def _split_axis_key(rest: list, where: str):
    """``gains.mu1.geomspace`` -> ("gains.mu1", "geomspace"); the path is the longest sweepable
    prefix."""
    for k in (2, 1):
        path = ".".join(rest[:k])
        if path in SWEEPABLE:
            tail = rest[k:]
            if len(tail) > 1:
                raise ConfigError(f"axes.{'.'.join(rest)}: expected axes.{path}=<spec> or "
                                  f"axes.{path}.<geomspace|linspace|list>=<value>",
                                  key="axes." + ".".join(rest), location=where)
            return path, (tail[0] if tail else None)
    raise _unknown_axis(".".join(rest[:2]), "axes." + ".".join(rest), where)


def _parse_override(ov):
    keypath, value, where = parse_override_text(ov, "initial.count=4")
    return keypath, keypath.split("."), value, where


def _child_mapping(out, name: str, where: str):
    node = out.get(name)
    if node is None:
        node = _yaml.LineDict(loc=where)
        out[name] = node
        out.key_locs[name] = where
    elif not isinstance(node, Mapping):
        raise ConfigError(f"cannot override inside {name}: it is {describe(node)}, not a "
                          "mapping", key=name, location=where)
    return node


def _apply_sweep_overrides(raw, overrides: Iterable[str]):
    """``set.``/``axes.`` overrides go into those mappings (their keys are dotted paths);
    everything else through :func:`jaxsync.schema.apply_overrides` with the sweep schema."""
    out = copy_tree(raw)
    if isinstance(overrides, str):
        overrides = [overrides]
    rest = []
    for ov in overrides:
        head = ov.split("=", 1)[0].strip() if isinstance(ov, str) else ""
        if head.startswith("set.") or head.startswith("axes."):
            keypath, segs, value, where = _parse_override(ov)
            node = _child_mapping(out, segs[0], where)
            if segs[0] == "set":
                k = ".".join(segs[1:])
                node[k] = value
                node.key_locs[k] = where
                continue
            path, spacing = _split_axis_key(segs[1:], where)
            if spacing is None and value is None:
                node.pop(path, None)  # axes.gains.mu1= drops the axis
                continue
            if spacing is not None:
                value = _yaml.LineDict({spacing: value}, loc=where, key_locs={spacing: where})
            node[path] = value
            node.key_locs[path] = where
        else:
            rest.append(ov)
    return apply_overrides(out, rest, SweepFile) if rest else out


def _base_overrides(raw, sf: SweepFile, loc) -> list:
    """set: entries, then verdict: entries, then engine.substeps, as (key, value, where)."""
    out = []
    s = raw.get("set")
    if s is not None:
        sloc = key_location(raw, "set", loc)
        if not isinstance(s, Mapping):
            raise error("set", f"expected a mapping of dotted key: value (e.g. simulation.T: 6.0),"
                        f" got {describe(s)}", sloc)
        for k, v in s.items():
            kloc = key_location(s, k, sloc)
            if not isinstance(k, str) or not k.strip():
                raise error("set", f"key {k!r} is not a dotted key path (quote it?)", kloc)
            out.append((k, v, kloc))
    if sf.verdict is not None:
        vraw = raw["verdict"]
        for k in vraw:
            out.append((f"verdict.{k}", vraw[k], key_location(vraw, k, loc)))
    if sf.engine.substeps is not None:
        eraw = raw["engine"]
        out.append(("simulation.substeps", eraw["substeps"], key_location(eraw, "substeps", loc)))
    return out


def _load_base(raw, sf: SweepFile, base_dir: str, loc):
    bloc = key_location(raw, "base", loc)
    b = raw.get("base")
    if b is None:
        raise error("base", "required: a run config path (relative to the sweep file) or an "
                    "inline run config mapping", bloc)
    if isinstance(b, str):
        bpath = b if os.path.isabs(b) else os.path.normpath(os.path.join(base_dir, b))
        try:
            base_raw = _yaml.load_file(bpath, require_mapping=True)
        except _yaml.YAMLInputError as e:
            where = f"{e.location}" if e.location else bpath
            raise error("base", f"cannot load run config {b!r} ({where}: {e.problem})",
                        bloc) from None
        prefix, source = "", bpath
        resolve_config_paths(base_raw, os.path.dirname(os.path.abspath(bpath)))
    elif isinstance(b, Mapping):
        base_raw, prefix, source = b, "base", None
        resolve_config_paths(base_raw, os.path.abspath(base_dir))
    else:
        raise error("base", f"expected a run config path or an inline mapping, got "
                    f"{describe(b)}", bloc)
    ovs = _base_overrides(raw, sf, loc)
    try:
        merged = apply_overrides(base_raw, ovs, RunConfig)
    except ConfigError as e:  # a bad set: key
        key = f"set.{e.key}" if e.key else "set"
        raise ConfigError(f"set: {e.problem}", key=key, location=e.location) from None
    return validate(RunConfig, merged, path=prefix), source


def _axis_from(path: str, spec, key: str, loc) -> Axis:
    name = path.rsplit(".", 1)[1]
    if isinstance(spec, (list, tuple)) and not spec:
        raise error(key, f"axis {path} has 0 points", loc)
    if not isinstance(spec, Mapping):
        raise error(key, "expected a one-key mapping {geomspace: [start, stop, num]}, "
                    "{linspace: [start, stop, num]} or {list: [v1, v2, ...]}, got "
                    f"{describe(spec)}" + (" (write {list: [...]})"
                                           if isinstance(spec, (list, tuple)) else ""), loc)
    if len(spec) != 1:
        raise error(key, f"expected exactly one of {', '.join(SPACINGS)}, got "
                    f"{', '.join(map(str, spec)) or 'nothing'}", loc)
    (spacing, args), = spec.items()
    sloc = key_location(spec, spacing, loc)
    if spacing not in SPACINGS:
        s = suggest(spacing, SPACINGS)
        raise error(f"{key}.{spacing}", f"unknown axis spacing {spacing!r} ("
                    + (f"did you mean {s}?" if s else f"use one of {', '.join(SPACINGS)}") + ")",
                    sloc)
    skey = f"{key}.{spacing}"
    meta = _SCALE_META if path == "gains.scale" else _gain_meta(name)
    if spacing == "list":
        if isinstance(args, (list, tuple)) and not args:
            raise error(skey, f"axis {path} has 0 points", sloc)
        if not isinstance(args, (list, tuple)):
            raise error(skey, f"expected a list of numbers, got {describe(args)}", sloc)
        if len(args) > MAX_AXIS_POINTS:
            raise error(skey, f"axis {path} has {len(args)} points; at most {MAX_AXIS_POINTS} "
                        "per axis", sloc)
        vals = [check_float(v, meta, f"{skey}[{i}]", sloc) for i, v in enumerate(args)]
        values = np.asarray(vals, dtype=np.float64)
        sargs = tuple(vals)
    else:
        if not isinstance(args, (list, tuple)) or len(args) != 3:
            raise error(skey, f"expected [start, stop, num], got {describe(args)}", sloc)
        start = to_float(args[0], f"{skey}[0]", sloc)
        stop = to_float(args[1], f"{skey}[1]", sloc)
        num = to_int(args[2], f"{skey}[2]", sloc, "an integer number of points")
        if num <= 0:
            raise error(skey, f"axis {path} has 0 points (num = {num})", sloc)
        if start > stop:
            raise error(skey, f"axis {path} has 0 points (start {start!r} > stop {stop!r}; "
                        "ranges ascend)", sloc)
        if spacing == "geomspace" and start <= 0:
            raise error(skey, f"axis {path} has 0 points (a geomspace needs start > 0, got "
                        f"{start!r})", sloc)
        if num > MAX_AXIS_POINTS:
            raise error(skey, f"axis {path} has {num} points; at most {MAX_AXIS_POINTS} per axis",
                        sloc)
        if num > 1 and start == stop:
            raise error(skey, f"axis {path}: start = stop = {start!r} with num = {num} repeats "
                        "one value", sloc)
        fn = np.geomspace if spacing == "geomspace" else np.linspace
        values = fn(start, stop, num, dtype=np.float64)
        values[0] = start
        if num > 1:
            values[-1] = stop  # exact ends (geomspace's log/exp round trip)
        for i, v in enumerate(values):
            check_float(float(v), meta, f"{skey}[value {i}]", sloc)
        sargs = (start, stop, num)
    if np.unique(values).size != values.size:
        u, cnt = np.unique(values, return_counts=True)
        raise error(skey, f"axis {path}: value {float(u[cnt > 1][0])!r} appears more than once",
                    sloc)
    values.setflags(write=False)
    return Axis(path=path, name=name, values=values, spacing=spacing, args=sargs)


def _gain_meta(name: str) -> dict:
    """The schema metadata (checks, bounds) of a sweepable setting, by its short name."""
    from ..config import ActuatorConfig, ControllerConfig, GainsConfig, MeasurementConfig
    for cls in (GainsConfig, ControllerConfig, MeasurementConfig, ActuatorConfig):
        fields = {f.name: f for f in dataclasses.fields(cls)}
        if name in fields:
            return dict(fields[name].metadata)
    raise KeyError(name)


def _load_axes(raw, loc) -> tuple:
    a = raw.get("axes")
    aloc = key_location(raw, "axes", loc)
    if a is None:
        return ()
    if not isinstance(a, Mapping):
        raise error("axes", "expected a mapping of dotted path: {geomspace|linspace|list: ...}, "
                    f"got {describe(a)}", aloc)
    axes = []
    for path, spec in a.items():
        kloc = key_location(a, path, aloc)
        if path not in SWEEPABLE:
            raise _unknown_axis(path, f"axes.{path}", kloc)
        axes.append(_axis_from(path, spec, f"axes.{path}", kloc))
    return tuple(axes)


def sweep_from_mapping(raw, base_dir: str = ".", overrides: Iterable[str] = (),
                       source: Optional[str] = None) -> SweepConfig:
    """Validate a sweep mapping (e.g. from the strict loader; a file base is relative to
    ``base_dir``) with ``overrides`` applied. Raises :class:`ConfigError`."""
    if not isinstance(raw, Mapping):
        raise ConfigError(f"a sweep file must be a mapping, got {describe(raw)}")
    if not isinstance(raw, _yaml.LineDict):
        raw = copy_tree(raw)
    raw = _apply_sweep_overrides(raw, overrides)
    loc = raw.loc if isinstance(raw, _yaml.LineDict) else None
    sf = validate(SweepFile, raw)
    base, base_source = _load_base(raw, sf, base_dir, loc)
    axes = _load_axes(raw, loc)
    if sf.combine == "zip" and axes:
        lens = {a.path: len(a) for a in axes}
        if len(set(lens.values())) > 1:
            raise error("combine", "zip needs axes of the same length, got "
                        + ", ".join(f"{p} has {n}" for p, n in lens.items()),
                        key_location(raw, "combine", loc) or key_location(raw, "axes", loc))
    _check_sampled_axes(axes, base, raw, loc)
    for ax_ in axes:
        if ax_.path == "gains.friction_compensation" and not np.all(np.isin(ax_.values, (0.0, 1.0))):
            raise error("axes.gains.friction_compensation", "values must be 0 (without (47)) or 1 "
                        f"(with), got {list(ax_.values)}", key_location(raw, "axes", loc))
    initial = dataclasses.replace(sf.initial, radii=tuple(float(r) for r in sf.initial.radii))
    engine = dataclasses.replace(sf.engine, substeps=base.simulation.substeps)
    return SweepConfig(name=sf.name, description=sf.description, base=base, axes=axes,
                       combine=sf.combine, initial=initial, thm3=sf.thm3, engine=engine,
                       source=source, base_source=base_source)


def _check_sampled_axes(axes, base: RunConfig, raw, loc) -> None:
    """Axes of the sampled-data loop need a sampled base (controller.sample_time set), and
    every swept sampling period must divide the output step dt (docs/sampled.md)."""
    for a in axes:
        if a.path not in SAMPLED_AXES:
            continue
        where = key_location(raw, "axes", loc)
        if base.controller.sample_time is None:
            raise error(f"axes.{a.path}", "sweeps the sampled-data loop: the base config must "
                        "set controller.sample_time", where)
        if a.path == "controller.sample_time":
            dt = base.simulation.dt
            for Ts in a.values:
                k = dt / Ts
                if Ts > dt * (1 + 1e-9) or abs(k - round(k)) > 1e-9 * k:
                    raise error(f"axes.{a.path}", f"{Ts!r} s does not divide the output step "
                                f"simulation.dt = {dt!r} s (dt / Ts = {k!r}); use values dt / k "
                                f"for whole k", where)
        elif a.path == "measurement.noise_std" and np.any(a.values < 0):
            raise error(f"axes.{a.path}", "noise standard deviations must be >= 0", where)
        elif a.path == "actuator.tau_max":
            if np.any(a.values <= 0):
                raise error(f"axes.{a.path}", "torque limits must be > 0", where)
            if base.actuator.tau_max is None:
                raise error(f"axes.{a.path}", "set actuator.tau_max in the base config (any "
                            "value: the axis replaces it) so the saturation is compiled in",
                            where)


def load_sweep_config(path, overrides: Iterable[str] = ()) -> SweepConfig:
    """Load, override and validate a sweep file; its ``base:`` path is relative to the file.
    Raises :class:`ConfigError` (one line, ``file:line: key.path: problem``)."""
    try:
        raw = _yaml.load_file(path, require_mapping=True)
    except _yaml.YAMLInputError as e:
        raise ConfigError(e.problem, location=e.location) from None
    src = os.fspath(path)
    return sweep_from_mapping(raw, os.path.dirname(os.path.abspath(src)), overrides, source=src)


def load_sweep_string(text: str, base_dir: str = ".", overrides: Iterable[str] = (),
                      source: str = "<sweep>") -> SweepConfig:
    try:
        raw = _yaml.load_string(text, source=source, require_mapping=True)
    except _yaml.YAMLInputError as e:
        raise ConfigError(e.problem, location=e.location) from None
    return sweep_from_mapping(raw, base_dir, overrides, source=None)


# --- fingerprint and resolved YAML --------------------------------------------------------

def _plain(x):
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return [_plain(v) for v in x.tolist()]
    if isinstance(x, np.generic):
        return x.item()
    return x


def config_dict(cfg: SweepConfig) -> dict:
    """The canonical result-affecting content (what :func:`sweep_fingerprint` hashes; the
    store diffs it key by key): the resolved base (less its name/description), the axes'
    paths and values in order, combine, the IC spec, the verdict, thm3 and engine.substeps.
    Not: names, descriptions, file paths, chunk_size, device count, axis spacing labels."""
    base = drop_continuous_unused(to_dict(cfg.base), sample_time_too=True)
    base.pop("name", None)
    base.pop("description", None)
    # robots from a description (docs/robots.md): keys left at None are left out (the
    # fingerprint of a built-in family's sweep stays what it was before they existed), and a
    # URDF counts by its content (urdf_sha256), not by its path
    rob = base["robots"]
    for k in ("urdf", "base_link", "tip_link", "urdf_sha256", "gravity", "dh", "links"):
        if rob.get(k) is None:
            rob.pop(k, None)
    if rob.get("urdf_sha256"):
        rob.pop("urdf", None)
    return _plain({
        "version": FINGERPRINT_VERSION,
        "base": base,
        "axes": [{"path": a.path, "values": a.values} for a in cfg.axes],
        "combine": cfg.combine,
        "initial": dataclasses.asdict(cfg.initial),
        "verdict": dataclasses.asdict(cfg.base.verdict),
        "thm3": dataclasses.asdict(cfg.thm3),
        "engine": {"substeps": cfg.engine.substeps},
    })


def _canonical_json(d) -> str:
    return json.dumps(d, sort_keys=True, separators=(",", ":"), allow_nan=False)


def sweep_fingerprint(cfg: SweepConfig) -> str:
    """sha256 (hex, first 16 digits) of the canonical JSON of :func:`config_dict`."""
    return hashlib.sha256(_canonical_json(config_dict(cfg)).encode()).hexdigest()[:16]


def dump_sweep_yaml(cfg: SweepConfig) -> str:
    """A self-contained resolved sweep file (inline resolved base, no ``set:``) that loads back
    to the same fingerprint (docs/reliability.md, "Config change"; test C12)."""
    d = {
        "name": cfg.name,
        "description": cfg.description,
        "base": to_dict(cfg.base, applied_only=True),
        "axes": {a.path: {a.spacing: list(a.args)} for a in cfg.axes},
        "combine": cfg.combine,
        "initial": dataclasses.asdict(cfg.initial),
        "thm3": dataclasses.asdict(cfg.thm3),
        "engine": dataclasses.asdict(cfg.engine),
    }
    head = ("# jaxsync resolved sweep: base inlined with set:/verdict:/engine.substeps applied, "
            "defaults filled\n")
    return head + _yaml.dump(_plain(d))


# --- index space ---------------------------------------------------------------------------

def axis_lengths(cfg: SweepConfig) -> tuple:
    return tuple(len(a) for a in cfg.axes)


def n_gain_points(cfg: SweepConfig) -> int:
    lens = axis_lengths(cfg)
    if not lens:
        return 1
    return lens[0] if cfg.combine == "zip" else math.prod(lens)


def n_ic(cfg: SweepConfig) -> int:
    return len(cfg.initial.radii) * cfg.initial.count


def n_total(cfg: SweepConfig) -> int:
    return n_gain_points(cfg) * n_ic(cfg)


def grid_shape(cfg: SweepConfig) -> tuple:
    """(axis lengths..., n_ic) for grid, (n_points, n_ic) for zip."""
    if cfg.combine == "zip":
        return (n_gain_points(cfg), n_ic(cfg))
    return axis_lengths(cfg) + (n_ic(cfg),)


def dims(cfg: SweepConfig) -> tuple:
    """Dimension names matching :func:`grid_shape`: axis short names (or ``point``), ``ic``."""
    if cfg.combine == "zip":
        return ("point", "ic")
    return tuple(a.name for a in cfg.axes) + ("ic",)


def gain_values(cfg: SweepConfig, gain_index) -> dict:
    """{axis path: values at each gain index} (vectorised; lexicographic with the first axis
    outermost for grid, the same index into every axis for zip)."""
    idx = np.asarray(gain_index, dtype=np.int64)
    n = n_gain_points(cfg)
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise IndexError(f"gain index out of range 0..{n - 1}")
    if not cfg.axes:
        return {}
    if cfg.combine == "zip":
        return {a.path: a.values[idx] for a in cfg.axes}
    sub = np.unravel_index(idx, axis_lengths(cfg))
    return {a.path: a.values[s] for a, s in zip(cfg.axes, sub)}


def ic_radii(spec: InitialSpec) -> np.ndarray:
    """Radius of each IC index c (n_ic,), float64."""
    return np.repeat(np.asarray(spec.radii, np.float64), spec.count)


# --- initial conditions (pure JAX) ---------------------------------------------------------

def ic_root_key(spec: InitialSpec):
    import jax
    return jax.random.PRNGKey(spec.seed)


def ic_radius_direction(spec: InitialSpec, c):
    """IC index c -> (radius index, direction index), c = r_idx * count + d_idx."""
    return c // spec.count, c % spec.count


def sample_ic(spec: InitialSpec, root_key, c, p: int, n: int, dtype, q_dot_d0=None):
    """The initial condition with index c: (xi, radius).

    xi: (4, p, n) blocks (e, e_dot, q_tilde, z) [rad, rad/s]; radius: () of ``dtype``. The
    direction of IC c = r_idx * count + d_idx is drawn from ``fold_in(root_key, d_idx)``: the
    same however the indices are chunked, and the same direction at every radius.
    - full: a direction uniform on the unit sphere of R^{4pn} (a normalised Gaussian), each
      block times its nominal scale, times the radius (so ||xi / scale|| = radius).
    - realistic (q_hat(0) = q(0), v_hat(0) = 0; docs/sweeps.md#initial-condition-families):
      (e, e_dot) uniform on the unit sphere of R^{2pn}, times scale and radius; q_tilde = 0 and z =
      q_dot(0) = q_dot_d(0) + e_dot (pass ``q_dot_d0``; default 0). The radius is that of the (e,
      e_dot) part.
      :func:`state_from_xi` sets q_hat = q, v_hat = 0 for this family whatever xi's last blocks.
    Pure JAX: jit/vmap over c (``spec``, p, n, dtype are static).
    """
    import jax
    import jax.numpy as jnp

    from .._fixed_order import fsum  # chunk-size independent rounding (docs/reliability.md)

    r_idx, d_idx = ic_radius_direction(spec, c)
    radius = jnp.asarray(spec.radii, dtype)[r_idx]
    # Keyed by the DIRECTION index: every radius reuses the same directions, so the grid
    # gives the converged fraction per direction and radius (critical radii: step 5 of
    # docs/sweeps.md, "An honest procedure for empirical regions").
    key = jax.random.fold_in(root_key, d_idx)
    sc = spec.scale
    if spec.family == "full":
        g = jax.random.normal(key, (4, p, n), dtype)
        d = g / jnp.sqrt(fsum(g * g))
        scale = jnp.asarray([sc.e, sc.e_dot, sc.q_tilde, sc.z], dtype)[:, None, None]
        return d * scale * radius, radius
    g = jax.random.normal(key, (2, p, n), dtype)
    d = g / jnp.sqrt(fsum(g * g))
    ee = d * jnp.asarray([sc.e, sc.e_dot], dtype)[:, None, None] * radius
    qd0 = jnp.zeros((p, n), dtype) if q_dot_d0 is None else \
        jnp.broadcast_to(jnp.asarray(q_dot_d0, dtype), (p, n))
    xi = jnp.stack([ee[0], ee[1], jnp.zeros((p, n), dtype), qd0 + ee[1]])
    return xi, radius


def sample_ics(spec: InitialSpec, root_key, cs, p: int, n: int, dtype, q_dot_d0=None):
    """:func:`sample_ic` vmapped over an index array ``cs``: (xi (N, 4, p, n), radius (N,))."""
    import jax
    return jax.vmap(lambda c: sample_ic(spec, root_key, c, p, n, dtype, q_dot_d0))(cs)


def state_from_xi(trajectory, xi, family: str):
    """State from error-space xi (4, p, n): q = q_d(0) + e, q_dot = q_dot_d(0) + e_dot,
    q_hat = q - q_tilde, v_hat = q_dot - z; realistic: q_hat = q, v_hat = 0."""
    import jax.numpy as jnp

    from ..types import State
    if family not in IC_FAMILIES:
        raise ValueError(f"family must be one of {IC_FAMILIES}, got {family!r}")
    q_d, q_dot_d, _ = trajectory.evaluate(jnp.zeros((), xi.dtype))
    q = q_d + xi[0]
    q_dot = q_dot_d + xi[1]
    if family == "realistic":
        return State(q=q, q_dot=q_dot, q_hat=q, v_hat=jnp.zeros_like(q))
    return State(q=q, q_dot=q_dot, q_hat=q - xi[2], v_hat=q_dot - xi[3])


# --- size guard (docs/sweeps.md#axes; test A9 of docs/reliability.md) ---------------------

def _n_steps(cfg: SweepConfig) -> int:
    return int(round(cfg.base.simulation.T / cfg.base.simulation.dt))


def _state_numbers(cfg: SweepConfig) -> int:
    return 4 * cfg.base.robots.count * joint_count(cfg.base)


def estimate(cfg: SweepConfig, substeps: int) -> dict:
    """Sizes from Python ints (nothing allocated): n_total, bytes_results (n_total x
    len(RESULT_FIELDS) float64 numbers), bytes_per_chunk (chunk results + RK4 working state), est_seconds
    (n_total x n_steps x substeps / THROUGHPUT_STEPS_PER_S)."""
    N = n_total(cfg)
    chunk = min(cfg.engine.chunk_size, N)
    steps = _n_steps(cfg) * int(substeps)
    return {
        "n_total": N,
        "bytes_results": N * len(RESULT_FIELDS) * 8,
        "bytes_per_chunk": chunk * (len(RESULT_FIELDS) * 8
                                    + _state_numbers(cfg) * 8 * _WORK_COPIES),
        "est_seconds": N * steps / THROUGHPUT_STEPS_PER_S,
    }


def _fmt_bytes(b: float) -> str:
    for unit, f in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if b >= f:
            return f"{b / f:.3g} {unit}"
    return f"{int(b)} B"


def _fmt_seconds(s: float) -> str:
    for unit, f in (("years", 365.25 * 86400), ("days", 86400), ("h", 3600), ("min", 60)):
        if s >= f:
            return f"{s / f:.2g} {unit}"
    return f"{s:.2g} s"


def check_size(cfg: SweepConfig, allow_large: bool = False, max_points: int = 2_000_000,
               free_bytes: Optional[int] = None, substeps: Optional[int] = None,
               out_dir: Optional[str] = None) -> dict:
    """Refuse a sweep with more than ``max_points`` runs, or whose results would not fit the
    free disk (``free_bytes``, default ``shutil.disk_usage(out_dir or '.')``), unless
    ``allow_large``. Pure integer arithmetic (< 1 ms, no allocation). ``substeps`` defaults to
    ``cfg.engine.substeps`` (auto counts as 1: the time estimate is then a lower bound).
    Returns :func:`estimate`'s dict."""
    if substeps is None:
        substeps = cfg.engine.substeps if isinstance(cfg.engine.substeps, int) else 1
    est = estimate(cfg, substeps)
    where = os.path.abspath(out_dir or ".")
    if free_bytes is None:
        probe = where
        while not os.path.exists(probe) and os.path.dirname(probe) != probe:
            probe = os.path.dirname(probe)
        try:
            free_bytes = shutil.disk_usage(probe).free
        except OSError:
            free_bytes = None
    N = est["n_total"]
    too_many = N > max_points
    no_room = free_bytes is not None and est["bytes_results"] > free_bytes
    if (too_many or no_room) and not allow_large:
        parts = [f"{a.path} {len(a)}" for a in cfg.axes]
        if cfg.combine == "zip" and cfg.axes:
            parts = [f"zip of {n_gain_points(cfg)} points ({', '.join(a.path for a in cfg.axes)})"]
        parts.append(f"{n_ic(cfg)} ICs (initial.radii x initial.count)")
        room = (f" vs {_fmt_bytes(free_bytes)} free on {where}" if free_bytes is not None else "")
        why = (f"more than --max-points {max_points}" if too_many else "not enough disk space")
        raise ConfigError(
            f"sweep has {N} points ({' x '.join(parts)}; est. {_fmt_bytes(est['bytes_results'])}"
            f" of results{room}, est. {_fmt_seconds(est['est_seconds'])} at "
            f"{THROUGHPUT_STEPS_PER_S:.0e} RK4 steps/s): {why}; pass --allow-large (or raise "
            "--max-points) to run it anyway", key="axes")
    return est
