"""Run configuration: YAML -> validated, frozen dataclasses.

The schema is the dataclasses below. Every field carries metadata used by the validator:
  - ``kind``: "float", "int", "bool", "str", "array" (nested list of floats or a scalar to
    broadcast), "section" (a nested dataclass), "any" (passed through unvalidated, locations
    kept, for a schema whose own code checks the value, e.g. the sweep file's ``axes``)
  - ``check``: "positive", "nonneg", "finite" (all numbers are always required finite)
  - ``choices`` for str; ``shape`` for arrays, with symbols 'p' (robots) and 'n' (joints), e.g.
    ("p", "n"); an array field accepts any prefix-broadcastable value (a scalar, a list of p, a
    list of n per robot …) as documented per field.
  - ``doc``: one line for error messages and docs.
  - optional: ``max`` (an upper bound for int/float); ``accepts`` (for arrays: the sub-shapes a
    value may have, default: a scalar, one list per fixed axis, the full shape; see
    ``validate``); for mappings ``keys`` (the allowed names), ``value_shape`` and
    ``value_accepts`` (each value is then an array of that shape).

Config never reaches compute: ``jaxsync.build`` turns a RunConfig into pytrees.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Optional

from .codes import (CONTROLLERS, FAMILY_DOF, OBSERVER_STARTS, ROBOT_FAMILY_NAMES, TOPOLOGIES,
                    TRAJECTORY_KINDS)

__all__ = ["RunConfig", "ConfigError", "load_run_config", "apply_overrides", "to_dict"]


def _f(default, kind, doc, **meta):
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: default, metadata=dict(kind=kind, doc=doc, **meta))
    return field(default=default, metadata=dict(kind=kind, doc=doc, **meta))


def _section(cls, doc):
    return field(default_factory=cls, metadata=dict(kind="section", doc=doc))


@dataclass(frozen=True)
class RobotsConfig:
    family: str = _f("pelican", "str", "robot model family",
                     choices=ROBOT_FAMILY_NAMES)
    count: int = _f(2, "int", "number of robots p (>= 2)", check="min2", max=1000)
    # Per-robot parameter overrides of the family defaults: a mapping name -> scalar applied to
    # all robots, or name -> list of p values (heterogeneous teams).
    params: Optional[dict] = _f(None, "mapping", "model parameter overrides (name: value or list of p)")
    friction: Optional[dict] = _f(None, "mapping",
                                  "plant friction (3): B_v, B_f1, w1, B_f2, w2; each a scalar, a list "
                                  "of n, or p lists of n",
                                  keys=("B_v", "B_f1", "w1", "B_f2", "w2"), value_shape=("p", "n"),
                                  value_accepts=((), ("n",), ("p", "n")))


@dataclass(frozen=True)
class ModelConfig:
    """The controller's model of the plant (exact when all scales are 1)."""

    mass_scale: float = _f(1.0, "float", "factor on the plant's inertial parameters", check="positive")
    friction_scale: float = _f(1.0, "float", "factor on the plant's friction parameters", check="nonneg")
    params: Optional[dict] = _f(None, "mapping", "explicit model parameters (override the scaled plant)")


@dataclass(frozen=True)
class TrajectoryConfig:
    kind: str = _f("pelican_benchmark", "str", "desired trajectory family",
                   choices=TRAJECTORY_KINDS)
    # pelican_benchmark: q_d = (b + c sin(omega t)) (1 - exp(-a t^3)), each (n,)
    b: Optional[list] = _f(None, "array", "pelican_benchmark offset b [rad]", shape=("n",))
    c: Optional[list] = _f(None, "array", "pelican_benchmark amplitude c [rad]", shape=("n",))
    omega: Optional[list] = _f(None, "array", "pelican_benchmark frequency [rad/s]", shape=("n",))
    a: Optional[list] = _f(None, "array", "pelican_benchmark start-up rate a [1/s^3]", shape=("n",),
                           check="positive")
    # sinusoids: q_d = offset + sum_m amp sin(freq t + phase); amp/freq/phase (n, m)
    offset: Optional[list] = _f(None, "array", "sinusoids/constant offset [rad]", shape=("n",))
    amp: Optional[list] = _f(None, "array", "sinusoid amplitudes [rad]", shape=("n", "m"))
    freq: Optional[list] = _f(None, "array", "sinusoid frequencies [rad/s]", shape=("n", "m"))
    phase: Optional[list] = _f(None, "array", "sinusoid phases [rad]", shape=("n", "m"))


@dataclass(frozen=True)
class CouplingConfig:
    topology: str = _f("all_to_all", "str", "coupling graph",
                       choices=TOPOLOGIES)
    master: int = _f(0, "int", "master robot index for master_slave", check="nonneg")
    matrix: Optional[list] = _f(None, "array", "explicit K_ij pattern, p x p (or p x p x n), >= 0",
                                shape=("p", "p", "n"), check="nonneg",
                                accepts=(("p", "p"), ("p", "p", "n")))


