"""Strict YAML loading for config files (docs/reliability.md, "Bad input"; tests A3, A4, A11-A14).

Built on ``yaml.SafeLoader`` but closes its traps:

- duplicate keys (top level and nested) are an error naming the key path and both lines;
- aliases are counted (at most ``MAX_ALIASES``) and the expanded node tree is capped at
  ``MAX_NODES`` nodes, so an alias bomb fails in milliseconds instead of exploding downstream;
  a recursive alias (``&a [1, *a]``) is an error, not a circular object;
- only the core tags (str, int, float, bool, null, seq, map and the ``<<`` merge key) are
  accepted: ``!!python/...``, ``!!binary``, ``!!timestamp``, custom ``!tags`` are errors;
- numbers follow YAML 1.2: ``1e4``, ``1E4``, ``1.0e4``, ``1e+4`` are floats (YAML 1.1 reads
  them as strings); ints are decimal, ``0o`` octal or ``0x`` hex, so ``010``, ``1_000`` and
  the sexagesimal ``1:30`` stay strings (and a numeric field then rejects them) instead of
  silently becoming 8, 1000 and 90;
- dates are not resolved (``2024-01-01`` stays a string), nor is the ``=`` "value" tag;
- ``.nan``/``.inf`` stay floats and yes/no/on/off stay booleans: the config validator rejects
  them in numeric fields with a message that says why;
- every mapping comes back as a :class:`LineDict`, a dict that remembers ``file:line`` of each
  key, so later validation errors can point at the line.

The global ``yaml.SafeLoader`` is never modified. File problems (missing, a directory,
unreadable, empty, not UTF-8, too large, syntax errors, tabs) raise :class:`YAMLInputError`
with the path and, where known, line and column.
"""
from __future__ import annotations

import os
import stat
import re
from typing import Any, Optional

import yaml

__all__ = ["YAMLInputError", "LineDict", "StrictLoader", "load_file", "load_string", "dump",
           "MAX_ALIASES", "MAX_NODES", "MAX_DEPTH", "MAX_BYTES"]

#: Aliases allowed in one document; real configs use a handful (merge keys, shared lists).
MAX_ALIASES = 100
#: Nodes in the alias-expanded tree; a run config has a few hundred, a sweep a few thousand.
MAX_NODES = 100_000
#: Nesting depth of collections; configs nest ~4 levels (section, field, p, n).
MAX_DEPTH = 64
#: Largest file read; a config is a few kB, and this keeps /dev/zero or a wrong path bounded.
MAX_BYTES = 10 * 1024 * 1024

_T = "tag:yaml.org,2002:"
_ALLOWED_TAGS = frozenset(_T + t for t in ("str", "int", "float", "bool", "null", "seq", "map",
                                           "merge"))

# YAML 1.2 core schema numbers, written so a float needs a dot, an exponent, or is inf/nan.
FLOAT_RE = re.compile(r"""^(?:[-+]?(?:[0-9]+\.[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?
                          |[-+]?[0-9]+[eE][-+]?[0-9]+
                          |[-+]?\.(?:inf|Inf|INF)
                          |\.(?:nan|NaN|NAN))$""", re.X)
INT_RE = re.compile(r"^(?:[-+]?(?:0|[1-9][0-9]*)|0o[0-7]+|0x[0-9a-fA-F]+)$")


class YAMLInputError(Exception):
    """A YAML input problem; ``str()`` is one line: ``source[:line[:col]]: problem``."""

    def __init__(self, problem: str, source: Optional[str] = None, line: Optional[int] = None,
                 column: Optional[int] = None):
        self.problem = " ".join(str(problem).split())  # one line, whatever PyYAML said
        self.source, self.line, self.column = source, line, column
        super().__init__(self.message)

    @property
    def location(self) -> Optional[str]:
        if self.source is None:
            return None
        loc = self.source
        if self.line is not None:
            loc += f":{self.line}"
            if self.column is not None:
                loc += f":{self.column}"
        return loc

    @property
    def message(self) -> str:
        loc = self.location
        return f"{loc}: {self.problem}" if loc else self.problem


