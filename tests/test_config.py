"""Config loading and validation: tests A1-A5, A7, A10-A14, A17, A18 of docs/reliability.md,
"Test catalogue"."""
from __future__ import annotations

import copy
import dataclasses
import math
import os
import re
import time

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxsync import _yaml
from jaxsync.config import (ConfigError, RunConfig, apply_overrides, dump_yaml, load_run_config,
                            to_dict, validate)


def _write(tmp_path, text, name="cfg.yaml"):
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return p


def _fails(tmp_path, text, pattern, overrides=()):
    """Load ``text`` as a config file; assert a one-line ConfigError matching ``pattern``."""
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as ei:
        load_run_config(p, overrides)
    msg = str(ei.value)
    assert "\n" not in msg
    assert re.search(pattern, msg), msg
    return msg


# --- A1 unknown keys ----------------------------------------------------------------------------

@pytest.mark.parametrize("text, pattern", [
    ("gains:\n  mu_2: 1.0\n", r"cfg\.yaml:2: unknown key gains\.mu_2 \(did you mean mu2\?\)"),
    ("gains:\n  kp: 1.0\n", r":2: unknown key gains\.kp \(did you mean K_p\?\)"),
    ("name: x\nobserver:\n  mu3: 1\n", r":2: unknown key observer \(valid keys: name, "),
    ("simulation:\n  dtt: 0.1\n", r":2: unknown key simulation\.dtt \(did you mean dt\?\)"),
    ("robots:\n  friction:\n    Bv: 0.1\n",
     r":3: unknown key robots\.friction\.Bv \(did you mean B_v\?\)"),
    ("simulaton:\n  T: 1\n", r":1: unknown key simulaton \(did you mean simulation\?\)"),
])
def test_a1_unknown_key(tmp_path, text, pattern):
    _fails(tmp_path, text, pattern)


# --- A2 wrong types -----------------------------------------------------------------------------

@pytest.mark.parametrize("text, pattern", [
    ("gains:\n  K_p: fast\n", r"gains\.K_p: expected a number or a list of numbers, got 'fast'"),
    ("gains:\n  mu1: [1, 2]\n", r"gains\.mu1: expected a number, got a list \[1, 2\]"),
    ("gains:\n  K_d: {a: 1}\n",
     r"gains\.K_d: expected a number or a list of numbers, got a mapping"),
    ("initial:\n  e0: {robot0: 1}\n", r"initial\.e0: expected a number or a list of numbers"),
    ("gains:\n  K_p: [1, fast]\n", r"gains\.K_p\[1\]: expected a number, got 'fast'"),
    ("gains:\n  friction_compensation: 1\n",
     r"gains\.friction_compensation: expected true or false, got 1"),
    ("name: 5\n", r"name: expected a string, got 5"),
    ("robots:\n  count: 2.5\n", r"robots\.count: expected an integer, got 2\.5"),
    ("robots:\n  count: two\n", r"robots\.count: expected an integer, got 'two'"),
    ("robots:\n  family: pelicn\n",
     r"robots\.family: 'pelicn' is not one of .*\(did you mean pelican\?\)"),
    ("simulation:\n  substeps: fast\n",
     r"simulation\.substeps: expected a positive integer or 'auto', got 'fast'"),
    ("simulation:\n  substeps: 0\n",
     r"simulation\.substeps: expected a positive integer or 'auto', got 0"),
    ("robots:\n  params: [1, 2]\n", r"robots\.params: expected a mapping"),
    ("robots:\n  params:\n    m1: heavy\n",
     r"robots\.params\.m1: expected a number or a list of numbers, got 'heavy'"),
    ("gains: 5\n", r"gains: expected a mapping \(a section with keys\), got 5"),
    ("gains:\n  K_p:\n", r"gains\.K_p: expected a number or a list of numbers, got null"),
    ("initial:\n  e0: []\n", r"initial\.e0: .*empty list"),
    ("yes: 1\n", r"key True is not a name .*quote it"),
])
def test_a2_wrong_type(tmp_path, text, pattern):
    _fails(tmp_path, text, pattern)


# --- A3 the YAML 1.1 float trap: policy = read them as floats -------------------------------------

@pytest.mark.parametrize("literal", ["1e4", "1E4", "1.0e4", "1e+4", "1.0e+4", "10000", "1.0E+04"])
def test_a3_exponent_floats(tmp_path, literal):
    cfg = load_run_config(_write(tmp_path, f"gains:\n  mu2: {literal}\n"))
    assert cfg.gains.mu2 == 10000.0 and type(cfg.gains.mu2) is float