#: Most RK4 substeps per dt a config may ask for (the step count is a 32-bit integer inside the
#: simulator; a step this fine is never needed at a sensible dt).
MAX_SUBSTEPS = 2**16
#: Largest gain (K_p, K_d, mu1, mu2, coupling, a sweep's scale): float64 cannot represent the
#: closed loop beyond it (the Jacobian's entries, the squares and products of gains in the
#: Theorem 3 bounds (43)-(44) overflow near 1e154); gains up to this bound that RK4 cannot
#: integrate at the configured step are run and labelled (docs/status.md), not refused.
MAX_GAIN = 1e100
_GAIN_WHY = "larger gains overflow float64 in the closed loop and the Theorem 3 bounds"


@dataclass(frozen=True)
class GainsConfig:
    K_p: Any = _f(10.0, "array", "proportional gain k_p per robot [N m/rad]", shape=("p",),
                  check="positive", max=MAX_GAIN, max_why=_GAIN_WHY)
    K_d: Any = _f(1.0, "array", "derivative gain k_d per robot [N m s/rad]", shape=("p",),
                  check="positive", max=MAX_GAIN, max_why=_GAIN_WHY)
    mu1: float = _f(50.0, "float", "observer gain mu1 [1/s]", check="positive", max=MAX_GAIN,
                    max_why=_GAIN_WHY)
    mu2: float = _f(6700.0, "float", "observer gain mu2 [1/s^2]", check="positive",
                    max=MAX_GAIN, max_why=_GAIN_WHY)
    coupling: float = _f(1.0, "float", "coupling gain k multiplying the topology pattern",
                         check="nonneg", max=MAX_GAIN, max_why=_GAIN_WHY)
    friction_compensation: bool = _f(True, "bool", "add f(v_hat) to the torque as in (47)")


@dataclass(frozen=True)
class ControllerConfig:
    type: str = _f("observer", "str", "controller", choices=CONTROLLERS)


@dataclass(frozen=True)
class DisturbanceConfig:
    d0: Any = _f(0.0, "array", "constant torque per robot and joint [N m]", shape=("p", "n"))
    amp: Any = _f(0.0, "array", "sinusoidal torque amplitude [N m]", shape=("p", "n"))
    omega: Any = _f(0.0, "array", "sinusoidal torque frequency [rad/s]", shape=("p", "n"),
                    check="nonneg")
    phase: Any = _f(0.0, "array", "sinusoidal torque phase [rad]", shape=("p", "n"))


@dataclass(frozen=True)
class InitialConfig:
    """Initial state as errors with respect to q_d(0), q_dot_d(0)."""

    e0: Any = _f(0.0, "array", "q_i(0) - q_d(0) [rad]", shape=("p", "n"))
    e_dot0: Any = _f(0.0, "array", "q_dot_i(0) - q_dot_d(0) [rad/s]", shape=("p", "n"))
    observer: str = _f("measured", "str",
                       "observer start: measured (q_hat=q, v_hat=0), exact (q_hat=q, v_hat=q_dot), "
                       "or explicit (q_tilde0, z0 below)", choices=OBSERVER_STARTS)
    q_tilde0: Any = _f(0.0, "array", "q(0) - q_hat(0) [rad] (observer: explicit)", shape=("p", "n"))
    z0: Any = _f(0.0, "array", "q_dot(0) - v_hat(0) [rad/s] (observer: explicit)", shape=("p", "n"))


@dataclass(frozen=True)
class SimulationConfig:
    T: float = _f(10.0, "float", "horizon [s]", check="positive")
    dt: float = _f(1.0e-3, "float", "output/metric step [s]", check="positive")
    substeps: Any = _f("auto", "int_or_auto", "RK4 steps per dt, or auto (from the gains)",
                       max=MAX_SUBSTEPS)
    record_every: int = _f(10, "int", "keep every k-th dt step in the trajectory file",
                           check="positive")
    precision: str = _f("float64", "str", "floating point precision", choices=("float64", "float32"))
    blowup_cap: float = _f(1.0e10, "float", "|state| above this counts as a blow-up", check="positive")


@dataclass(frozen=True)
class VerdictConfig:
    tol_abs: float = _f(1.0e-3, "float", "converged if final ||e|| <= tol_abs + tol_rel ||e(0)|| [rad]",
                        check="positive")
    tol_rel: float = _f(1.0e-3, "float", "relative part of the convergence tolerance", check="nonneg")
    window: float = _f(1.0, "float", "final window over which the tolerance must hold [s]",
                       check="positive")


@dataclass(frozen=True)
class RunConfig:
    name: str = _f("run", "str", "name of the study")
    description: str = _f("", "str", "free text")
    robots: RobotsConfig = _section(RobotsConfig, "the robot team")
    model: ModelConfig = _section(ModelConfig, "the controller's model of the plant")
    trajectory: TrajectoryConfig = _section(TrajectoryConfig, "the shared desired trajectory")
    coupling: CouplingConfig = _section(CouplingConfig, "coupling topology")
    gains: GainsConfig = _section(GainsConfig, "controller and observer gains")
    controller: ControllerConfig = _section(ControllerConfig, "controller kind")
    disturbance: DisturbanceConfig = _section(DisturbanceConfig, "external torques")
    initial: InitialConfig = _section(InitialConfig, "initial errors")
    simulation: SimulationConfig = _section(SimulationConfig, "integration")
    verdict: VerdictConfig = _section(VerdictConfig, "verdict thresholds")


