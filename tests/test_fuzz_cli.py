"""Fuzz corpus of the command line: every option of every command and every config key, with
wrong types, out-of-range and non-finite values, plus special files in place of a config, a
sweep file or a results.nc.

Invariant (docs/reliability.md): each case exits 2 (bad input) or 3 (I/O), with exactly one
line on stderr, no traceback, no hang, and nothing is computed: no bad value is silently
accepted. Most cases run in-process through ``jaxsync.cli.main`` (milliseconds each: every
case fails in argparse or in the config validation, before jax does any work); the cases that
could block (FIFOs) or that check the process itself run as subprocesses with timeouts.
"""
from __future__ import annotations

import dataclasses
import io
import os
import socket
import subprocess
import sys
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pytest

from jaxsync.cli import MAX_LINE_CHARS, main
from jaxsync.config import RunConfig
from jaxsync.sweep.spec import SweepFile

ROOT = Path(__file__).resolve().parents[1]
PAIR = ROOT / "configs" / "pelican_pair.yaml"
TINY = ROOT / "tests" / "data" / "sweep_tiny.yaml"
#: seconds a subprocess case may take (a FIFO opened for reading would block forever).
SUBPROCESS_TIMEOUT_S = 60
#: longest error line accepted: the CLI's own cap plus the "jaxsync: error: " prefix.
MAX_ERR_CHARS = MAX_LINE_CHARS + 40


def cli(argv):
    """In-process ``jaxsync ARGV``: (exit code, stdout, stderr)."""
    so, se = io.StringIO(), io.StringIO()
    with redirect_stdout(so), redirect_stderr(se):
        rc = main([str(a) for a in argv])        # argparse errors return 2, never raise
    return rc, so.getvalue(), se.getvalue()


def assert_one_line_error(rc, err, codes=(2,)):
    assert rc in codes, f"exit {rc}, expected {codes}: {err[-2000:]}"
    assert "Traceback" not in err, err[-3000:]
    lines = err.strip().splitlines()
    assert len(lines) == 1, err[-3000:]
    assert lines[0].startswith("jaxsync"), lines[0]
    assert len(lines[0]) <= MAX_ERR_CHARS, len(lines[0])


# ------------------------------------------------------------------------------ options

BAD_INT = ["-3", "0", "1.5", "abc", "1e3", "", "nan", "99999999999999999999999"]
BAD_POS_FLOAT = ["0", "-1", "nan", "inf", "-inf", "abc", "", "1e400", "0x10"]

OPTION_CASES = (
    [("sweep", "--chunk-size", v) for v in BAD_INT + ["16777217"]]
    + [("sweep", "--devices", v) for v in BAD_INT + ["1025"]]
    + [("sweep", "--max-points", v) for v in BAD_INT]
    + [("sweep", "--num-processes", v) for v in ["0", "-1", "x", "1.5", "70000"]]
    + [("sweep", "--process-id", v) for v in ["-1", "x", "1.5", "70000"]]
    + [("sweep", "--init-timeout", v) for v in ["0", "-5", "x", "1.5", "100000"]]
    + [("sweep", "--shared-grace", v) for v in ["-1", "nan", "inf", "x", "1e9"]]
    + [("radius", "--r-min", v) for v in BAD_POS_FLOAT + ["1e200"]]
    + [("radius", "--r-max", v) for v in BAD_POS_FLOAT + ["1e200"]]
    + [("radius", "--rtol", v) for v in ["0", "1", "-0.1", "2", "nan", "inf", "x"]]
    + [("radius", "--max-iter", v) for v in BAD_INT + ["100000"]]
    + [("radius", "--chunk-size", v) for v in ["-4", "0", "x"]]
    + [("radius", "--devices", v) for v in ["-2", "0", "x"]]
    + [("radius", "--max-points", v) for v in ["0", "-1", "x"]]
    + [("bounds", "--eta0", v) for v in BAD_POS_FLOAT + ["1e300"]]
    + [("bounds", "--variant", v) for v in ["bogus", "", "PRINTED"]]
    + [("plot", "--color", v) for v in ["bogus", ""]]
)