def test_a3_exponent_in_lists_and_overrides(tmp_path):
    cfg = load_run_config(_write(tmp_path, "gains:\n  K_p: [1e1, 2E1]\n"), ["gains.mu1=5e1"])
    assert cfg.gains.K_p == [10.0, 20.0] and cfg.gains.mu1 == 50.0


def test_a3_global_safeloader_untouched():
    _yaml.load_string("a: 1e4")
    assert yaml.safe_load("a: 1e4") == {"a": "1e4"}  # PyYAML's own behaviour is unchanged


def test_a3_quoted_exponent_is_not_a_number(tmp_path):
    _fails(tmp_path, "gains:\n  mu2: '1e4'\n", r"gains\.mu2: expected a number, got '1e4'")


# --- A4 YAML 1.1 surprises in numeric fields ----------------------------------------------

@pytest.mark.parametrize("literal, pattern", [
    ("no", r"got a boolean \(false"),
    ("off", r"got a boolean \(false"),
    ("yes", r"got a boolean \(true"),
    ("true", r"got a boolean \(true"),
    ("010", r"got '010' \(a number with a leading zero is ambiguous"),
    ("1_000", r"got '1_000' \(write the number without underscores\)"),
    ("1:30", r"got '1:30' \(YAML 1.1 would read this as base-60"),
])
def test_a4_yaml11_surprises(tmp_path, literal, pattern):
    _fails(tmp_path, f"gains:\n  mu1: {literal}\n",
           r":2: gains\.mu1: expected a number, " + pattern)


@pytest.mark.parametrize("field", ["robots:\n  count: no", "gains:\n  K_p: [1, off]",
                                   "initial:\n  e0: yes"])
def test_a4_bool_is_not_a_number_anywhere(tmp_path, field):
    _fails(tmp_path, field + "\n", r"expected (a number|an integer).*got a boolean")


# --- A5 sign checks ------------------------------------------------------------------------------

@pytest.mark.parametrize("text, pattern", [
    ("gains:\n  K_p: -1\n", r"gains\.K_p: must be > 0, got -1\.0"),
    ("gains:\n  K_p: [10, 0]\n", r"gains\.K_p\[1\]: must be > 0, got 0\.0"),  # robot 1
    ("gains:\n  K_d: [1, -2]\n", r"gains\.K_d\[1\]: must be > 0, got -2\.0"),
    ("gains:\n  mu1: 0\n", r"gains\.mu1: must be > 0, got 0\.0"),
    ("gains:\n  mu2: -6700\n", r"gains\.mu2: must be > 0, got -6700\.0"),
    ("gains:\n  coupling: -1\n", r"gains\.coupling: must be >= 0, got -1\.0"),
    ("coupling:\n  topology: explicit\n  matrix: [[0, -1], [1, 0]]\n",
     r"coupling\.matrix\[0\]\[1\]: must be >= 0, got -1\.0"),
    ("coupling:\n  master: -1\n", r"coupling\.master: must be >= 0, got -1"),
    ("model:\n  mass_scale: 0\n", r"model\.mass_scale: must be > 0"),
    ("simulation:\n  record_every: 0\n", r"simulation\.record_every: must be > 0"),
    ("trajectory:\n  a: [2, -1]\n", r"trajectory\.a\[1\]: must be > 0"),
])
def test_a5_signs(tmp_path, text, pattern):
    _fails(tmp_path, text, pattern)


# --- A7 dimensions -------------------------------------------------------------------------------