# =============================================================================================
# Validation. Everything below is driven by the field metadata above, so another schema (the
# sweep file) can reuse ``validate``/``apply_overrides`` and register its own cross-field rules
# with ``register_rules``.
# =============================================================================================

import difflib
import functools
import math
import numbers
import re
from typing import Callable, Iterable, Mapping, Sequence

from . import _yaml

__all__ += ["validate", "dump_yaml", "register_rules", "RobotsConfig",
            "ModelConfig", "TrajectoryConfig", "CouplingConfig", "GainsConfig", "ControllerConfig",
            "DisturbanceConfig", "InitialConfig", "SimulationConfig", "VerdictConfig"]

#: T/dt must be an integer within this relative tolerance (the fixed-step grid must end at T);
#: 1e-9 absorbs binary rounding of decimal steps such as 10 / 0.001 = 10000.000000000002.
STEP_RATIO_RTOL = 1e-9
#: Most fixed steps T/dt a run may have; beyond this the horizon or step is surely a typo (and
#: T/dt may not even be representable as an integer step count).
MAX_STEPS = 1e12
#: Largest array a broadcast may produce (p x p x n numbers); refuses absurd sizes up front.
MAX_ARRAY_ELEMENTS = 1_000_000
#: Deepest nesting of a numeric array in a config (the schema has at most 3 axes).
MAX_ARRAY_RANK = 8
_INT64_MAX = 2**63 - 1

_KINDS = ("float", "int", "bool", "str", "array", "section", "mapping", "int_or_auto", "any")
_RULES = {
    "positive": (lambda x: x > 0, "must be > 0"),
    "nonneg": (lambda x: x >= 0, "must be >= 0"),
    "min2": (lambda x: x >= 2, "must be >= 2"),
    "finite": (lambda x: True, ""),  # every number is required finite anyway
}
_AXIS_WORDS = {"p": "robot", "n": "joint", "m": "term"}


class ConfigError(Exception):
    """A bad configuration. ``str(err)`` is one line: ``[file:line: ]key.path: problem``.

    Attributes: ``key`` (dotted key path or None), ``location`` (``"file:line"``, an override
    description, or None) and ``problem`` (the message without the location).
    """

    def __init__(self, problem: str, key: Optional[str] = None, location: Optional[str] = None):
        self.problem = " ".join(str(problem).split())
        self.key = key
        self.location = location
        super().__init__(f"{location}: {self.problem}" if location else self.problem)

    @property
    def message(self) -> str:
        return str(self)


def _err(key: Optional[str], problem: str, loc: Optional[str]) -> ConfigError:
    return ConfigError(f"{key}: {problem}" if key else problem, key=key, location=loc)


# --- describing values in messages ------------------------------------------------------------

def _short(text: str, limit: int = 60) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _describe(v) -> str:
    if isinstance(v, bool):
        return (f"a boolean ({'true' if v else 'false'}; YAML reads yes/no/on/off/true/false as "
                "booleans)")
    if v is None:
        return "null"
    if isinstance(v, str):
        hint = ""
        if re.fullmatch(r"[-+]?0[0-9]+", v):
            hint = " (a number with a leading zero is ambiguous in YAML; drop the zero, or write " \
                   "0o... for octal)"
        elif re.fullmatch(r"[-+]?[0-9][0-9_]*(\.[0-9_]*)?([eE][-+]?[0-9]+)?", v) and "_" in v:
            hint = " (write the number without underscores)"
        elif re.fullmatch(r"[-+]?[0-9]+(:[0-5]?[0-9])+(\.[0-9]*)?", v):
            hint = " (YAML 1.1 would read this as base-60; quote it or write a plain number)"
        return _short(repr(v)) + hint
    if isinstance(v, Mapping):
        return "a mapping " + _short(repr(dict(v)))
    if isinstance(v, (list, tuple)):
        return "a list " + _short(repr(list(v)))
    return _short(repr(v))


def _fmt_num(x) -> str:
    return repr(x) if isinstance(x, (int, float)) else str(x)


def _suggest(word, options: Iterable[str]) -> Optional[str]:
    options = list(options)
    if not isinstance(word, str) or not options:
        return None
    norm = lambda s: s.lower().replace("_", "").replace("-", "")  # noqa: E731
    for o in options:
        if norm(o) == norm(word):
            return o
    m = difflib.get_close_matches(word, options, n=1, cutoff=0.6)
    if m:
        return m[0]
    by_norm = {norm(o): o for o in options}
    m = difflib.get_close_matches(norm(word), list(by_norm), n=1, cutoff=0.6)
    return by_norm[m[0]] if m else None


def _unknown_key(full: str, key, options: Sequence[str], loc: Optional[str]) -> ConfigError:
    s = _suggest(key, options)
    hint = f"did you mean {s}?" if s else f"valid keys: {', '.join(options)}"
    return ConfigError(f"unknown key {full} ({hint})", key=full, location=loc)


# --- the schema -----------------------------------------------------------------------------

def _section_cls(f):
    return f.default_factory