class LineDict(dict):
    """A dict that remembers where it and each of its keys were written.

    ``loc`` is ``"file:line"`` of the mapping itself; ``key_locs[key]`` that of each key (or a
    description such as ``"override 'gains.mu2=1'"``). Equality is plain dict equality.
    """

    __slots__ = ("loc", "key_locs")

    def __init__(self, *args, loc: Optional[str] = None, key_locs: Optional[dict] = None, **kw):
        super().__init__(*args, **kw)
        self.loc = loc
        self.key_locs = dict(key_locs or {})

    def __reduce__(self):  # copy/deepcopy/pickle keep the locations
        return (_make_linedict, (dict(self), self.loc, self.key_locs))


def _make_linedict(items, loc, key_locs):
    return LineDict(items, loc=loc, key_locs=key_locs)


def _line(mark) -> Optional[int]:
    return None if mark is None else mark.line + 1


class StrictLoader(yaml.SafeLoader):
    """SafeLoader with the checks listed in the module docstring. Use :func:`load_string`."""

    def __init__(self, stream, source: str = "<string>"):
        super().__init__(stream)
        self.source = source
        self._n_aliases = 0
        self._paths: dict[int, str] = {}

    def _error(self, problem, mark=None) -> YAMLInputError:
        return YAMLInputError(problem, self.source, _line(mark),
                              None if mark is None else mark.column + 1)

    # -- composition: count aliases ----------------------------------------------------------
    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            self._n_aliases += 1
            if self._n_aliases > MAX_ALIASES:
                ev = self.peek_event()
                raise self._error(f"more than {MAX_ALIASES} aliases (*name); alias bombs are "
                                  "refused", ev.start_mark)
        return super().compose_node(parent, index)

    # -- the node graph check, before anything is constructed --------------------------------
    def check_graph(self, root) -> None:
        """Reject unknown tags, recursive aliases, deep nesting and over-large expansions, and
        record the key path of every mapping node (for duplicate-key messages)."""
        count = 0
        on_path: set[int] = set()

        def visit(node, path: str, depth: int):
            nonlocal count
            count += 1
            if count > MAX_NODES:
                raise self._error(f"document expands to more than {MAX_NODES} nodes (alias "
                                  "bomb?)", node.start_mark)
            if depth > MAX_DEPTH:
                raise self._error(f"nesting deeper than {MAX_DEPTH} levels", node.start_mark)
            if node.tag not in _ALLOWED_TAGS:
                raise self._error(f"tag {_short_tag(node.tag)} is not allowed in a config file "
                                  "(only plain scalars, lists and mappings)", node.start_mark)
            if isinstance(node, yaml.ScalarNode):
                return
            if id(node) in on_path:
                raise self._error("recursive alias: a node contains itself", node.start_mark)
            on_path.add(id(node))
            if isinstance(node, yaml.SequenceNode):
                for i, child in enumerate(node.value):
                    visit(child, f"{path}[{i}]", depth + 1)
            else:
                self._paths.setdefault(id(node), path)
                for k, v in node.value:
                    visit(k, path, depth + 1)
                    key = k.value if isinstance(k, yaml.ScalarNode) else "?"
                    visit(v, f"{path}.{key}" if path else str(key), depth + 1)
            on_path.discard(id(node))

        visit(root, "", 0)

    # -- construction: catch bad explicit scalars, duplicates, remember lines ---------------
    def construct_object(self, node, deep=False):
        try:
            return super().construct_object(node, deep=deep)
        except (ValueError, KeyError, TypeError, OverflowError) as e:
            # e.g. ``!!int abc``, ``!!bool maybe``
            raise self._error(f"cannot read {node.value!r} as {_short_tag(node.tag)} ({e})",
                              node.start_mark) from None

    def construct_mapping(self, node, deep=False):
        seen: dict[Any, Any] = {}
        for key_node, _ in node.value:
            if key_node.tag == _T + "merge" or not isinstance(key_node, yaml.ScalarNode):
                continue
            key = self.construct_object(key_node)
            try:
                first = seen.get(key)
            except TypeError:
                continue  # unhashable: the base class reports it
            if first is not None:
                prefix = self._paths.get(id(node), "")
                name = f"{prefix}.{key}" if prefix else str(key)
                raise self._error(f"duplicate key {name} (first at line {_line(first.start_mark)}"
                                  f", again at line {_line(key_node.start_mark)})",
                                  key_node.start_mark)
            seen[key] = key_node
        mapping = super().construct_mapping(node, deep=deep)
        # After flatten_mapping (inside super), node.value holds merged keys first, then the
        # explicit ones, so the explicit line wins as the value does.
        out = LineDict(mapping, loc=f"{self.source}:{_line(node.start_mark)}")
        for key_node, _ in node.value:
            if isinstance(key_node, yaml.ScalarNode) and key_node.tag != _T + "merge":
                key = self.construct_object(key_node)
                if key in out:
                    out.key_locs[key] = f"{self.source}:{_line(key_node.start_mark)}"
        return out

    def construct_yaml_map(self, node):
        data = LineDict(loc=f"{self.source}:{_line(node.start_mark)}")
        yield data
        mapping = self.construct_mapping(node)
        data.update(mapping)
        data.key_locs.update(mapping.key_locs)