@pytest.mark.parametrize("text, pattern", [
    ("robots:\n  count: 1\n", r"robots\.count: must be >= 2, got 1"),
    ("robots:\n  count: 5000\n", r"robots\.count: must be <= 1000"),
    ("initial:\n  e0: [0.1, 0.2, 0.3]\n", r"initial\.e0: expected shape \(2, 2\), got \(3,\)"),
    ("initial:\n  e0: [[1, 2, 3], [1, 2, 3]]\n",
     r"initial\.e0: expected shape \(2, 2\), got \(2, 3\)"),
    ("robots:\n  count: 3\ninitial:\n  q_tilde0: [[1, 2], [1, 2]]\n",
     r"initial\.q_tilde0: expected shape \(3, 2\), got \(2, 2\)"),
    ("initial:\n  e0: [0.1, 0.2]\n",
     r"initial\.e0: a flat list of 2 is ambiguous for shape \(2, 2\)"),
    ("initial:\n  e0: [[1, 2], [3]]\n", r"initial\.e0: ragged nested list"),
    ("gains:\n  K_p: [1, 2, 3]\n", r"gains\.K_p: expected shape \(2,\), got \(3,\)"),
    ("gains:\n  K_p: [[1, 2], [3, 4]]\n", r"gains\.K_p: expected shape \(2,\), got \(2, 2\)"),
    ("coupling:\n  topology: explicit\n  matrix: [[0, 1, 1], [1, 0, 1], [1, 1, 0]]\n",
     r"coupling\.matrix: expected shape \(2, 2, 2\), got \(3, 3\)"),
    ("coupling:\n  topology: explicit\n  matrix: 1\n",
     r"coupling\.matrix: expected shape \(2, 2, 2\), got a number"),
    ("coupling:\n  topology: explicit\n"
     "  matrix: [[[0, 0, 0], [1, 1, 1]], [[1, 1, 1], [0, 0, 0]]]\n",
     r"coupling\.matrix: expected shape \(2, 2, 2\), got \(2, 2, 3\)"),
    ("trajectory:\n  b: [1, 2, 3]\n", r"trajectory\.b: expected shape \(2,\), got \(3,\)"),
    ("trajectory:\n  kind: sinusoids\n  amp: [[1, 2], [3, 4]]\n  freq: [[1, 2, 3], [1, 2, 3]]\n",
     r"trajectory\.freq: expected shape \(2, 2\) \(m = 2 from trajectory\.amp\), got \(2, 3\)"),
    ("trajectory:\n  kind: sinusoids\n  amp: [[1, 2]]\n  freq: 1\n",
     r"trajectory\.amp: expected shape \(2, m\), got \(1, 2\)"),
    ("robots:\n  friction:\n    B_v: [1, 2, 3]\n",
     r"robots\.friction\.B_v: expected shape \(2, 2\), got \(3,\)"),
    ("disturbance:\n  d0: [[[1]]]\n", r"disturbance\.d0: expected shape \(2, 2\), got \(1, 1, 1\)"),
])
def test_a7_shapes(tmp_path, text, pattern):
    _fails(tmp_path, text, pattern)


def test_a7_flat_list_follows_family_dof(tmp_path):
    # cft_standin has n = 4 != p = 2: a flat list of 2 is per robot, of 4 per joint.
    cfg = load_run_config(_write(tmp_path, "robots:\n  family: cft_standin\n"
                                 "initial:\n  e0: [1, 2]\n  e_dot0: [1, 2, 3, 4]\n"))
    assert cfg.initial.e0 == [[1.0] * 4, [2.0] * 4]
    assert cfg.initial.e_dot0 == [[1.0, 2.0, 3.0, 4.0]] * 2
    _fails(tmp_path, "robots:\n  family: cft_standin\ninitial:\n  e0: [1, 2, 3]\n",
           r"initial\.e0: expected shape \(2, 4\), got \(3,\)")