@functools.lru_cache(maxsize=None)
def _check_schema(cls) -> bool:
    """Assert the schema's metadata is well formed (a bug there is an internal error, not a
    ConfigError)."""
    assert dataclasses.is_dataclass(cls), cls
    for f in dataclasses.fields(cls):
        m = f.metadata
        kind = m.get("kind")
        assert kind in _KINDS, (cls.__name__, f.name, kind)
        assert m.get("check") in (None, *_RULES), (cls.__name__, f.name, m.get("check"))
        if kind == "section":
            _check_schema(_section_cls(f))
        if kind == "array":
            _check_accepts(m["shape"], m.get("accepts"), (cls.__name__, f.name))
        if kind == "mapping" and "value_shape" in m:
            _check_accepts(m["value_shape"], m.get("value_accepts"), (cls.__name__, f.name))
        if kind == "str" and "choices" in m:
            assert f.default in m["choices"], (cls.__name__, f.name)
    return True


def _check_accepts(shape, accepts, where):
    assert isinstance(shape, tuple) and shape, where
    for acc in _accepts(shape, accepts):
        j = 0
        for s in acc:  # each accepted form is a subsequence of the full shape
            while j < len(shape) and shape[j] != s:
                j += 1
            assert j < len(shape), (where, acc)
            j += 1


def _accepts(shape: tuple, accepts) -> tuple:
    """Accepted sub-shapes of an array field. Default: a scalar, a flat list along each fixed
    axis (p or n; for a rank-1 shape that is the full shape), and the full shape."""
    if accepts is not None:
        return tuple(tuple(a) for a in accepts)
    out = [()]
    if len(shape) > 1:
        out += [(s,) for s in shape if s in ("p", "n")]
    out.append(tuple(shape))
    return tuple(dict.fromkeys(out))


def register_rules(cls, dims: Callable[[dict], dict], checks: Callable[..., None]) -> None:
    """Give schema class ``cls`` shape dimensions and cross-field checks.

    ``dims(tree) -> {"p": 2, "n": 2}`` reads the validated (not yet broadcast) values of one
    ``cls`` subtree; ``checks(tree, path, where)`` raises ConfigError; ``where(key)`` gives the
    location of a relative key path such as ``"simulation.dt"``. Arrays in the subtree are
    broadcast between the two calls.
    """
    _RULES_BY_CLS[cls] = (dims, checks)


_RULES_BY_CLS: dict = {}


# --- phase 1: types, values and sign checks, field by field ---------------------------------

class _Arr:
    """A validated numeric array waiting for its shape check and broadcast."""

    __slots__ = ("key", "loc", "shape", "value", "spec", "accepts", "scope")

    def __init__(self, key, loc, shape, value, spec, accepts, scope):
        self.key, self.loc, self.shape, self.value = key, loc, shape, value
        self.spec, self.accepts, self.scope = spec, accepts, scope


class _Ctx:
    def __init__(self):
        self.locs: dict[str, Optional[str]] = {}


def _is_number(v) -> bool:
    # bool is an int subclass: true/false (and YAML 1.1's yes/no/on/off) are not numbers.
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _to_float(v, key, loc) -> float:
    if not _is_number(v):
        raise _err(key, f"expected a number, got {_describe(v)}", loc)
    try:
        x = float(v)
    except (OverflowError, ValueError):
        raise _err(key, f"number too large, got {_short(repr(v))}", loc) from None
    if not math.isfinite(x):
        raise _err(key, f"must be a finite number, got {x!r}", loc)
    return x


def _apply_rule(x, meta, key, loc):
    rule = meta.get("check")
    if rule is not None:
        ok, text = _RULES[rule]
        if not ok(x):
            raise _err(key, f"{text}, got {_fmt_num(x)} ({meta.get('doc', '')})", loc)
    if "max" in meta and x > meta["max"]:
        m = meta["max"]
        bound = f"{m:g}" if isinstance(m, float) else str(m)
        raise _err(key, f"must be <= {bound}, got {_fmt_num(x)}"
                   + (f" ({meta['max_why']})" if meta.get("max_why") else ""), loc)


def _v_float(v, meta, key, loc):
    if not _is_number(v):
        raise _err(key, f"expected a number, got {_describe(v)}", loc)
    x = _to_float(v, key, loc)
    _apply_rule(x, meta, key, loc)
    return x


def _to_int(v, key, loc, what="an integer") -> int:
    if not _is_number(v):
        raise _err(key, f"expected {what}, got {_describe(v)}", loc)
    if isinstance(v, numbers.Integral):
        i = int(v)
    else:
        x = _to_float(v, key, loc)
        if x != int(x):
            raise _err(key, f"expected {what}, got {x!r} (has a fractional part)", loc)
        i = int(x)
    if abs(i) > _INT64_MAX:
        raise _err(key, f"integer out of range, got {_short(repr(i))}", loc)
    return i


def _v_int(v, meta, key, loc):
    i = _to_int(v, key, loc)
    _apply_rule(i, meta, key, loc)
    return i