def _target(cmd, tmp_path):
    return {"sweep": [TINY, "-o", tmp_path / "o", "--no-plot"],
            "radius": [TINY, "-o", tmp_path / "o", "--no-plot"],
            "bounds": [PAIR], "plot": [tmp_path], "run": [PAIR, "-o", tmp_path / "o"]}[cmd]


@pytest.mark.parametrize("cmd,opt,value", OPTION_CASES,
                         ids=[f"{c}{o}={v!r}" for c, o, v in OPTION_CASES])
def test_bad_option_value(tmp_path, cmd, opt, value):
    rc, _, err = cli([cmd, *_target(cmd, tmp_path), f"{opt}={value}"])
    assert_one_line_error(rc, err)
    assert opt in err
    assert not (tmp_path / "o").exists()           # refused before the output folder


OTHER_ARGV_CASES = [
    ([], "no command"),
    (["frobnicate"], "unknown command"),
    (["run"], "missing config"),
    (["run", PAIR, "--bogus"], "unknown option"),
    (["run", PAIR, "notanoverride"], "stray argument"),
    (["sweep", TINY, "--coordinator", "localhost:1234"], "coordinator alone"),
    (["sweep", TINY, "--coordinator", "nohost", "--num-processes", "2", "--process-id", "0"],
     "coordinator without port"),
    (["sweep", TINY, "--coordinator", "host:99999", "--num-processes", "2", "--process-id", "0"],
     "port out of range"),
    (["sweep", TINY, "--num-processes", "2", "--process-id", "2", "--coordinator", "h:1"],
     "process id out of range"),
    (["radius", TINY, "--r-min", "2", "--r-max", "1"], "r-min above r-max"),
    (["radius", TINY, "--r-min", "1", "--r-max", "1"], "r-min equals r-max"),
]


@pytest.mark.parametrize("argv,what", OTHER_ARGV_CASES, ids=[w for _, w in OTHER_ARGV_CASES])
def test_bad_command_lines(tmp_path, argv, what):
    rc, _, err = cli(argv)
    assert_one_line_error(rc, err)


# ------------------------------------------------------------------------------ config keys

def _fields(cls, prefix=""):
    for f in dataclasses.fields(cls):
        meta = dict(f.metadata)
        if meta.get("kind") == "section":
            yield from _fields(type(f.default_factory()), prefix + f.name + ".")
        else:
            yield prefix + f.name, meta


def _bad_values(meta):
    """Values the schema must refuse for a field with this metadata."""
    kind, check, shape = meta.get("kind"), meta.get("check"), meta.get("shape") or ()
    typ = ["fast", "true", "{a: 1}"]
    nonfinite = [".nan", ".inf", "-.inf", "1.0e+400"]
    sign = {"positive": ["0", "-1"], "nonneg": ["-1"], "min2": ["1", "0", "-1"]}.get(check, [])
    big = []
    if "max" in meta:
        m = meta["max"]
        big = [repr(m * 10.0) if isinstance(m, float) else str(m + 1)]
    if kind == "float":
        return typ + ["[1.0, 2.0]"] + nonfinite + sign + big
    if kind == "int":
        return typ + ["1.5", "[1]", "99999999999999999999999", ".nan"] + sign + big
    if kind == "int_or_auto":
        return ["fast", "true", "autox", "1.5", "0", "-1", ".nan"] + big
    if kind == "bool":
        return ["1", "maybe", "[true]", "{a: 1}", ".nan"]
    if kind == "str":
        return ["[1, 2]", "{a: 1}", "1.5"] + (["bogus"] if meta.get("choices") else [])
    if kind == "array":
        vals = typ + ["[]", "[[1.0, 2.0], [3.0]]"] + nonfinite + sign + big
        if shape and set(shape) <= {"p", "n"}:
            vals.append("[1.0, 2.0, 3.0, 4.0, 5.0]")          # no axis is 5 long here
        return vals
    if kind == "mapping":
        return ["fast", "[1, 2]", "1.5", "true"]
    return []


RUN_KEY_CASES = [(k, v) for k, meta in _fields(RunConfig) for v in _bad_values(meta)]