def test_a7_broadcast_rules(tmp_path):
    cfg = load_run_config(_write(tmp_path, "robots:\n  count: 3\n"
                                 "initial:\n  e0: 0.5\n  e_dot0: [1, 2]\n  observer: explicit\n  q_tilde0: [1, 2, 3]\n"
                                 "  z0: [[1, 2], [3, 4], [5, 6]]\n"
                                 "gains:\n  K_p: 7\n  K_d: [1, 2, 3]\n"
                                 "coupling:\n  topology: explicit\n"
                                 "  matrix: [[0, 1, 2], [1, 0, 1], [2, 1, 0]]\n"
                                 "trajectory:\n  b: 0.25\n"))
    assert cfg.initial.e0 == [[0.5, 0.5]] * 3              # scalar
    assert cfg.initial.e_dot0 == [[1.0, 2.0]] * 3          # list of n: per joint
    assert cfg.initial.q_tilde0 == [[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]  # list of p: per robot
    assert cfg.initial.z0 == [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]
    assert cfg.gains.K_p == [7.0, 7.0, 7.0] and cfg.gains.K_d == [1.0, 2.0, 3.0]
    assert cfg.coupling.matrix[0][2] == [2.0, 2.0]          # p x p -> p x p x n
    assert cfg.trajectory.b == [0.25, 0.25]
    rows = cfg.initial.e0
    assert rows[0] is not rows[1]                           # no shared (aliased) rows
    assert all(type(x) is float for r in cfg.initial.z0 for x in r)


def test_a7_sinusoid_terms_broadcast(tmp_path):
    cfg = load_run_config(_write(tmp_path, "trajectory:\n  kind: sinusoids\n  amp: [0.1, 0.2]\n"
                                 "  freq: [[1, 2, 3], [4, 5, 6]]\n  phase: 0\n"))
    assert cfg.trajectory.amp == [[0.1] * 3, [0.2] * 3]
    assert cfg.trajectory.phase == [[0.0] * 3, [0.0] * 3]


# --- A10 NaN/inf and the time grid ---------------------------------------------------------------

@pytest.mark.parametrize("text, pattern", [
    ("gains:\n  mu2: .nan\n", r"gains\.mu2: must be a finite number, got nan"),
    ("gains:\n  mu1: .inf\n", r"gains\.mu1: must be a finite number, got inf"),
    ("gains:\n  K_p: [1, -.inf]\n", r"gains\.K_p\[1\]: must be a finite number, got -inf"),
    ("initial:\n  e0: [[0, .nan], [0, 0]]\n", r"initial\.e0\[0\]\[1\]: must be a finite number"),
    ("simulation:\n  dt: .nan\n", r"simulation\.dt: must be a finite number"),
    ("simulation:\n  T: .inf\n", r"simulation\.T: must be a finite number"),
    ("trajectory:\n  omega: [.nan, 1]\n", r"trajectory\.omega\[0\]: must be a finite number"),
    ("robots:\n  params:\n    m1: .nan\n", r"robots\.params\.m1: must be a finite number"),
    ("gains:\n  mu2: 1e400\n", r"gains\.mu2: must be a finite number, got inf"),
    ("simulation:\n  dt: 0\n", r"simulation\.dt: must be > 0, got 0\.0"),
    ("simulation:\n  dt: -0.001\n", r"simulation\.dt: must be > 0"),
    ("simulation:\n  T: 0\n", r"simulation\.T: must be > 0"),
    ("simulation:\n  T: 1\n  dt: 2\n  \n", r"simulation\.dt: dt = 2\.0 is larger than the "
                                          r"horizon simulation\.T = 1\.0"),
    ("simulation:\n  T: 1\n  dt: 0.3\n",
     r"simulation\.T: T / dt = 3\.33+\d* is not a whole number of steps"),
    ("simulation:\n  T: 0.5\n", r"verdict\.window: 1\.0 s is longer than the horizon"),
])
def test_a10_nonfinite_and_time_grid(tmp_path, text, pattern):
    _fails(tmp_path, text, pattern)


@pytest.mark.parametrize("T, dt", [(10.0, 1e-3), (1.0, 0.1), (0.3, 0.1), (7.0, 7.0), (5, 0.01)])
def test_a10_whole_steps_accepted(tmp_path, T, dt):
    cfg = load_run_config(_write(tmp_path, f"simulation:\n  T: {T}\n  dt: {dt}\n"
                                 f"verdict:\n  window: {dt}\n"))
    assert cfg.simulation.T == float(T) and cfg.simulation.dt == float(dt)


# --- A11 duplicate keys --------------------------------------------------------------------------

@pytest.mark.parametrize("text, pattern", [
    ("name: a\ngains:\n  mu1: 1\nname: b\n",
     r"cfg\.yaml:4:1: duplicate key name \(first at line 1, again at line 4\)"),
    ("gains:\n  mu1: 10\n  mu2: 5\n  mu1: 10\n",
     r"cfg\.yaml:4:3: duplicate key gains\.mu1 \(first at line 2, again at line 4\)"),
    ("robots:\n  params:\n    m1: 1\n    m1: 2\n",
     r"duplicate key robots\.params\.m1 \(first at line 3, again at line 4\)"),
    ("gains: {mu1: 1, mu1: 2}\n", r"duplicate key gains\.mu1 \(first at line 1, again at line 1\)"),
])
def test_a11_duplicate_keys(tmp_path, text, pattern):
    _fails(tmp_path, text, pattern)


def test_a11_merge_keys_are_not_duplicates(tmp_path):
    cfg = load_run_config(_write(tmp_path, "description: &d hello\nname: *d\n"
                                 "initial:\n  e0: &z [[0.1, 0], [0, 0.1]]\n  e_dot0: *z\n"))
    assert cfg.name == "hello" and cfg.initial.e_dot0 == [[0.1, 0.0], [0.0, 0.1]]
    raw = _yaml.load_string("base: &b {mu1: 1, mu2: 2}\ngains:\n  <<: *b\n  mu1: 3\n")
    assert raw["gains"] == {"mu1": 3, "mu2": 2}


# --- A12 aliases ---------------------------------------------------------------------------------

_BOMB = "\n".join(["a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]"] + [
    f"{c}: &{c} [" + ", ".join([f"*{p}"] * 9) + "]" for p, c in zip("abcdefgh", "bcdefghi")]) + "\n"


def test_a12_alias_bomb(tmp_path):
    assert len(_BOMB) < 400
    t0 = time.perf_counter()
    _fails(tmp_path, _BOMB, r"cfg\.yaml:\d+:\d+: document expands to more than 100000 nodes")
    assert time.perf_counter() - t0 < 1.0


def test_a12_too_many_aliases(tmp_path):
    text = "x: &x 1\nl: [" + ", ".join(["*x"] * 101) + "]\n"
    _fails(tmp_path, text, r"cfg\.yaml:2:\d+: more than 100 aliases")


@pytest.mark.parametrize("text", ["a: &a [1, *a]\n", "a: &a {b: *a}\n",
                                  "initial:\n  e0: &e [0.1, *e]\n"])
def test_a12_recursive_alias(tmp_path, text):
    _fails(tmp_path, text, r"cfg\.yaml:\d+:\d+: recursive alias")


def test_a12_deep_nesting(tmp_path):
    _fails(tmp_path, "a: " + "[" * 5000 + "]" * 5000 + "\n", r"cfg\.yaml.*nest")
    _fails(tmp_path, "a: " + "[" * 100 + "]" * 100 + "\n", r"nesting deeper than 64 levels")


# --- A13 tags ------------------------------------------------------------------------------------

@pytest.mark.parametrize("text, pattern", [
    ("name: !!python/object/apply:os.system ['echo hi']\n",
     r"cfg\.yaml:1:7: tag !!python/object/apply:os\.system is not allowed"),
    ("name: !!python/name:os.system\n", r"tag !!python/name:os\.system is not allowed"),
    ("gains:\n  mu1: !!binary aGVsbG8=\n", r":2:\d+: tag !!binary is not allowed"),
    ("name: !custom x\n", r"tag !custom is not allowed"),
    ("gains:\n  mu1: !!int fast\n", r":2:\d+: cannot read 'fast' as !!int"),
])
def test_a13_tags(tmp_path, text, pattern):
    _fails(tmp_path, text, pattern)


def test_a13_core_tags_allowed(tmp_path):
    cfg = load_run_config(_write(tmp_path, "name: !!str 123\ngains:\n  mu1: !!float 10\n"))
    assert cfg.name == "123" and cfg.gains.mu1 == 10.0


# --- A14 file problems ---------------------------------------------------------------------------

def test_a14_missing(tmp_path):
    p = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError, match=re.escape(str(p)) + r": no such file"):
        load_run_config(p)