def _v_int_or_auto(v, meta, key, loc):
    what = "a positive integer or 'auto'"
    if v == "auto" and isinstance(v, str):
        return "auto"
    if isinstance(v, str):
        s = _suggest(v, ["auto"])
        raise _err(key, f"expected {what}, got {_describe(v)}" + (f" (did you mean {s}?)" if s
                                                                     else ""), loc)
    i = _to_int(v, key, loc, what)
    if i <= 0:
        raise _err(key, f"expected {what}, got {i}", loc)
    _apply_rule(i, meta, key, loc)
    return i


def _v_bool(v, meta, key, loc):
    if not isinstance(v, bool):
        raise _err(key, f"expected true or false, got {_describe(v)}", loc)
    return v


def _v_str(v, meta, key, loc):
    if not isinstance(v, str):
        hint = " (quote the value if you meant the text)" if _is_number(v) else ""
        raise _err(key, f"expected a string, got {_describe(v)}{hint}", loc)
    choices = meta.get("choices")
    if choices is not None and v not in choices:
        s = _suggest(v, choices)
        raise _err(key, f"{v!r} is not one of {', '.join(choices)}"
                   + (f" (did you mean {s}?)" if s else ""), loc)
    return v


def _parse_numeric(v, key, loc, depth=0):
    """A number or a (nested, rectangular) list of numbers -> (shape, floats as nested lists)."""
    if _is_number(v):
        return (), _to_float(v, key, loc)
    if hasattr(v, "tolist") and not isinstance(v, (str, bytes)):  # numpy arrays from callers
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        if not v:
            raise _err(key, "expected a number or a list of numbers, got an empty list", loc)
        if depth >= MAX_ARRAY_RANK:
            raise _err(key, f"list nested deeper than {MAX_ARRAY_RANK} levels", loc)
        parts = [_parse_numeric(x, f"{key}[{i}]", loc, depth + 1) for i, x in enumerate(v)]
        shapes = [s for s, _ in parts]
        for i, s in enumerate(shapes):
            if s != shapes[0]:
                raise _err(key, "ragged nested list: element 0 has shape "
                           f"{_fmt_shape(shapes[0])} but element {i} has shape {_fmt_shape(s)}",
                           loc)
        return (len(v),) + shapes[0], [x for _, x in parts]
    if depth == 0:
        raise _err(key, f"expected a number or a list of numbers, got {_describe(v)}", loc)
    raise _err(key, f"expected a number, got {_describe(v)}", loc)


def _check_elements(value, meta, key, loc):
    if isinstance(value, list):
        for i, x in enumerate(value):
            _check_elements(x, meta, f"{key}[{i}]", loc)
    else:
        _apply_rule(value, meta, key, loc)


def _fmt_shape(shape) -> str:
    if shape == ():
        return "()"
    return "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def _v_array(v, meta, key, loc, scope, spec=None, accepts=None):
    spec = tuple(spec if spec is not None else meta["shape"])
    accepts = _accepts(spec, accepts if accepts is not None else meta.get("accepts"))
    shape, value = _parse_numeric(v, key, loc)
    _check_elements(value, meta, key, loc)
    return _Arr(key, loc, shape, value, spec, accepts, scope)


def _v_mapping(v, meta, key, loc, scope):
    if not isinstance(v, Mapping):
        raise _err(key, f"expected a mapping of name: number (or list of numbers), got "
                   f"{_describe(v)}", loc)
    names = meta.get("keys")
    out = {}
    for name, x in v.items():
        full = f"{key}.{name}"
        xloc = _key_loc(v, name, loc)
        if not isinstance(name, str):
            raise _err(key, f"key {name!r} is not a name (YAML reads yes/no/on/off as booleans "
                       "and bare numbers as numbers; quote it)", xloc)
        if names is not None and name not in names:
            raise _unknown_key(full, name, names, xloc)
        if x is None:
            raise _err(full, "expected a number or a list of numbers, got null", xloc)
        if "value_shape" in meta:
            out[name] = _v_array(x, {"check": meta.get("value_check")}, full, xloc, scope,
                                 spec=meta["value_shape"], accepts=meta.get("value_accepts"))
        else:
            out[name] = _parse_numeric(x, full, xloc)[1]
    return out