def _short_tag(tag: str) -> str:
    return "!!" + tag[len(_T):] if tag.startswith(_T) else tag


# The resolver table: SafeLoader's without YAML 1.1 floats/ints/timestamps/'=', plus 1.2 numbers.
# Assigning the class attribute makes this table StrictLoader's own (SafeLoader is untouched).
_DROP = {_T + "float", _T + "int", _T + "timestamp", _T + "value"}
StrictLoader.yaml_implicit_resolvers = {
    ch: [(tag, rx) for tag, rx in lst if tag not in _DROP]
    for ch, lst in yaml.SafeLoader.yaml_implicit_resolvers.items()}
StrictLoader.add_implicit_resolver(_T + "float", FLOAT_RE, list("-+0123456789."))
StrictLoader.add_implicit_resolver(_T + "int", INT_RE, list("-+0123456789"))
StrictLoader.add_constructor(_T + "map", StrictLoader.construct_yaml_map)


def _describe_kind(data) -> str:
    if isinstance(data, list):
        return "a list"
    if data is None:
        return "null"
    return f"a {type(data).__name__} ({data!r})"


def load_string(text: str, source: str = "<string>", *, require_mapping: bool = False) -> Any:
    """Parse one YAML document strictly. ``source`` names the text in error messages.

    An empty document loads as ``None`` unless ``require_mapping`` (then it is an error, as is
    any top level that is not a mapping).
    """
    try:
        loader = StrictLoader(text, source)
    except yaml.reader.ReaderError as e:
        raise _from_reader(e, text, source) from None
    try:
        try:
            node = loader.get_single_node()
            if node is None:
                data = None
            else:
                loader.check_graph(node)
                data = loader.construct_document(node)
        except YAMLInputError:
            raise
        except yaml.MarkedYAMLError as e:
            raise _from_marked(e, source) from None
        except yaml.reader.ReaderError as e:
            raise _from_reader(e, text, source) from None
        except yaml.YAMLError as e:
            raise YAMLInputError(f"cannot parse YAML: {e}", source) from None
        except RecursionError:
            raise YAMLInputError("nesting too deep to parse", source) from None
    finally:
        loader.dispose()
    if require_mapping:
        if data is None:
            raise YAMLInputError("file is empty (no YAML document)", source)
        if not isinstance(data, dict):
            raise YAMLInputError("the top level must be a mapping of keys (name: ..., "
                                 f"section: ...), got {_describe_kind(data)}", source, 1)
    return data


def _from_reader(e, text: str, source: str) -> YAMLInputError:
    pos = e.position if isinstance(e.position, int) else 0
    line = text.count("\n", 0, pos) + 1
    col = pos - (text.rfind("\n", 0, pos) + 1) + 1
    return YAMLInputError(f"control character #x{e.character:04x} is not allowed in YAML", source,
                          line, col)


