"""The schema engine: validate a mapping (from the strict YAML loader) against frozen
dataclasses, with one-line errors that name the key and its file:line.

Nothing here knows a particular configuration: the run config (jaxsync.config) and the sweep
file (jaxsync.sweep.spec) are schemas built with :func:`setting` and :func:`section`, and give
their cross-field rules with :func:`register_rules`. Every field carries metadata:
  - ``kind``: "float", "int", "bool", "str", "array" (nested list of floats or a scalar to
    broadcast), "section" (a nested dataclass), "mapping" (name -> number or array),
    "int_or_auto", "any" (passed through unvalidated, locations kept, for a schema whose own
    code checks the value, e.g. the sweep file's ``axes``)
  - ``check``: "positive", "nonneg" or "min2" (every number is required finite anyway)
  - ``choices`` for str; ``shape`` for arrays, with symbols 'p' (robots) and 'n' (joints), e.g.
    ("p", "n"); an array field accepts any prefix-broadcastable value (a scalar, a list of p, a
    list of n per robot ...) as documented per field.
  - ``doc``: one line for error messages and docs.
  - optional: ``max`` (an upper bound for int/float); ``accepts`` (for arrays: the sub-shapes a
    value may have, default: a scalar, one list per fixed axis, the full shape; see
    :func:`validate`); for mappings ``keys`` (the allowed names), ``value_shape`` and
    ``value_accepts`` (each value is then an array of that shape).

Public API for schema code: :func:`validate`, :func:`apply_overrides`, :func:`register_rules`,
:class:`ConfigError`, and the helpers a schema's own checks use to report like the engine:
:func:`error`, :func:`describe`, :func:`shorten`, :func:`suggest`, :func:`key_location`,
:func:`copy_tree`, :func:`relabel`, :func:`to_float`, :func:`to_int`, :func:`check_float`.
"""
from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import numbers
import re
from dataclasses import field
from typing import Callable, Iterable, Mapping, Optional, Sequence

from . import _yaml

__all__ = ["ConfigError", "setting", "section", "validate", "apply_overrides", "register_rules",
           "error", "describe", "shorten", "suggest", "key_location", "copy_tree", "relabel",
           "to_float", "to_int", "check_float", "MAX_ARRAY_ELEMENTS", "MAX_ARRAY_RANK"]


def setting(default, kind, doc, **meta):
    """A schema field: ``default`` (a list or dict default is copied per instance), its
    ``kind``, a one-line ``doc`` and further metadata (see the module docstring)."""
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: default, metadata=dict(kind=kind, doc=doc, **meta))
    return field(default=default, metadata=dict(kind=kind, doc=doc, **meta))


def section(cls, doc):
    """A nested schema section (a dataclass with its own fields)."""
    return field(default_factory=cls, metadata=dict(kind="section", doc=doc))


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


def error(key: Optional[str], problem: str, loc: Optional[str]) -> ConfigError:
    return ConfigError(f"{key}: {problem}" if key else problem, key=key, location=loc)


# --- describing values in messages ------------------------------------------------------------

def shorten(text: str, limit: int = 60) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def describe(v) -> str:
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
        return shorten(repr(v)) + hint
    if isinstance(v, Mapping):
        return "a mapping " + shorten(repr(dict(v)))
    if isinstance(v, (list, tuple)):
        return "a list " + shorten(repr(list(v)))
    return shorten(repr(v))


def _fmt_num(x) -> str:
    return repr(x) if isinstance(x, (int, float)) else str(x)


def suggest(word, options: Iterable[str]) -> Optional[str]:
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
    s = suggest(key, options)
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


