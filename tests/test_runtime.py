"""XLA's loop options (jaxsync.runtime.LOOP_FLAGS; docs/performance.md, "XLA's small-loop
threshold"): added to XLA_FLAGS by every entry point unless the user sets the options, and
honoured by the jaxlib in use."""
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

from jaxsync.runtime import LOOP_FLAGS, with_loop_flags

ROOT = Path(__file__).resolve().parents[1]


def test_with_loop_flags_adds_both_and_respects_the_users_own():
    assert with_loop_flags("") == " ".join(LOOP_FLAGS)
    dev = "--xla_force_host_platform_device_count=3"
    assert with_loop_flags(dev).split() == [dev, *LOOP_FLAGS]
    for own in ("--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1",
                "--xla_disable_hlo_passes=algsimp"):
        assert with_loop_flags(f"{dev} {own}") == f"{dev} {own}"     # the user's choice wins


def test_the_tests_compile_time_loops_whole():
    """The options reach XLA (conftest sets them before jax starts): a while loop of this
    process is compiled into one kernel (XLA:CPU marks it ``xla_cpu_small_call``; under its
    default threshold this loop, 8 KiB of state, is not: verified)."""
    assert all(f in os.environ["XLA_FLAGS"] for f in LOOP_FLAGS)
    f = lambda x: jax.lax.fori_loop(0, 100, lambda i, y: jnp.sin(y) * 1.01 + y, x)  # noqa: E731
    assert "xla_cpu_small_call" in jax.jit(f).lower(jnp.ones((256, 4))).compile().as_text()


def test_the_command_line_sets_them_before_any_command_loads_jax():
    """``jaxsync`` (cli.main) adds the options first; ``jaxsync optimize`` and ``rerun`` load
    jax while reading their inputs, before setup_jax, so setup_jax alone would be too late."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    code = ("import os, sys\n"
            "from jaxsync.cli import main\n"
            "rc = main(['optimize', 'no-such-file.yaml'])\n"
            "print(rc, 'jax' in sys.modules, os.environ.get('XLA_FLAGS', ''))\n")
    p = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    rc, _, flags = p.stdout.strip().splitlines()[-1].split(" ", 2)
    assert rc != "0" and flags.split() == list(LOOP_FLAGS)


def _exit_now_script(compute: bool) -> subprocess.CompletedProcess:
    code = ("import atexit, sys\n"
            "import jax, jax.numpy as jnp\n"
            "from jaxsync import cli\n"
            + ("jnp.ones(3).block_until_ready()\n" if compute else "")
            + "atexit.register(lambda: print('ATEXIT RAN'))\n"
            "print('written before the exit', end='')\n"   # no newline: still in the pipe's buffer
            "sys.stderr.write('err line')\n"
            "cli._exit_now(3)\n"
            "print(' and returned')\n")
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


def test_a_finished_process_exits_without_teardown_and_loses_no_output():
    """cli._exit_now (docs/performance.md, "The main job, measured"): once jax has started a
    backend, the process leaves with the given code through os._exit, the interpreter's exit
    hooks (jax's executable teardown among them) do not run, and what was printed but still
    buffered on a pipe arrives."""
    p = _exit_now_script(compute=True)
    assert p.returncode == 3
    assert p.stdout == "written before the exit"        # flushed; atexit skipped; no return
    assert p.stderr.endswith("err line")


def test_without_a_backend_the_process_exits_the_ordinary_way():
    p = _exit_now_script(compute=False)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout == "written before the exit and returned\nATEXIT RAN\n"


def test_a_chunk_program_built_without_the_loop_options_says_so(monkeypatch, caplog):
    """A library user who builds chunk programs in a process without jaxsync's loop options
    gets one warning (the results would differ at round-off from the command line's); the
    tests' own process (conftest sets the options) and a user's own setting get none."""
    import logging

    from jaxsync.sweep import engine as E
    monkeypatch.setattr(E, "_WARNED_LOOP_FLAGS", [])
    assert E.warn_without_loop_flags() is False                 # this process has them
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    with caplog.at_level(logging.WARNING, logger=E.log.name):
        assert E.warn_without_loop_flags() is True
        assert E.warn_without_loop_flags() is False             # once per process
    assert "jaxsync.runtime.use_loop_flags()" in caplog.text
    monkeypatch.setattr(E, "_WARNED_LOOP_FLAGS", [])
    monkeypatch.setenv("XLA_FLAGS", "--xla_disable_hlo_passes=algsimp")   # the user's choice
    assert E.warn_without_loop_flags() is False