def test_a14_directory(tmp_path):
    with pytest.raises(ConfigError, match=re.escape(str(tmp_path)) + r": is a directory"):
        load_run_config(tmp_path)


def test_a14_permission(tmp_path, monkeypatch):
    p = _write(tmp_path, "name: x\n")
    p.chmod(0)
    try:
        if os.geteuid() == 0:  # root reads anything: simulate the kernel's answer
            def deny(*a, **k):
                raise PermissionError(13, "Permission denied")
            monkeypatch.setattr(_yaml, "open", deny, raising=False)
        with pytest.raises(ConfigError, match=re.escape(str(p)) + r": permission denied"):
            load_run_config(p)
    finally:
        p.chmod(0o644)


@pytest.mark.parametrize("content, pattern", [
    ("", r"cfg\.yaml: file is empty"),
    ("\n  \n", r"cfg\.yaml: file is empty"),
    ("# only a comment\n", r"cfg\.yaml: file is empty"),
    (b"name: x\ndescription: caf\xe9\n", r"cfg\.yaml:2: not valid UTF-8 \(byte 0xe9"),
    (b"\xff\xfename: x\n", r"cfg\.yaml:1: not valid UTF-8"),
    ("name: x\ngains:\n  mu1: [1, 2\n", r"cfg\.yaml:\d+:\d+: syntax error: "),
    ("name: x\ngains: mu1: 3\n", r"cfg\.yaml:2:11: syntax error: mapping values are not allowed"),
    ("gains:\n\tmu1: 3\n", r"cfg\.yaml:2:1: syntax error: .*tab characters are not allowed"),
    ("name: x\n---\nname: y\n", r"cfg\.yaml:2:1: .*more than one YAML document"),
    ("name: a\x07b\n", r"cfg\.yaml:1:8: control character #x0007"),
    ("- name: x\n", r"cfg\.yaml:1: the top level must be a mapping .*got a list"),
    ("just a string\n", r"cfg\.yaml:1: the top level must be a mapping .*got a str"),
])
def test_a14_file_content(tmp_path, content, pattern):
    _fails(tmp_path, content, pattern)