def register_rules(cls, checks: Callable[..., None],
                   dims: Optional[Callable[[dict], dict]] = None) -> None:
    """Give schema class ``cls`` cross-field checks and, optionally, shape dimensions.

    ``checks(tree, path, where)`` raises ConfigError; ``where(key)`` gives the location of a
    relative key path such as ``"simulation.dt"``, ``where.given(key)`` whether the input gave
    that key (not its default). ``dims(tree) -> {"p": 2, "n": 2}`` reads the
    validated (not yet broadcast) values of one ``cls`` subtree; without it no symbol has a
    fixed size (each free symbol takes its size from the values, see :func:`_resolve_shapes`).
    Arrays in the subtree are broadcast before ``checks`` runs.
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
        self.given: set[str] = set()


class _Where:
    """What a section's cross-field checks learn about its keys: ``where(rel)`` the location
    of a relative key path such as ``"simulation.dt"`` (None for a default or a mapping without
    locations), ``where.given(rel)`` whether the input gave the key at all (not a default)."""

    def __init__(self, ctx: _Ctx, path: str):
        self._ctx, self._path = ctx, path

    def __call__(self, rel: str) -> Optional[str]:
        return self._ctx.locs.get(_join(self._path, rel))

    def given(self, rel: str) -> bool:
        return _join(self._path, rel) in self._ctx.given


def _is_number(v) -> bool:
    # bool is an int subclass: true/false (and YAML 1.1's yes/no/on/off) are not numbers.
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def to_float(v, key, loc) -> float:
    if not _is_number(v):
        raise error(key, f"expected a number, got {describe(v)}", loc)
    try:
        x = float(v)
    except (OverflowError, ValueError):
        raise error(key, f"number too large, got {shorten(repr(v))}", loc) from None
    if not math.isfinite(x):
        raise error(key, f"must be a finite number, got {x!r}", loc)
    return x


def _apply_rule(x, meta, key, loc):
    rule = meta.get("check")
    if rule is not None:
        ok, text = _RULES[rule]
        if not ok(x):
            raise error(key, f"{text}, got {_fmt_num(x)} ({meta.get('doc', '')})", loc)
    if "max" in meta and x > meta["max"]:
        m = meta["max"]
        bound = f"{m:g}" if isinstance(m, float) else str(m)
        raise error(key, f"must be <= {bound}, got {_fmt_num(x)}"
                    + (f" ({meta['max_why']})" if meta.get("max_why") else ""), loc)


def check_float(v, meta, key, loc):
    if not _is_number(v):
        raise error(key, f"expected a number, got {describe(v)}", loc)
    x = to_float(v, key, loc)
    _apply_rule(x, meta, key, loc)
    return x


def to_int(v, key, loc, what="an integer") -> int:
    if not _is_number(v):
        raise error(key, f"expected {what}, got {describe(v)}", loc)
    if isinstance(v, numbers.Integral):
        i = int(v)
    else:
        x = to_float(v, key, loc)
        if x != int(x):
            raise error(key, f"expected {what}, got {x!r} (has a fractional part)", loc)
        i = int(x)
    if abs(i) > _INT64_MAX:
        raise error(key, f"integer out of range, got {shorten(repr(i))}", loc)
    return i


def _v_int(v, meta, key, loc):
    i = to_int(v, key, loc)
    _apply_rule(i, meta, key, loc)
    return i


def _v_int_or_auto(v, meta, key, loc):
    what = "a positive integer or 'auto'"
    if v == "auto" and isinstance(v, str):
        return "auto"
    if isinstance(v, str):
        s = suggest(v, ["auto"])
        raise error(key, f"expected {what}, got {describe(v)}" + (f" (did you mean {s}?)" if s
                                                                     else ""), loc)
    i = to_int(v, key, loc, what)
    if i <= 0:
        raise error(key, f"expected {what}, got {i}", loc)
    _apply_rule(i, meta, key, loc)
    return i


def _v_bool(v, meta, key, loc):
    if not isinstance(v, bool):
        raise error(key, f"expected true or false, got {describe(v)}", loc)
    return v


def _v_str(v, meta, key, loc):
    if not isinstance(v, str):
        hint = " (quote the value if you meant the text)" if _is_number(v) else ""
        raise error(key, f"expected a string, got {describe(v)}{hint}", loc)
    choices = meta.get("choices")
    if choices is not None and v not in choices:
        s = suggest(v, choices)
        raise error(key, f"{v!r} is not one of {', '.join(choices)}"
                    + (f" (did you mean {s}?)" if s else ""), loc)
    return v


def _parse_numeric(v, key, loc, depth=0):
    """A number or a (nested, rectangular) list of numbers -> (shape, floats as nested lists)."""
    if _is_number(v):
        return (), to_float(v, key, loc)
    if hasattr(v, "tolist") and not isinstance(v, (str, bytes)):  # numpy arrays from callers
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        if not v:
            raise error(key, "expected a number or a list of numbers, got an empty list", loc)
        if depth >= MAX_ARRAY_RANK:
            raise error(key, f"list nested deeper than {MAX_ARRAY_RANK} levels", loc)
        parts = [_parse_numeric(x, f"{key}[{i}]", loc, depth + 1) for i, x in enumerate(v)]
        shapes = [s for s, _ in parts]
        for i, s in enumerate(shapes):
            if s != shapes[0]:
                raise error(key, "ragged nested list: element 0 has shape "
                            f"{_fmt_shape(shapes[0])} but element {i} has shape {_fmt_shape(s)}",
                            loc)
        return (len(v),) + shapes[0], [x for _, x in parts]
    if depth == 0:
        raise error(key, f"expected a number or a list of numbers, got {describe(v)}", loc)
    raise error(key, f"expected a number, got {describe(v)}", loc)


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
        raise error(key, f"expected a mapping of name: number (or list of numbers), got "
                    f"{describe(v)}", loc)
    names = meta.get("keys")
    out = {}
    for name, x in v.items():
        full = f"{key}.{name}"
        xloc = key_location(v, name, loc)
        if not isinstance(name, str):
            raise error(key, f"key {name!r} is not a name (YAML reads yes/no/on/off as booleans "
                        "and bare numbers as numbers; quote it)", xloc)
        if names is not None and name not in names:
            raise _unknown_key(full, name, names, xloc)
        if x is None:
            raise error(full, "expected a number or a list of numbers, got null", xloc)
        if "value_shape" in meta:
            check = meta.get("value_checks", {}).get(name, meta.get("value_check"))
            out[name] = _v_array(x, {"check": check}, full, xloc, scope,
                                 spec=meta["value_shape"], accepts=meta.get("value_accepts"))
        else:
            out[name] = _parse_numeric(x, full, xloc)[1]
    return out


def key_location(data, key, fallback):
    if isinstance(data, _yaml.LineDict):
        return data.key_locs.get(key, data.loc or fallback)
    return fallback


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


#: Validators of the scalar kinds: f(value, meta, key, loc) -> normalised value.
_SCALAR_VALIDATORS = {"float": check_float, "int": _v_int, "int_or_auto": _v_int_or_auto,
                      "bool": _v_bool, "str": _v_str}


def _check_keys(fields: dict, data, path: str, loc) -> None:
    """Every key of ``data`` must be a name and a field of the section."""
    for k in data:
        kloc = key_location(data, k, loc)
        if not isinstance(k, str):
            raise error(path or None, f"key {k!r} is not a name (YAML reads yes/no/on/off as "
                        "booleans and bare numbers as numbers; quote it)", kloc)
        if k not in fields:
            raise _unknown_key(_join(path, k), k, list(fields), kloc)


def _given_or_default(f, data, loc):
    """(value, location) of field ``f``: what ``data`` gives, else its default (defaults go
    through the same validation and broadcast); a missing section is an empty one."""
    if f.name in data:
        return data[f.name], key_location(data, f.name, loc)
    if f.metadata["kind"] == "section":
        return {}, None
    return (f.default_factory() if f.default is dataclasses.MISSING else f.default), None


def _v_field(f, v, key: str, vloc, path: str):
    """Validate the value of one non-section field."""
    meta = f.metadata
    kind = meta["kind"]
    if v is None:
        if f.default is None:
            return None
        if kind in ("array", "mapping"):
            raise error(key, "expected a number or a list of numbers, got null", vloc)
    if kind in _SCALAR_VALIDATORS:
        return _SCALAR_VALIDATORS[kind](v, meta, key, vloc)
    if kind == "array":
        return _v_array(v, meta, key, vloc, scope=path)
    if kind == "mapping":
        return _v_mapping(v, meta, key, vloc, scope=key)
    return v  # "any": the schema's own code validates it (see the module docstring)


def _v_section(cls, data, path: str, loc: Optional[str], ctx: _Ctx) -> dict:
    """Validate one section -> dict of normalised values (nested sections as dicts), then
    broadcast its arrays and run its registered cross-field checks."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise error(path or None, f"expected a mapping (a section with keys), got {describe(data)}",
                    loc)
    if isinstance(data, _yaml.LineDict) and data.loc:
        loc = data.loc
    fields = {f.name: f for f in dataclasses.fields(cls)}
    _check_keys(fields, data, path, loc)
    tree = {}
    for name, f in fields.items():
        key = _join(path, name)
        v, vloc = _given_or_default(f, data, loc)
        ctx.locs[key] = vloc
        if name in data:
            ctx.given.add(key)
        if f.metadata["kind"] == "section":
            tree[name] = _v_section(_section_cls(f), v, key, vloc, ctx)
        else:
            tree[name] = _v_field(f, v, key, vloc, path)
    if cls in _RULES_BY_CLS:
        dims_fn, checks_fn = _RULES_BY_CLS[cls]
        _resolve_shapes(tree, {} if dims_fn is None else dims_fn(tree))
        checks_fn(tree, path, _Where(ctx, path))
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
            raise error(arr.key, f"expected shape {full_txt}, got {got}; accepted: {forms}"
                        f"{_dims_note(arr.spec, dims)}", arr.loc)
        if len(matches) > 1:
            forms = " or ".join(_accept_words(a, dims, scope_bound) for a, _ in matches)
            raise error(arr.key, f"a flat list of {arr.shape[0]} is ambiguous for shape "
                        f"{full_txt}{_dims_note(arr.spec, dims)}: it could be {forms}; write "
                        "the full nested list", arr.loc)
        acc, bind = matches[0]
        for sym, size in bind.items():
            prev = bound.get((arr.scope, sym))
            if prev is not None and prev[0] != size:
                raise error(arr.key, f"expected shape {full_txt} ({sym} = {prev[0]} from "
                            f"{prev[1]}), got {got}", arr.loc)
            bound.setdefault((arr.scope, sym), (size, arr.key))
        chosen.append((holder, name, arr, acc))
    for holder, name, arr, acc in chosen:
        full = tuple(dims[s] if s in dims else bound.get((arr.scope, s), (1,))[0]
                     for s in arr.spec)
        if math.prod(full) > MAX_ARRAY_ELEMENTS:
            raise error(arr.key, f"shape {_fmt_shape(full)} has more than {MAX_ARRAY_ELEMENTS} "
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
    their full shape when ``cls`` (or an enclosing section) has registered rules (the run
    config does; see :func:`_resolve_shapes` for the broadcast rules), else kept at the shape given.
    ``path`` prefixes key paths in messages. Raises :class:`ConfigError` on the first problem.
    """
    _check_schema(cls)
    ctx = _Ctx()
    loc = data.loc if isinstance(data, _yaml.LineDict) else None
    tree = _v_section(cls, data, path, loc, ctx)
    _finalise(tree)
    return _build(cls, tree)


# --- overrides -------------------------------------------------------------------------------

def copy_tree(x):
    """A deep copy of a loaded tree (mappings become LineDicts, file:line locations kept)."""
    if isinstance(x, _yaml.LineDict):
        return _yaml.LineDict({k: copy_tree(v) for k, v in x.items()}, loc=x.loc,
                              key_locs=x.key_locs)
    if isinstance(x, Mapping):
        return _yaml.LineDict({k: copy_tree(v) for k, v in x.items()})
    if isinstance(x, list):
        return [copy_tree(v) for v in x]
    return x


def relabel(x, where: str) -> None:
    """Attribute every key of an override's value to the override itself."""
    if isinstance(x, _yaml.LineDict):
        x.loc = where
        x.key_locs = {k: where for k in x}
    if isinstance(x, dict):
        for v in x.values():
            relabel(v, where)
    elif isinstance(x, list):
        for v in x:
            relabel(v, where)


def apply_overrides(raw: Mapping, overrides: Iterable[str], cls) -> dict:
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
        raise ConfigError(f"expected a mapping to apply overrides to, got {describe(raw)}")
    out = copy_tree(raw)
    if isinstance(overrides, str):
        overrides = [overrides]
    for ov in overrides:
        keypath, value, where = _parse_override(ov)
        _set_path(out, cls, keypath, value, where)
    return out


def _parse_override(ov) -> tuple:
    """One override -> (key path, parsed value, location for messages)."""
    if isinstance(ov, tuple) and len(ov) == 3:
        # (key.path, already parsed value, location): e.g. a sweep file's ``set:`` entries,
        # whose values keep their own file:line locations.
        keypath, value, where = ov
        keypath = str(keypath).strip()
        if not keypath or any(not s for s in keypath.split(".")):
            raise ConfigError(f"{keypath!r}: expected a dotted key path", location=where)
        return keypath, copy_tree(value), where
    return parse_override_text(ov, "gains.mu2=1e4")


def parse_override_text(ov, example: str) -> tuple:
    """A command-line override ``key.path=value`` -> (key path, value parsed by the strict
    YAML loader and labelled with the override as its location, location). ``example`` is
    shown when the text is not of that form."""
    if not isinstance(ov, str) or "=" not in ov:
        raise ConfigError(f"override {ov!r}: expected key.path=value (e.g. {example})")
    keypath, text = ov.split("=", 1)
    keypath = keypath.strip()
    where = f"override {shorten(repr(ov), 80)}"
    if not keypath or any(not s for s in keypath.split(".")):
        raise ConfigError("expected key.path=value with a dotted key path", location=where)
    try:
        value = _yaml.load_string(text, source=where)
    except _yaml.YAMLInputError as e:
        raise ConfigError(f"{keypath}: cannot parse the value: {e.problem}", key=keypath,
                          location=where) from None
    relabel(value, where)
    return keypath, value, where


def _set_path(out, cls, keypath: str, value, where) -> None:
    """Set ``out[seg0][seg1]... = value``, checking each segment against schema ``cls``
    (sections and mappings may be descended into; missing ones are created)."""
    segs = keypath.split(".")
    node, c, prefix, in_mapping = out, cls, "", False
    for i, seg in enumerate(segs):
        full = _join(prefix, seg)
        kind = None
        if not in_mapping:
            fields = {f.name: f for f in dataclasses.fields(c)}
            if seg not in fields:
                raise _unknown_key(full, seg, list(fields), where)
            f = fields[seg]
            kind = f.metadata["kind"]
        if i == len(segs) - 1:
            node[seg] = value
            if isinstance(node, _yaml.LineDict):
                node.key_locs[seg] = where
            return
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
            raise ConfigError(f"cannot set {keypath}: {full} is {describe(child)} in the "
                              "config, not a mapping", key=keypath, location=where)
        if kind == "section":
            c = _section_cls(f)
        else:
            in_mapping = True
        node, prefix = child, full