def _key_loc(data, key, fallback):
    if isinstance(data, _yaml.LineDict):
        return data.key_locs.get(key, data.loc or fallback)
    return fallback


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _v_section(cls, data, path: str, loc: Optional[str], ctx: _Ctx) -> dict:
    """Validate one section -> dict of normalised values (nested sections as dicts)."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise _err(path or None, f"expected a mapping (a section with keys), got {_describe(data)}",
                   loc)
    if isinstance(data, _yaml.LineDict) and data.loc:
        loc = data.loc
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for k in data:
        kloc = _key_loc(data, k, loc)
        if not isinstance(k, str):
            raise _err(path or None, f"key {k!r} is not a name (YAML reads yes/no/on/off as "
                       "booleans and bare numbers as numbers; quote it)", kloc)
        if k not in fields:
            raise _unknown_key(_join(path, k), k, list(fields), kloc)
    tree = {}
    for name, f in fields.items():
        key = _join(path, name)
        meta = f.metadata
        kind = meta["kind"]
        if name in data:
            v, vloc = data[name], _key_loc(data, name, loc)
        elif kind == "section":
            v, vloc = {}, None
        else:  # defaults go through the same validation (and broadcast)
            v = f.default_factory() if f.default is dataclasses.MISSING else f.default
            vloc = None
        ctx.locs[key] = vloc
        if kind == "section":
            tree[name] = _v_section(_section_cls(f), v, key, vloc, ctx)
            continue
        if v is None and kind != "section":
            if f.default is None:
                tree[name] = None
                continue
            if kind in ("array", "mapping"):
                raise _err(key, "expected a number or a list of numbers, got null", vloc)
        if kind == "float":
            tree[name] = _v_float(v, meta, key, vloc)
        elif kind == "int":
            tree[name] = _v_int(v, meta, key, vloc)
        elif kind == "int_or_auto":
            tree[name] = _v_int_or_auto(v, meta, key, vloc)
        elif kind == "bool":
            tree[name] = _v_bool(v, meta, key, vloc)
        elif kind == "str":
            tree[name] = _v_str(v, meta, key, vloc)
        elif kind == "array":
            tree[name] = _v_array(v, meta, key, vloc, scope=path)
        elif kind == "mapping":
            tree[name] = _v_mapping(v, meta, key, vloc, scope=key)
        elif kind == "any":  # the schema's own code validates it (see the module docstring)
            tree[name] = v
    if cls in _RULES_BY_CLS:
        dims_fn, checks_fn = _RULES_BY_CLS[cls]
        _resolve_shapes(tree, dims_fn(tree))
        checks_fn(tree, path, lambda rel: ctx.locs.get(_join(path, rel)))
    return tree


# --- phase 2: shapes and broadcasting ---------------------------------------------------------

def _iter_arrs(tree):
    for k, v in tree.items():
        if isinstance(v, _Arr):
            yield tree, k, v
        elif isinstance(v, dict):
            yield from _iter_arrs(v)


def _accept_words(acc, dims, bound) -> str:
    if acc == ():
        return "a number"
    sizes = [dims.get(s, bound.get(s, s)) for s in acc]
    if len(acc) == 1:
        return f"a list of {sizes[0]} (one per {_AXIS_WORDS.get(acc[0], acc[0])})"
    return f"a {' x '.join(str(s) for s in sizes)} nested list"


def _resolve_shapes(tree: dict, dims: dict) -> None:
    """Check every pending array in ``tree`` against ``dims`` and broadcast it to full shape.

    Rules: a value may take any of the field's accepted sub-shapes (default: a scalar, a flat
    list along one fixed axis, or the full shape); a sub-shape is placed on the full shape's
    axes as the leftmost matching subsequence and repeated along the others. A value that
    matches two accepted forms (a flat list of 2 for shape (p, n) when p == n == 2) is rejected
    as ambiguous. Free symbols (not in ``dims``, e.g. m) take their size from the values in the
    same section, which must agree; a free axis no value fixes has size 1.
    """
    pending = list(_iter_arrs(tree))
    bound: dict = {}  # (scope, symbol) -> (size, key that fixed it)
    chosen = []
    for holder, name, arr in pending:
        matches = []
        for acc in arr.accepts:
            if len(acc) != len(arr.shape):
                continue
            bind, ok = {}, True
            for sym, size in zip(acc, arr.shape):
                if sym in dims:
                    ok = ok and dims[sym] == size
                else:
                    ok = ok and bind.setdefault(sym, size) == size
            if ok:
                matches.append((acc, bind))
        scope_bound = {s: b[0] for (sc, s), b in bound.items() if sc == arr.scope}
        full_txt = _fmt_shape(tuple(dims.get(s, scope_bound.get(s, s)) for s in arr.spec))
        got = "a number" if arr.shape == () else _fmt_shape(arr.shape)
        if not matches:
            forms = ", ".join(_accept_words(a, dims, scope_bound)
                              for a in _unambiguous(arr.accepts, dims))
            raise _err(arr.key, f"expected shape {full_txt}, got {got}; accepted: {forms}"
                       f"{_dims_note(arr.spec, dims)}", arr.loc)
        if len(matches) > 1:
            forms = " or ".join(_accept_words(a, dims, scope_bound) for a, _ in matches)
            raise _err(arr.key, f"a flat list of {arr.shape[0]} is ambiguous for shape "
                       f"{full_txt}{_dims_note(arr.spec, dims)}: it could be {forms}; write "
                       "the full nested list", arr.loc)
        acc, bind = matches[0]
        for sym, size in bind.items():
            prev = bound.get((arr.scope, sym))
            if prev is not None and prev[0] != size:
                raise _err(arr.key, f"expected shape {full_txt} ({sym} = {prev[0]} from "
                           f"{prev[1]}), got {got}", arr.loc)
            bound.setdefault((arr.scope, sym), (size, arr.key))
        chosen.append((holder, name, arr, acc))
    for holder, name, arr, acc in chosen:
        full = tuple(dims[s] if s in dims else bound.get((arr.scope, s), (1,))[0]
                     for s in arr.spec)
        if math.prod(full) > MAX_ARRAY_ELEMENTS:
            raise _err(arr.key, f"shape {_fmt_shape(full)} has more than {MAX_ARRAY_ELEMENTS} "
                       "numbers", arr.loc)
        holder[name] = _broadcast(arr.value, _positions(acc, arr.spec), full)


def _unambiguous(accepts, dims) -> list:
    """The accepted forms a value can actually use: two forms of the same size (a list of p and
    a list of n when p == n) cancel out."""
    size = lambda a: tuple(dims.get(s, s) for s in a)  # noqa: E731
    sizes = [size(a) for a in accepts]
    return [a for a, s in zip(accepts, sizes) if sizes.count(s) == 1]


def _dims_note(spec, dims) -> str:
    named = [f"{s} = {dims[s]}" for s in dict.fromkeys(spec) if s in dims]
    words = {"p": "robots", "n": "joints"}
    return (" (" + ", ".join(f"{n} {words.get(n[0], '')}".rstrip() for n in named) + ")"
            if named else "")


def _positions(acc, spec) -> tuple:
    pos, j = [], 0
    for s in acc:
        while spec[j] != s:
            j += 1
        pos.append(j)
        j += 1
    return tuple(pos)


def _broadcast(value, pos, full):
    """Nested lists of floats of shape ``full``; element I is ``value[I[pos[0]]][I[pos[1]]]..``.
    Every list is fresh (no shared rows)."""
    def build(idx):
        if len(idx) == len(full):
            x = value
            for k in pos:
                x = x[idx[k]]
            return float(x)
        return [build(idx + (i,)) for i in range(full[len(idx)])]
    return build(())


def _finalise(tree):
    """Arrays no rules resolved (validating a section on its own) keep the shape given."""
    for holder, name, arr in list(_iter_arrs(tree)):
        holder[name] = arr.value


def _build(cls, tree):
    kw = {}
    for f in dataclasses.fields(cls):
        v = tree[f.name]
        kw[f.name] = _build(_section_cls(f), v) if f.metadata["kind"] == "section" else v
    return cls(**kw)


def validate(cls, data, path: str = ""):
    """Validate ``data`` (a mapping, e.g. from the strict YAML loader) against schema ``cls``
    and return a frozen ``cls`` instance with defaults filled in and values normalised.

    Floats are Python floats, ints Python ints; arrays are nested lists of floats broadcast to
    their full shape when ``cls`` (or an enclosing section) has registered rules (RunConfig
    does; see :func:`_resolve_shapes` for the broadcast rules), else kept at the shape given.
    ``path`` prefixes key paths in messages. Raises :class:`ConfigError` on the first problem.
    """
    _check_schema(cls)
    ctx = _Ctx()
    loc = data.loc if isinstance(data, _yaml.LineDict) else None
    tree = _v_section(cls, data, path, loc, ctx)
    _finalise(tree)
    return _build(cls, tree)


# --- RunConfig's dimensions and cross-field rules --------------------------------------------

def _run_dims(tree: dict) -> dict:
    return {"p": tree["robots"]["count"], "n": FAMILY_DOF[tree["robots"]["family"]]}


def _run_checks(tree: dict, path: str, where) -> None:
    def fail(rel, problem, *also):
        loc = where(rel)
        for other in also:  # point at whichever of the keys involved the user wrote
            loc = loc or where(other)
        raise _err(_join(path, rel), problem, loc)

    sim = tree["simulation"]
    T, dt = sim["T"], sim["dt"]
    if dt > T:
        fail("simulation.dt", f"dt = {dt!r} is larger than the horizon simulation.T = {T!r}",
             "simulation.T")
    ratio = T / dt
    if not ratio <= MAX_STEPS:
        fail("simulation.T", f"T / dt = {ratio!r} steps is more than {MAX_STEPS:.0e} (T = {T!r}, "
             f"dt = {dt!r})", "simulation.dt")
    if abs(ratio - round(ratio)) > STEP_RATIO_RTOL * ratio:
        fail("simulation.T", f"T / dt = {ratio!r} is not a whole number of steps (T = {T!r}, "
             f"dt = {dt!r}); the fixed-step grid must end at T, so choose T = k dt",
             "simulation.dt")
    window = tree["verdict"]["window"]
    if window > T * (1 + STEP_RATIO_RTOL):
        fail("verdict.window", f"{window!r} s is longer than the horizon simulation.T = {T!r} s",
             "simulation.T")
    if window < dt * (1 - STEP_RATIO_RTOL):
        fail("verdict.window", f"{window!r} s is shorter than one step simulation.dt = {dt!r} s",
             "simulation.dt")
    p = tree["robots"]["count"]
    master = tree["coupling"]["master"]
    if master >= p:
        fail("coupling.master", f"robot index {master} does not exist: robots.count = {p} "
             f"(indices 0..{p - 1})", "robots.count")
    if tree["coupling"]["topology"] == "explicit" and tree["coupling"]["matrix"] is None:
        fail("coupling.matrix", "required when coupling.topology is explicit",
             "coupling.topology")
    traj = tree["trajectory"]
    if traj["kind"] == "sinusoids":
        for name in ("amp", "freq"):
            if traj[name] is None:
                fail(f"trajectory.{name}", "required when trajectory.kind is sinusoids",
                     "trajectory.kind")


register_rules(RunConfig, _run_dims, _run_checks)
_check_schema(RunConfig)


# --- overrides, loading, dumping --------------------------------------------------------------

def _copy_tree(x):
    if isinstance(x, _yaml.LineDict):
        return _yaml.LineDict({k: _copy_tree(v) for k, v in x.items()}, loc=x.loc,
                              key_locs=x.key_locs)
    if isinstance(x, Mapping):
        return _yaml.LineDict({k: _copy_tree(v) for k, v in x.items()})
    if isinstance(x, list):
        return [_copy_tree(v) for v in x]
    return x


def _relabel(x, where: str) -> None:
    """Attribute every key of an override's value to the override itself."""
    if isinstance(x, _yaml.LineDict):
        x.loc = where
        x.key_locs = {k: where for k in x}
    if isinstance(x, dict):
        for v in x.values():
            _relabel(v, where)
    elif isinstance(x, list):
        for v in x:
            _relabel(v, where)