# --- A17 overrides -------------------------------------------------------------------------------

@pytest.mark.parametrize("override, pattern", [
    ("gains.mu2=-1", r"^override 'gains\.mu2=-1': gains\.mu2: must be > 0, got -1\.0"),
    ("gains.mu2=.nan", r"gains\.mu2: must be a finite number"),
    ("gains.mu2=fast", r"gains\.mu2: expected a number, got 'fast'"),
    ("gains.mu2=no", r"gains\.mu2: expected a number, got a boolean"),
    ("gains.mu2=", r"gains\.mu2: expected a number, got null"),
    ("gains.mu_2=1", r"^override 'gains\.mu_2=1': unknown key gains\.mu_2 \(did you mean mu2\?\)"),
    ("observer.mu2=-1", r"unknown key observer"),
    ("gains.mu2.x=1", r"gains\.mu2 is a value, not a section"),
    ("gains.mu2", r"expected key\.path=value"),
    ("=1", r"expected key\.path=value"),
    ("gains.mu2=[1", r"gains\.mu2: cannot parse the value: syntax error"),
    ("gains.mu2=!!python/object/apply:os.system [ls]", r"cannot parse the value: tag !!python"),
    ("robots.count=1", r"robots\.count: must be >= 2"),
    ("robots.count=3", r"initial\.e0: expected shape \(3, 2\), got \(2, 2\)"),
    ("initial.e0=[1,2,3]", r"initial\.e0: expected shape \(2, 2\), got \(3,\)"),
    ("robots.friction.Bv=1", r"unknown key robots\.friction\.Bv \(did you mean B_v\?\)"),
    ("gains={mu1: -3}", r"^override 'gains=\{mu1: -3\}': gains\.mu1: must be > 0"),
])
def test_a17_overrides(tmp_path, override, pattern):
    _fails(tmp_path, "name: x\ninitial:\n  e0: [[0.1, 0], [0, 0.1]]\n", pattern, [override])


def test_a17_overrides_apply(tmp_path):
    p = _write(tmp_path, "name: x\ngains:\n  mu2: 5\n")
    cfg = load_run_config(p, ["gains.mu2=1e4", "robots.count=3",
                              "initial.e0=[[0.1,0],[0,0.1],[0,0]]", "robots.params.m1=7",
                              "simulation.substeps=auto", "name=a=b"])
    assert cfg.gains.mu2 == 10000.0 and cfg.robots.count == 3
    assert cfg.initial.e0 == [[0.1, 0.0], [0.0, 0.1], [0.0, 0.0]]
    assert cfg.robots.params == {"m1": 7.0} and cfg.name == "a=b"
    assert cfg.gains.K_p == [10.0] * 3  # defaults re-broadcast to the overridden p


def test_a17_apply_overrides_does_not_mutate():
    raw = {"gains": {"mu2": 5}}
    out = apply_overrides(raw, ["gains.mu2=1e4", "gains.mu1=3"])
    assert raw == {"gains": {"mu2": 5}} and out == {"gains": {"mu2": 10000.0, "mu1": 3}}
    assert validate(RunConfig, out).gains.mu2 == 10000.0


def test_a17_later_override_wins(tmp_path):
    cfg = load_run_config(_write(tmp_path, "name: x\n"), ["gains.mu1=3", "gains.mu1=4"])
    assert cfg.gains.mu1 == 4.0


# --- positive cases ------------------------------------------------------------------------------