@pytest.mark.parametrize("key,value", RUN_KEY_CASES, ids=[f"{k}={v}" for k, v in RUN_KEY_CASES])
def test_bad_run_config_value(tmp_path, key, value):
    rc, _, err = cli(["run", PAIR, f"{key}={value}", "-o", tmp_path / "o"])
    assert_one_line_error(rc, err)
    assert key.split(".")[0] in err
    assert not (tmp_path / "o").exists()


SWEEP_KEY_CASES = ([(k, v) for k, meta in _fields(SweepFile) for v in _bad_values(meta)]
                   + [("axes.gains.mu2", v) for v in (
                       "{list: []}", "{list: [1.0e+150]}", "{list: [-1.0]}", "{list: [.nan]}",
                       "{list: [fast]}", "{geomspace: [0, 10, 3]}", "{geomspace: [10, 1, 3]}",
                       "{linspace: [1, 10, 0]}", "{linspace: [1, 10, 1.5]}",
                       "{linspace: [1, 10, 2000000]}", "{bogus: [1, 2]}", "[1, 2]", "fast",
                       "{list: [1.0, 1.0]}")]
                   + [("axes.gains.mu3", "{list: [1.0]}"), ("axes.gains.scale", "{list: [1.0e+200]}"),
                      ("set.simulation.T", "-1"), ("set.gains.mu2", "1.0e+200"),
                      ("set.gains.bogus", "1"), ("bogus", "1")])


@pytest.mark.parametrize("key,value", SWEEP_KEY_CASES,
                         ids=[f"{k}={v}" for k, v in SWEEP_KEY_CASES])
def test_bad_sweep_value(tmp_path, key, value):
    for cmd in ("sweep", "radius"):
        rc, _, err = cli([cmd, TINY, f"{key}={value}", "-o", tmp_path / "o", "--no-plot"])
        assert_one_line_error(rc, err)
        assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------------------ files

def _special(kind, tmp_path):
    p = tmp_path / f"special_{kind}.yaml"
    if kind == "directory":
        p.mkdir()
    elif kind == "missing":
        pass
    elif kind == "broken_link":
        p.symlink_to(tmp_path / "nowhere")
    elif kind == "link_to_dir":
        (tmp_path / "d").mkdir()
        p.symlink_to(tmp_path / "d")
    elif kind == "empty":
        p.write_text("")
    elif kind == "blank":
        p.write_text("\n  \n# only a comment\n")
    elif kind == "binary":
        p.write_bytes(bytes(range(256)) * 4)
    elif kind == "scalar":
        p.write_text("42\n")
    elif kind == "list":
        p.write_text("- 1\n- 2\n")
    elif kind == "dev_null":
        return "/dev/null"
    elif kind == "dev_zero":
        return "/dev/zero"
    elif kind == "socket":
        s = socket.socket(socket.AF_UNIX)
        s.bind(str(p))
        s.close()
    return p


SPECIAL = ("directory", "missing", "broken_link", "link_to_dir", "empty", "blank", "binary",
           "scalar", "list", "dev_null", "dev_zero", "socket")
FILE_CASES = [(cmd, kind) for cmd in ("run", "bounds", "sweep", "radius") for kind in SPECIAL]


@pytest.mark.parametrize("cmd,kind", FILE_CASES, ids=[f"{c}-{k}" for c, k in FILE_CASES])
def test_special_file_as_config(tmp_path, cmd, kind):
    path = _special(kind, tmp_path)
    extra = ["-o", tmp_path / "o"] if cmd != "bounds" else []
    rc, _, err = cli([cmd, path, *extra])
    assert_one_line_error(rc, err)
    assert str(path) in err
    assert not (tmp_path / "o").exists()


def test_sweep_base_is_a_special_file(tmp_path):
    """The base: of a sweep file is opened like a config: a folder or a device is refused."""
    for base in (tmp_path, "/dev/zero"):
        sw = tmp_path / "s.yaml"
        sw.write_text(f"name: s\nbase: {base}\naxes:\n  gains.mu1: {{list: [10]}}\n")
        rc, _, err = cli(["sweep", sw, "-o", tmp_path / "o", "--no-plot"])
        assert_one_line_error(rc, err)


def _netcdf_bytes():
    import numpy as np
    import xarray as xr
    ds = xr.Dataset({"x": ("a", np.arange(40.0))})
    return bytes(ds.to_netcdf(engine="scipy"))