def apply_overrides(raw: Mapping, overrides: Iterable[str] = (), cls=RunConfig) -> dict:
    """Return a copy of ``raw`` with ``key.path=value`` overrides applied (Hydra style).

    Values are parsed by the same strict YAML loader (``gains.mu2=1e4`` is a float,
    ``initial.e0=[[0.1,0],[0,0.1]]`` a nested list, ``a.b=`` is null). An override may also be
    a tuple ``(key.path, value, location)`` with the value already parsed (it is used as is;
    errors are attributed to ``location``). Key paths are checked
    against schema ``cls`` (unknown keys fail with did-you-mean); values are checked later by
    :func:`validate`, which attributes errors to ``override 'key=value'``.
    """
    _check_schema(cls)
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        raise ConfigError(f"expected a mapping to apply overrides to, got {_describe(raw)}")
    out = _copy_tree(raw)
    if isinstance(overrides, str):
        overrides = [overrides]
    for ov in overrides:
        if isinstance(ov, tuple) and len(ov) == 3:
            # (key.path, already parsed value, location): e.g. a sweep file's ``set:`` entries,
            # whose values keep their own file:line locations.
            keypath, value, where = ov
            keypath = str(keypath).strip()
            segs = keypath.split(".")
            if not keypath or any(not s for s in segs):
                raise ConfigError(f"{keypath!r}: expected a dotted key path", location=where)
            value = _copy_tree(value)
        else:
            if not isinstance(ov, str) or "=" not in ov:
                raise ConfigError(f"override {ov!r}: expected key.path=value (e.g. gains.mu2=1e4)")
            keypath, text = ov.split("=", 1)
            keypath = keypath.strip()
            where = f"override {_short(repr(ov), 80)}"
            segs = keypath.split(".")
            if not keypath or any(not s for s in segs):
                raise ConfigError("expected key.path=value with a dotted key path", location=where)
            try:
                value = _yaml.load_string(text, source=where)
            except _yaml.YAMLInputError as e:
                raise ConfigError(f"{keypath}: cannot parse the value: {e.problem}", key=keypath,
                                  location=where) from None
            _relabel(value, where)
        node, c, prefix, in_mapping = out, cls, "", False
        for i, seg in enumerate(segs):
            full = _join(prefix, seg)
            last = i == len(segs) - 1
            kind = None
            if not in_mapping:
                fields = {f.name: f for f in dataclasses.fields(c)}
                if seg not in fields:
                    raise _unknown_key(full, seg, list(fields), where)
                f = fields[seg]
                kind = f.metadata["kind"]
            if last:
                node[seg] = value
                if isinstance(node, _yaml.LineDict):
                    node.key_locs[seg] = where
                break
            if in_mapping or kind not in ("section", "mapping"):
                raise ConfigError(f"{full} is a value, not a section; write {full}=<value>",
                                  key=keypath, location=where)
            child = node.get(seg)
            if child is None:
                child = _yaml.LineDict(loc=where)
                node[seg] = child
                if isinstance(node, _yaml.LineDict):
                    node.key_locs[seg] = where
            elif not isinstance(child, Mapping):
                raise ConfigError(f"cannot set {keypath}: {full} is {_describe(child)} in the "
                                  "config, not a mapping", key=keypath, location=where)
            if kind == "section":
                c = _section_cls(f)
            else:
                in_mapping = True
            node, prefix = child, full
    return out


def load_run_config(path, overrides: Iterable[str] = ()) -> RunConfig:
    """Load, override and validate a run config file. Raises :class:`ConfigError` (one line
    with ``file:line`` and the key path) on any problem, file problems included."""
    try:
        raw = _yaml.load_file(path, require_mapping=True)
    except _yaml.YAMLInputError as e:
        raise ConfigError(e.problem, location=e.location) from None
    return validate(RunConfig, apply_overrides(raw, overrides, RunConfig))


def to_dict(cfg) -> dict:
    """Plain nested dicts/lists/scalars; ``validate(type(cfg), to_dict(cfg)) == cfg``."""
    return dataclasses.asdict(cfg)


def dump_yaml(cfg) -> str:
    """The resolved config (defaults filled, overrides applied, arrays at full shape) as YAML
    that :func:`load_run_config` reads back to an equal config."""
    head = ("# jaxsync resolved config: defaults filled in, overrides applied, arrays at full "
            "shape\n")
    return head + _yaml.dump(to_dict(cfg))