def test_defaults_from_minimal_config(tmp_path):
    cfg = load_run_config(_write(tmp_path, "name: x\n"))
    assert cfg.name == "x" and cfg.robots.count == 2 and cfg.gains.mu2 == 6700.0
    assert cfg.gains.K_p == [10.0, 10.0] and cfg.initial.e0 == [[0.0, 0.0], [0.0, 0.0]]
    assert cfg.simulation.substeps == "auto" and cfg.trajectory.amp is None
    assert cfg == validate(RunConfig, {"name": "x"})


def test_empty_sections_are_defaults(tmp_path):
    cfg = load_run_config(_write(tmp_path, "name: x\ngains:\n# mu1: 3\n"))
    assert cfg.gains.mu1 == 50.0


def test_int_fields_accept_integral_floats(tmp_path):
    cfg = load_run_config(_write(tmp_path, "robots:\n  count: 3.0\nsimulation:\n  substeps: 4.0\n"
                                 "  record_every: 1e1\n"))
    assert cfg.robots.count == 3 and type(cfg.robots.count) is int
    assert cfg.simulation.substeps == 4 and cfg.simulation.record_every == 10


def test_error_attributes(tmp_path):
    p = _write(tmp_path, "name: x\ngains:\n  mu2: -1\n")
    with pytest.raises(ConfigError) as ei:
        load_run_config(p)
    e = ei.value
    assert e.key == "gains.mu2" and e.location == f"{p}:3"
    assert str(e).startswith(f"{p}:3: gains.mu2: must be > 0")


_RICH = """\
name: rich
robots:
  family: pelican
  count: 3
  params: {m1: [6.5, 6.6, 6.4], l1: 0.26}
  friction: {B_v: [0.1, 0.2], w1: 10}
trajectory:
  kind: sinusoids
  offset: [0.1, 0.2]
  amp: [[0.1, 0.2], [0.3, 0.4]]
  freq: [[1, 2], [3, 4]]
coupling: {topology: explicit, master: 2, matrix: [[0, 1, 1], [1, 0, 1], [1, 1, 0]]}
gains: {K_p: [10, 20, 30], K_d: 1.5, mu1: 5e1, mu2: 1.0e+4, coupling: 0.5}
disturbance: {d0: [0.1, 0.2], omega: [1, 2, 3]}
initial: {e0: [[0.1, 0], [0, 0.1], [0.05, 0.05]], observer: explicit, z0: [0.1, 0.2]}
simulation: {T: 5, dt: 0.01, substeps: 4, record_every: 2, precision: float32}
verdict: {window: 0.5}
"""


def test_round_trip(tmp_path):
    cfg = load_run_config(_write(tmp_path, _RICH))
    assert validate(RunConfig, to_dict(cfg)) == cfg
    text = dump_yaml(cfg)
    back = load_run_config(_write(tmp_path, text, "resolved.yaml"))
    assert back == cfg
    assert dump_yaml(back) == text
    assert cfg.robots.friction["B_v"] == [[0.1, 0.2]] * 3
    assert cfg.robots.params == {"m1": [6.5, 6.6, 6.4], "l1": 0.26}
    assert cfg.coupling.matrix[1][0] == [1.0, 1.0]


def test_round_trip_quotes_ambiguous_strings(tmp_path):
    for name in ["1e4", "no", "010", "=", "null", "2024-01-01", "1:30"]:
        cfg = validate(RunConfig, {"name": name, "description": name})
        assert load_run_config(_write(tmp_path, dump_yaml(cfg))) == cfg, name


# --- A18 fuzz ------------------------------------------------------------------------------------

_BASE = _yaml.load_string(_RICH)
_PATHS = sorted({(s, k) for s, sec in _BASE.items() if isinstance(sec, dict) for k in sec}
                | {(f.name, g.name) for f in dataclasses.fields(RunConfig)
                   if f.metadata["kind"] == "section"
                   for g in dataclasses.fields(f.default_factory)}
                | {(s, None) for s in _BASE}, key=lambda sk: (sk[0], sk[1] or ""))
_DELETE = object()
_MUTATIONS = ["fast", "", True, False, None, -1, 0, 1, 2.5, -1e-300, 10**30, 1e308, math.nan,
              math.inf, -math.inf, [], [1, 2, 3], [[1], [1, 2]], [[[1.0]]], [[1, 2], [3, 4]],
              [1.0, math.nan], {"a": 1}, [{"a": 1}], "auto", "explicit", 3, 1000, _DELETE]


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


def test_a18_base_is_valid():
    assert validate(RunConfig, _BASE).robots.count == 3