RESULTS_CASES = ("text", "empty", "one_byte", "garbage", "truncated", "half", "no_status",
                 "directory", "broken_link")


@pytest.mark.parametrize("kind", RESULTS_CASES)
def test_plot_of_an_unreadable_results_file(tmp_path, kind):
    nc = tmp_path / "results.nc"
    good = _netcdf_bytes()
    if kind == "text":
        nc.write_text("x\n")
    elif kind == "empty":
        nc.write_bytes(b"")
    elif kind == "one_byte":
        nc.write_bytes(b"C")
    elif kind == "garbage":
        nc.write_bytes(os.urandom(4096))
    elif kind == "truncated":
        nc.write_bytes(good[:40])
    elif kind == "half":
        nc.write_bytes(good[:len(good) // 2])
    elif kind == "no_status":
        nc.write_bytes(good)
    elif kind == "directory":
        nc.mkdir()
    elif kind == "broken_link":
        nc.symlink_to(tmp_path / "nowhere.nc")
    rc, _, err = cli(["plot", tmp_path])
    assert_one_line_error(rc, err)
    assert "results" in err and str(tmp_path) in err


def test_plot_of_a_missing_folder(tmp_path):
    rc, _, err = cli(["plot", tmp_path / "nope"])
    assert_one_line_error(rc, err)


# ------------------------------------------------------------------------------ long values

LONG_CASES = [
    ("family", "robots:\n  family: " + "a" * 200_000 + "\n"),
    ("digits", "gains:\n  mu2: " + "9" * 100_000 + "\n"),
    ("float_digits", "gains:\n  mu2: 1." + "9" * 100_000 + "e+400\n"),
    ("key", "gains:\n  " + "k" * 100_000 + ": 1.0\n"),
    ("list", "initial:\n  e0: [" + ", ".join(["1.0"] * 30_000) + "]\n"),
]


@pytest.mark.parametrize("name,text", LONG_CASES, ids=[n for n, _ in LONG_CASES])
def test_long_values_are_shortened(tmp_path, name, text):
    cfg = tmp_path / "long.yaml"
    cfg.write_text(text)
    rc, _, err = cli(["run", cfg, "-o", tmp_path / "o"])
    assert_one_line_error(rc, err)
    assert len(err) < 1000, len(err)


def test_long_name_shortened_in_io_error(tmp_path, monkeypatch):
    """A 100 000-character name becomes the default output folder runs/<name>: the I/O error
    (file name too long, exit 3) quotes it shortened."""
    cfg = tmp_path / "long.yaml"
    cfg.write_text("name: " + "n" * 100_000 + "\n")
    monkeypatch.chdir(tmp_path)
    rc, _, err = cli(["run", cfg])
    assert_one_line_error(rc, err, codes=(2, 3))
    assert len(err) < 1000 and "characters" in err


def test_long_override_value_is_shortened(tmp_path):
    rc, _, err = cli(["run", PAIR, "robots.family=" + "b" * 150_000, "-o", tmp_path / "o"])
    assert_one_line_error(rc, err)
    assert len(err) < 1000


# ------------------------------------------------------------------------------ subprocesses

def _module(*argv, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "jaxsync", *map(str, argv)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT_S)


@pytest.mark.parametrize("cmd", ["run", "sweep"])
def test_fifo_as_config_refused_without_opening(tmp_path, cmd):
    """A FIFO would block open() forever: it is refused from stat alone (subprocess, so that a
    regression is a timeout, not a hung test session)."""
    fifo = tmp_path / "f.yaml"
    os.mkfifo(fifo)
    r = _module(cmd, fifo, "-o", tmp_path / "o", cwd=tmp_path)
    assert_one_line_error(r.returncode, r.stderr)
    assert "FIFO" in r.stderr


def test_fifo_as_results_file(tmp_path):
    os.mkfifo(tmp_path / "results.nc")
    r = _module("plot", tmp_path, cwd=tmp_path)
    assert_one_line_error(r.returncode, r.stderr)


def test_module_entry_bad_option_one_line(tmp_path):
    r = _module("sweep", TINY, "--devices", "-2", cwd=tmp_path)
    assert_one_line_error(r.returncode, r.stderr)
    assert "--devices" in r.stderr