def _from_marked(e: yaml.MarkedYAMLError, source: str) -> YAMLInputError:
    mark = e.problem_mark or e.context_mark
    problem = e.problem or e.context or "invalid YAML"
    kind = "syntax error"
    if isinstance(e, yaml.composer.ComposerError) and "another document" in problem:
        problem = "more than one YAML document (---) in the file"
    if isinstance(e, yaml.constructor.ConstructorError):
        kind = "cannot construct"
    if "'\\t'" in problem or "\t" in problem:
        problem += " (tab characters are not allowed for indentation in YAML; use spaces)"
    return YAMLInputError(f"{kind}: {problem}", source, _line(mark),
                          None if mark is None else mark.column + 1)


def load_file(path, *, require_mapping: bool = True) -> Any:
    """Read and strictly parse the YAML file at ``path`` (see :func:`load_string`)."""
    src = os.fspath(path)
    if isinstance(src, bytes):
        src = os.fsdecode(src)
    if not os.path.lexists(src):
        raise YAMLInputError("no such file", src)
    if os.path.isdir(src):
        raise YAMLInputError("is a directory, not a YAML file", src)
    try:
        mode = os.stat(src).st_mode      # stat, never open: opening a FIFO blocks
    except OSError:
        mode = None                      # a broken link: open() below says so
    if mode is not None and not stat.S_ISREG(mode):
        kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(mode) else "a character device"
                if stat.S_ISCHR(mode) else "a block device" if stat.S_ISBLK(mode) else "a socket"
                if stat.S_ISSOCK(mode) else "not a regular file")
        raise YAMLInputError(f"is {kind}, not a YAML file", src)
    try:
        with open(src, "rb") as fh:
            raw = fh.read(MAX_BYTES + 1)
    except FileNotFoundError:
        raise YAMLInputError("no such file (or a broken link)", src) from None
    except PermissionError:
        raise YAMLInputError("permission denied (cannot read the file)", src) from None
    except IsADirectoryError:
        raise YAMLInputError("is a directory, not a YAML file", src) from None
    except OSError as e:
        raise YAMLInputError(f"cannot read: {e.strerror or e}", src) from None
    if len(raw) > MAX_BYTES:
        raise YAMLInputError(f"file is larger than {MAX_BYTES // (1024 * 1024)} MiB; not a config"
                             " file?", src)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise YAMLInputError(f"not valid UTF-8 (byte 0x{raw[e.start]:02x} at offset {e.start}); "
                             "save the file as UTF-8", src, line) from None
    if not text.strip():
        raise YAMLInputError("file is empty", src)
    return load_string(text, src, require_mapping=require_mapping)


class _Dumper(yaml.SafeDumper):
    """SafeDumper that quotes every string StrictLoader (or a YAML 1.1 reader) would read as
    something else, and never writes aliases."""

    def ignore_aliases(self, data):
        return True


_Dumper.add_implicit_resolver(_T + "float", FLOAT_RE, list("-+0123456789."))
_Dumper.add_implicit_resolver(_T + "int", INT_RE, list("-+0123456789"))


def _represent_list(dumper, data):
    # Numeric arrays on one line ([[0.1, 0.0], [0.0, 0.1]]); lists holding mappings in blocks.
    flow = not any(isinstance(x, dict) for x in data)
    return dumper.represent_sequence(_T + "seq", data, flow_style=flow)


def _represent_dict(dumper, data):
    return dumper.represent_mapping(_T + "map", data.items(), flow_style=False)


_Dumper.add_representer(list, _represent_list)
_Dumper.add_representer(dict, _represent_dict)
_Dumper.add_representer(LineDict, _represent_dict)


def dump(data, **kw) -> str:
    """YAML text that :func:`load_string` reads back to ``data`` (plain dicts, lists, scalars)."""
    kw.setdefault("sort_keys", False)
    kw.setdefault("default_flow_style", False)
    kw.setdefault("width", 4096)  # keep each numeric array on one line
    kw.setdefault("allow_unicode", True)
    return yaml.dump(data, Dumper=_Dumper, **kw)