@settings(max_examples=100, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(path=st.sampled_from(_PATHS), value=st.sampled_from(_MUTATIONS),
       via=st.sampled_from(["dict", "yaml", "override", "duplicate"]))
def test_a18_fuzz_one_mutation(fuzz_dir, path, value, via):
    data = copy.deepcopy(dict(_BASE))
    sec, key = path
    overrides = []
    if via == "override" and value is not _DELETE:
        dotted = sec if key is None else f"{sec}.{key}"
        overrides = [f"{dotted}={yaml.safe_dump(value, default_flow_style=True).strip()}"
                     .replace("\n...", "")]
    elif key is None:
        if value is _DELETE:
            data.pop(sec, None)
        else:
            data[sec] = value
    else:
        if not isinstance(data.get(sec), dict):
            data[sec] = {}
        if value is _DELETE:
            data[sec].pop(key, None)
        else:
            data[sec][key] = value
    t0 = time.perf_counter()
    try:
        if via == "dict":
            cfg = validate(RunConfig, data)
        else:
            text = _yaml.dump(data)
            if via == "duplicate":
                text += f"{sec}: null\n"
            p = fuzz_dir / "f.yaml"
            p.write_text(text, encoding="utf-8")
            cfg = load_run_config(p, overrides)
    except ConfigError as e:
        msg = str(e)
        assert msg and "\n" not in msg and len(msg) < 400, msg
        if via == "duplicate":
            assert "duplicate key" in msg
    else:
        assert via != "duplicate"
        assert isinstance(cfg, RunConfig)
        assert validate(RunConfig, to_dict(cfg)) == cfg
    assert time.perf_counter() - t0 < 5.0


# ---------------------------------------------------------- values a run would silently ignore
_PELICAN_PAIR = os.path.join(os.path.dirname(__file__), "..", "configs", "pelican_pair.yaml")


@pytest.mark.parametrize("start", ["measured", "exact"])
@pytest.mark.parametrize("key", ["q_tilde0", "z0"])
def test_explicit_observer_values_with_another_start_are_an_error(tmp_path, start, key):
    """q_tilde0 / z0 are read only when initial.observer is explicit; given with another start
    they used to be dropped without a word (v_hat(0) = 0 although the file said z0 = ...)."""
    p = tmp_path / "c.yaml"
    p.write_text(f"name: x\ninitial:\n  observer: {start}\n  {key}: 0.5\n")
    with pytest.raises(ConfigError, match=rf":4: initial\.{key}: is ignored with "
                                          rf"initial\.observer = '{start}'"):
        load_run_config(p)
    # the same through an override of the shipped config, which sets observer: explicit
    with pytest.raises(ConfigError, match=rf"initial\.(q_tilde0|z0): is ignored"):
        load_run_config(_PELICAN_PAIR, [f"initial.observer={start}"])


def test_resolved_config_of_a_measured_start_reads_back():
    """dump_yaml leaves out what the run does not read, so the written file loads again."""
    text = open(_PELICAN_PAIR).read().replace("  observer: explicit\n  q_tilde0: 0.0\n  z0: [[2.0, -2.0], [-1.0, 1.5]]\n",
                                  "  observer: measured\n")
    assert "observer: measured" in text
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        src = os.path.join(d, "m.yaml")
        open(src, "w").write(text)
        cfg = load_run_config(src)
        out = os.path.join(d, "resolved.yaml")
        open(out, "w").write(dump_yaml(cfg))
        assert "q_tilde0" not in open(out).read() and "z0" not in open(out).read()
        assert load_run_config(out) == cfg


@pytest.mark.parametrize("key, ok", [("B_v", False), ("w1", False), ("w2", False),
                                     ("B_f1", True), ("B_f2", True)])
def test_friction_signs_are_checked_by_the_schema(tmp_path, key, ok):
    """Viscous friction and the tanh slopes must be >= 0 (the amplitudes may be negative);
    the schema says so with the key's line, before anything is built."""
    p = tmp_path / "c.yaml"
    p.write_text(f"name: x\nrobots:\n  friction:\n    {key}: -0.5\n")
    if ok:
        cfg = load_run_config(p)
        assert cfg.robots.friction == {key: [[-0.5, -0.5], [-0.5, -0.5]]}   # broadcast to (p, n)
    else:
        with pytest.raises(ConfigError, match=rf":4: robots\.friction\.{key}: "):
            load_run_config(p)
