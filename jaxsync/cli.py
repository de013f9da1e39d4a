"""Command line: `jaxsync run|bounds|sweep|radius|plot ...`. Argument parsing, precision, exit
codes; no maths.

Exit codes (docs/reliability.md): 0 ok; 1 internal bug (traceback); 2 bad input (one line, no
traceback unless --debug); 3 I/O error (unwritable output, disk full); 75 output folder locked;
130/143 interrupted by SIGINT/SIGTERM (one line; for a sweep, the resume command).

Every option is checked by its argparse type (finite numbers in range, integers in range) and
every error is one line: long values are shortened, with their length, by ``_one_line``.
"""
from __future__ import annotations

import argparse
import errno
import math
import os
import re
import shlex
import sys
import time
from pathlib import Path

# Nothing here imports numpy or jax at load: main() installs the signal handlers before any
# heavy import (jaxsync.codes and jaxsync.runtime load numpy), so they are imported where used.

#: what ``jaxsync --help`` says the program is.
DESCRIPTION = ("jaxsync: batch simulation of cooperative robot synchronization with estimated "
               "state feedback (observer-based controller, Theorem 3 gain bounds). Commands: "
               "run one configuration, check its gains against Theorem 3 (bounds), sweep gain "
               "sets x initial conditions into convergence maps (sweep), estimate critical "
               "radii (radius), redraw figures (plot), optimise gains (optimize).")

#: largest --chunk-size (the sweep file's engine.chunk_size has the same bound).
MAX_CHUNK_SIZE = 2**24
#: largest --devices: CPU host devices XLA is asked to create (one per core is the default).
MAX_DEVICES = 1024
#: largest --max-iter of a radius study (each bisection step halves log(hi/lo)).
MAX_BISECT_ITER = 1000
#: largest --eta0 (its square enters mu2* (44); far above any feasible eta0 < M_m mu1 / 2).
MAX_ETA0 = 1e100
#: largest radius limit (error-space units); larger radii only overflow the initial state.
MAX_RADIUS = 1e100
#: largest --lo/--hi of a threshold study (the gains' own bound, config.MAX_GAIN)
MAX_GAIN_OPT = 1e100
#: largest --init-timeout / --shared-grace [s] (one day).
MAX_WAIT_S = 86400
#: longest run of non-blank characters an error line shows unshortened.
MAX_TOKEN_CHARS = 120
#: longest error line (after shortening tokens) before the rest is cut.
MAX_LINE_CHARS = 2000


class CliError(Exception):
    def __init__(self, message, code=None):
        from .codes import EXIT_INPUT
        super().__init__(message)
        self.code = EXIT_INPUT if code is None else code


def _one_line(msg) -> str:
    """``msg`` on one line; every run of more than MAX_TOKEN_CHARS non-blank characters (a
    200 000-character name, a 100 000-digit number) is shortened to its head and tail with its
    length, and the line to MAX_LINE_CHARS."""
    text = " ".join(str(msg).split())

    def cut(m):
        t = m.group(0)
        return f"{t[:60]}...{t[-20:]} [{len(t)} characters]"
    text = re.sub(r"\S{%d,}" % (MAX_TOKEN_CHARS + 1), cut, text)
    if len(text) > MAX_LINE_CHARS:
        text = text[:MAX_LINE_CHARS - 40] + f"... [{len(text)} characters]"
    return text


def _shown(s: str) -> str:
    return repr(s) if len(s) <= 40 else f"{s[:30]!r}... [{len(s)} characters]"


def _int_opt(lo: int, hi: int):
    """argparse type: an integer in [lo, hi] (decimal digits only: no 1e3, no 0x10)."""
    def integer(s: str) -> int:
        t = s.strip()
        if not re.fullmatch(r"[+-]?[0-9]{1,19}", t):
            raise argparse.ArgumentTypeError(f"expected an integer in {lo}..{hi}, got {_shown(s)}")
        v = int(t)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be in {lo}..{hi}, got {v}")
        return v
    return integer


def _float_opt(lo: float, hi: float, lo_open: bool = True, hi_open: bool = False):
    """argparse type: a finite number in (lo, hi] (or [lo, hi], (lo, hi), per the flags)."""
    def number(s: str) -> float:
        t = s.strip()
        try:
            if len(t) > 64:
                raise ValueError
            v = float(t)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {_shown(s)}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {_shown(s)}")
        if (v <= lo if lo_open else v < lo) or (v >= hi if hi_open else v > hi):
            raise argparse.ArgumentTypeError(
                f"must be in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}, "
                f"got {v:g}")
        return v
    return number


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage block): ``jaxsync: error: ...``, exit 2."""

    def error(self, message):
        from .codes import EXIT_INPUT
        self.exit(EXIT_INPUT, f"jaxsync: error: {_one_line(message)} (see jaxsync "
                              f"{self.prog.split(' ', 1)[1] + ' ' if ' ' in self.prog else ''}"
                              f"--help)\n")


def _check_regular_file(path: str, what: str) -> None:
    """Exit 2 unless ``path`` is a regular file (checked with stat, never opened: a FIFO would
    block the open, a device or folder is not a config)."""
    import stat
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise CliError(f"{what} {path}: no such file") from None
    except OSError as exc:
        raise CliError(f"{what} {path}: cannot read ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        kind = ("a directory" if stat.S_ISDIR(st.st_mode) else "a FIFO (named pipe)"
                if stat.S_ISFIFO(st.st_mode) else "a character device" if stat.S_ISCHR(st.st_mode)
                else "a block device" if stat.S_ISBLK(st.st_mode) else "a socket"
                if stat.S_ISSOCK(st.st_mode) else "not a regular file")
        raise CliError(f"{what} {path}: is {kind}, not a regular file")


def _probe_writable(out: Path):
    """Pre-flight: fail with exit 3 before any compile if the output folder is unwritable."""
    from .codes import EXIT_IO
    try:
        out.mkdir(parents=True, exist_ok=True)
        # one name per process: the processes of a multi-host run probe the same folder, and
        # a shared name let one unlink the other's probe (exit 3, seen under load)
        probe = out / f".jaxsync_probe.{os.getpid()}"
        with open(probe, "wb") as fh:
            fh.write(b"ok")
        probe.unlink()
    except OSError as exc:
        raise CliError(f"cannot write to output folder {out}: {exc.strerror or exc}", EXIT_IO)


def _probe_writable_file(path: Path, what: str) -> None:
    """Pre-flight for an output file: its folder takes a new file (probe created and removed);
    an OSError (exit 3) naming ``path`` otherwise, before any computation."""
    path = Path(path)
    if path.is_dir():
        raise OSError(errno.EISDIR, f"cannot write {what} {path}: is a directory")
    probe = path.parent / f".{path.name[:100]}.probe-{os.getpid()}"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)   # as the writer will
        with open(probe, "xb") as fh:
            fh.write(b"ok")
        probe.unlink()
    except OSError as exc:
        raise OSError(exc.errno, f"cannot write {what} {path}: {exc.strerror or exc}") from None


def _num(v, fmt: str) -> str:
    """A summary number for the terminal: ``fmt`` when finite, else what it is (inf, nan, n/a);
    the summary stores inf as the string "inf" and NaN as null."""
    if isinstance(v, bool) or v is None:
        return "n/a" if v is None else str(v)
    if isinstance(v, str):
        return v
    x = float(v)
    return format(x, fmt) if math.isfinite(x) else str(x)


def _set_file_overrides(path, sweep: bool = False) -> list:
    """The overrides of ``--set-file FILE``: a YAML mapping of dotted run-config keys (e.g. the
    gains.yaml of jaxsync optimize) -> value. For run/bounds each entry is an override tuple
    (key, value, file:line), validated like a command-line override and reported at its line;
    for a sweep (radius, threshold) each becomes ``set.KEY=VALUE`` (it applies to the base)."""
    import json
    from . import _yaml
    from .config import ConfigError
    from .schema import describe, key_location
    _check_regular_file(path, "--set-file")
    try:
        raw = _yaml.load_file(path, require_mapping=True)
    except _yaml.YAMLInputError as e:
        raise ConfigError(e.problem, location=e.location) from None
    out = []
    for k, v in raw.items():
        loc = key_location(raw, k, path)
        if not isinstance(k, str) or not k.strip() or any(not s for s in k.split(".")):
            raise ConfigError(f"--set-file: key {k!r} is not a dotted key path (e.g. gains.mu1)",
                              location=loc)
        if sweep:
            try:
                text = json.dumps(v, allow_nan=False)
            except (TypeError, ValueError):
                raise ConfigError(f"{k}: --set-file value {describe(v)} is not plain data",
                                  key=k, location=loc) from None
            out.append(f"set.{k}={text}")
        else:
            out.append((k, v, loc))
    return out


def _with_set_file(args, sweep: bool = False) -> None:
    """Put --set-file's overrides before the command line's (so those win)."""
    if getattr(args, "set_file", None):
        args.overrides = _set_file_overrides(args.set_file, sweep) + list(args.overrides)


def cmd_run(args) -> int:
    from .codes import EXIT_OK
    from .runtime import setup_jax
    from .config import dump_yaml, load_run_config
    _check_regular_file(args.config, "config")
    _with_set_file(args)
    cfg = load_run_config(args.config, args.overrides)
    out = Path(args.out) if args.out else Path("runs") / cfg.name
    if (out / "summary.json").exists() and not args.overwrite:
        raise CliError(f"output folder {out} already holds a finished run; pass --overwrite to "
                       f"replace it or -o to choose another folder")
    _probe_writable(out)
    setup_jax()
    from .runner import run_to_folder
    written = []
    s = run_to_folder(cfg, out, dump_yaml(cfg), figure=not args.no_figure, written=written,
                      overrides=[o if isinstance(o, str) else f"{o[0]}={o[1]}"
                                 for o in args.overrides])
    integ = s["integration"]
    print(f"{cfg.name}: {s['verdict']}  (status {s['status']})")
    for k, v in s["errors"].items():
        print(f"  {k}: final {_num(v['final'], '.3e')} rad, peak {_num(v['peak'], '.3e')} rad")
    ve = s["verdict_errors"]
    print(f"  ultimate bound over the final {_num(ve['window'], 'g')} s: "
          + ", ".join(f"{k} {_num(ve[k]['ultimate_bound'], '.3e')}" for k in ("e", "e_pair", "q_tilde"))
          + f" rad, z {_num(ve['z']['ultimate_bound'], '.3e')} rad/s "
          f"({_num(ve['ultimate_bound'], '.3g')} x the tolerances)")
    print(f"  decay rate of ||s_c||: {_num(s['decay_rate_s_c'], '.4g')} 1/s;  peak torque: "
          + ", ".join(f"{k} {_num(v, '.3g')} N m" for k, v in s["peak_torque"].items()))
    print(f"  RK4: dt {integ['dt']:g} s x {integ['substeps']} substeps, h*rho = "
          f"{_num(integ['h_rho'], '.3g')}"
          + ("" if integ["step_ok"] else f"  WARNING: {integ['warning']}"))
    print(f"  wrote {out}/ ({', '.join(written)})")
    return EXIT_OK


def cmd_bounds(args) -> int:
    from .runtime import setup_jax
    from .config import load_run_config
    _check_regular_file(args.config, "config")
    cfg = load_run_config(args.config, args.overrides)
    if args.json:
        _probe_writable_file(Path(args.json), "--json")
    setup_jax()
    from .bounds_cli import bounds_for_config
    return bounds_for_config(cfg, variant=args.variant, json_path=args.json, eta0=args.eta0)


def _init_distributed(args) -> None:
    """jax.distributed.initialize with the CLI's coordinator/process options; what is not
    given is auto-detected by JAX (SLURM, Open MPI, Cloud TPU, JAX_COORDINATOR_ADDRESS)."""
    import jax
    if args.coordinator:
        _precheck_coordinator(args.coordinator, args.process_id, args.init_timeout)
    try:
        jax.distributed.initialize(coordinator_address=args.coordinator,
                                   num_processes=args.num_processes, process_id=args.process_id,
                                   initialization_timeout=args.init_timeout)
    except (RuntimeError, ValueError, TypeError) as exc:
        msg = " ".join(str(exc).split())[:300]
        raise CliError(f"jax.distributed.initialize failed: {msg}", 2)


def _precheck_coordinator(addr: str, process_id: int, timeout_s: float) -> None:
    """Clear one-line errors for the common multi-host mistakes, before JAX's coordination
    client (which aborts the whole process with a C++ stack trace when it cannot connect):
    a malformed address, a coordinator port that process 0 cannot bind, a coordinator that
    another process cannot reach within the initialisation timeout."""
    import socket
    host, sep, port_s = addr.rpartition(":")
    if not sep or not host or not port_s.isdigit() or not 0 < int(port_s) < 65536:
        raise CliError(f"--coordinator {addr!r} is not HOST:PORT", 2)
    port = int(port_s)
    if process_id == 0:
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
                sock.bind(("", port))
        except OSError as exc:
            raise CliError(f"--coordinator {addr}: process 0 cannot listen on port {port} "
                           f"({exc.strerror or exc})", 2)
        return
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            socket.create_connection((host.strip("[]"), port), timeout=1.0).close()
            return
        except OSError as exc:
            if time.monotonic() >= deadline:
                raise CliError(f"--coordinator {addr}: not reachable within {timeout_s:g} s "
                               f"({exc.strerror or exc}); is process 0 running?", 2)
            time.sleep(0.5)


def _check_distributed_args(args) -> bool:
    """Whether this is a multi-host run; bad option combinations exit 2 before any output."""
    given = [args.coordinator, args.num_processes, args.process_id]
    if any(v is not None for v in given) and not all(v is not None for v in given):
        raise CliError("--coordinator, --num-processes and --process-id go together "
                       "(or give none of them and let JAX detect the cluster)", 2)
    if args.num_processes is not None and not (args.num_processes >= 1 and
                                               0 <= args.process_id < args.num_processes):
        raise CliError(f"--process-id {args.process_id} is not in 0..{args.num_processes - 1} "
                       f"(--num-processes {args.num_processes})", 2)
    return bool(args.distributed or args.coordinator)


def _early_signal_check() -> None:
    """A signal received during the start-up (the handler only records it): stop now."""
    from .sweep.store import signals
    if signals.received() is not None:
        raise _Interrupted(signals.received())


class _Interrupted(Exception):
    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def cmd_sweep(args) -> int:
    from .runtime import default_xla_flags, setup_jax
    from .sweep import spec as S
    distributed = _check_distributed_args(args)
    _check_regular_file(args.sweep, "sweep file")
    _with_set_file(args, sweep=True)
    cfg = S.load_sweep_config(args.sweep, args.overrides)
    out = Path(args.out) if args.out else Path("runs") / cfg.name
    args._folder = out          # an interruption from here on names it if it exists
    # The size guard first, from the sweep file alone (Python ints, before jax is imported);
    # the engine checks again with the substep count it chooses.
    S.check_size(cfg, allow_large=args.allow_large, max_points=args.max_points, out_dir=out)
    _early_signal_check()
    _probe_writable(out)
    _early_signal_check()
    if args.devices:
        os.environ["JAXSYNC_DEVICES"] = str(args.devices)
    default_xla_flags()
    setup_jax()
    _early_signal_check()
    if distributed:
        _init_distributed(args)
    from .sweep.engine import run_sweep
    from .sweep.store import StoreError
    try:
        return run_sweep(cfg, out, argv=["sweep"] + list(args.raw_argv), chunk_size=args.chunk_size,
                         overwrite=args.overwrite, allow_large=args.allow_large,
                         max_points=args.max_points, plot=not args.no_plot,
                         shared_grace_s=args.shared_grace)
    except StoreError as exc:
        raise CliError(str(exc), exc.exit_code)


def check_radius_size(cfg, allow_large: bool, max_points: int) -> int:
    """The radius study's size guard (gain points x directions, from Python ints, before jax):
    ConfigError (exit 2) above ``max_points`` unless ``allow_large``. Returns the count."""
    from .config import ConfigError
    from .sweep import spec as S
    n = S.n_gain_points(cfg) * int(cfg.initial.count)
    if n > max_points and not allow_large:
        raise ConfigError(f"radius study has {n} elements ({S.n_gain_points(cfg)} gain points x "
                          f"{cfg.initial.count} directions (initial.count)): more than "
                          f"--max-points {max_points}; pass --allow-large (or raise --max-points) "
                          f"to run it anyway", key="axes")
    return n


def _start_study(args, out: Path) -> None:
    """Start-up shared by the radius and threshold studies: the output folder (probed
    writable), the devices, jax; neither is resumable nor has a chunk boundary the CLI sees,
    so from here on a signal stops it at once."""
    args._folder = out
    _early_signal_check()
    _probe_writable(out)
    if args.devices:
        os.environ["JAXSYNC_DEVICES"] = str(args.devices)
    default_xla_flags()
    setup_jax()
    _early_signal_check()
    from .sweep.store import signals
    signals.set_graceful(False)


def cmd_radius(args) -> int:
    from .runtime import default_xla_flags, setup_jax
    from .sweep.spec import load_sweep_config
    if args.r_min is not None and args.r_max is not None and not args.r_min < args.r_max:
        raise CliError(f"--r-min {args.r_min:g} must be below --r-max {args.r_max:g}")
    _check_regular_file(args.sweep, "sweep file")
    _with_set_file(args, sweep=True)
    cfg = load_sweep_config(args.sweep, args.overrides)
    check_radius_size(cfg, args.allow_large, args.max_points)
    out = Path(args.out) if args.out else Path("runs") / f"{cfg.name}_radius"
    _start_study(args, out)
    from .sweep.radius import run_radius
    return run_radius(cfg, out, r_min=args.r_min, r_max=args.r_max, rtol=args.rtol,
                      max_iter=args.max_iter, chunk_size=args.chunk_size,
                      plot=not args.no_plot, argv=["radius"] + list(args.raw_argv))


def _results_file(run_dir: Path) -> Path:
    """RUN_DIR/results.nc of a finished sweep, checked (exit 2, one line, otherwise)."""
    if not run_dir.is_dir():
        raise CliError(f"{run_dir}: no such folder (give the output folder of a sweep)")
    nc = run_dir / "results.nc"
    if not os.path.lexists(nc):
        raise CliError(f"{run_dir} holds no results.nc (jaxsync sweep); run or finish it first")
    _check_regular_file(str(nc), "results file")
    return nc


def cmd_rerun(args) -> int:
    from .codes import EXIT_BUG, EXIT_OK
    run_dir = Path(args.run_dir)
    nc = _results_file(run_dir)
    from .sweep.rerun import RerunError, locate
    from .sweep.store import open_results
    try:
        locate(open_results(nc), args.index)     # a bad index: one line before any output
    except RerunError as exc:
        raise CliError(str(exc)) from None
    out = Path(args.out) if args.out else run_dir / f"rerun_{args.index}"
    if (out / "summary.json").exists() and not args.overwrite:
        raise CliError(f"output folder {out} already holds a finished run; pass --overwrite to "
                       f"replace it or -o to choose another folder")
    _probe_writable(out)
    from .runtime import setup_jax
    setup_jax()
    from .sweep.rerun import RERUN_RTOL, format_rows, rerun
    try:
        ok, rows, summary, out = rerun(run_dir, args.index, out=out, figure=not args.no_figure)
    except (RerunError, KeyError) as exc:
        raise CliError(str(exc)) from None
    print(format_rows(rows))
    print(f"  wrote {out}/ (resolved_config.yaml, trajectory.npz, summary.json"
          + ("" if args.no_figure else ", figure.png, figure.pdf") + ")")
    if ok:
        print(f"jaxsync rerun: status and metrics equal the stored ones (floats to "
              f"{RERUN_RTOL:g} relative)")
        return EXIT_OK
    bad = ", ".join(r[0] for r in rows if r[3] is False)
    print(f"jaxsync rerun: MISMATCH with results.nc in {bad} (a reproducibility failure: "
          f"please report it)", file=sys.stderr)
    return EXIT_BUG


def cmd_check(args) -> int:
    from .codes import EXIT_INPUT, EXIT_OK
    run_dir = Path(args.run_dir)
    if not run_dir.is_dir():
        raise CliError(f"{run_dir}: no such folder")
    names = [n for n in ("results.nc", "radius.nc", "threshold.nc")
             if os.path.lexists(run_dir / n)]
    if not names:
        raise CliError(f"{run_dir} holds no results.nc, radius.nc or threshold.nc")
    from .sweep.store import open_results
    from .sweep.store.cf import check_dataset
    bad = 0
    for n in names:
        _check_regular_file(str(run_dir / n), "results file")
        try:
            ds = open_results(run_dir / n)
        except Exception as exc:   # unreadable netCDF: say so in one line
            raise CliError(f"{run_dir / n}: cannot be read as netCDF ({_one_line(exc)[:200]})")
        problems = check_dataset(ds)
        for pr in problems:
            print(f"{n}: {pr}")
        print(f"jaxsync check: {n}: {len(ds.variables)} variables, "
              + ("every one with units and long_name, flags decode" if not problems
                 else f"{len(problems)} problem(s)"))
        bad += bool(problems)
    return EXIT_INPUT if bad else EXIT_OK


def cmd_threshold(args) -> int:
    from .runtime import default_xla_flags, setup_jax
    from .sweep.spec import load_sweep_config
    if args.lo is not None and args.hi is not None and not args.lo < args.hi:
        raise CliError(f"--lo {args.lo:g} must be below --hi {args.hi:g}")
    _check_regular_file(args.sweep, "sweep file")
    _with_set_file(args, sweep=True)
    cfg = load_sweep_config(args.sweep, args.overrides)
    from .sweep.threshold import _other_config, bracket_for, resolve_gain
    gpath = resolve_gain(args.gain)
    bracket_for(cfg, gpath, args.lo, args.hi)          # bad bracket: one line, before jax
    from .sweep import spec as S
    other = _other_config(cfg, gpath)
    n = S.n_gain_points(other) * S.n_ic(other)
    if n > args.max_points and not args.allow_large:
        raise CliError(f"threshold study has {n} runs per round ({S.n_gain_points(other)} gain "
                       f"points x {S.n_ic(other)} ICs): more than --max-points "
                       f"{args.max_points}; pass --allow-large to run it anyway")
    out = Path(args.out) if args.out else Path("runs") / f"{cfg.name}_threshold"
    _start_study(args, out)
    from .sweep.threshold import run_threshold
    return run_threshold(cfg, gpath, out, lo=args.lo, hi=args.hi, rtol=args.rtol,
                         level=args.level, max_iter=args.max_iter, probe=args.probe,
                         chunk_size=args.chunk_size, plot=not args.no_plot,
                         argv=["threshold"] + list(args.raw_argv))


def cmd_plot(args) -> int:
    from .codes import EXIT_OK
    run_dir = Path(args.run_dir)
    if not run_dir.is_dir():
        raise CliError(f"{run_dir}: no such folder (give the output folder of a sweep or of a "
                       f"radius study)")
    # a sweep folder's results.nc, else a radius study's radius.nc (docs/sweeps.md)
    nc = next((run_dir / n for n in ("results.nc", "radius.nc")
               if os.path.lexists(run_dir / n)), None)
    if nc is None:
        raise CliError(f"{run_dir} holds no results.nc (jaxsync sweep) or radius.nc (jaxsync "
                       f"radius); run or finish it first")
    _check_regular_file(str(nc), "results file")
    from .plots import PlotRequestError, ResultsFileError, plot_run_dir
    opts = {}
    if args.color:
        opts["colors"] = [args.color]
    try:
        paths = plot_run_dir(run_dir, **opts)
    except (ResultsFileError, PlotRequestError) as exc:
        raise CliError(str(exc)) from None
    for pth in paths:
        print(f"jaxsync plot: wrote {pth}")
    return EXIT_OK


def cmd_optimize(args) -> int:
    """jaxsync optimize FILE -o OUT: free, certified, random-search and validation phases
    (docs/optimize.md); rerun the same command to resume an interrupted run."""
    from .codes import EXIT_INTERRUPTED, EXIT_OK, EXIT_STALLED
    from .runtime import setup_jax
    from .optimize.spec import load_optimize_config
    _check_regular_file(args.file, "optimize file")
    cfg = load_optimize_config(args.file, args.overrides)
    out = Path(args.out) if args.out else Path("runs") / cfg.name
    args._folder = out
    if (out / "summary.json").exists() and not (args.overwrite or args.resume_done):
        raise CliError(f"output folder {out} already holds a finished optimisation; pass "
                       f"--overwrite to replace it or -o to choose another folder")
    _early_signal_check()
    _probe_writable(out)
    setup_jax()
    _early_signal_check()
    from .optimize.run import StalledError, run_optimize, validation_table
    written = []
    try:
        code, s = run_optimize(cfg, out, overwrite=args.overwrite, figure=not args.no_figure,
                               written=written)
    except StalledError as exc:
        raise CliError(f"jaxsync optimize: {exc}", EXIT_STALLED) from None
    if code in EXIT_INTERRUPTED:
        print(_interrupt_line(args, code - 128), file=sys.stderr, flush=True)
        return code
    print(validation_table(s["validation"]))
    print(f"  wrote {out}/ ({', '.join(written)})")
    return EXIT_OK


def make_parser():
    from .codes import HEATMAP_COLORS, THM3_VARIANTS
    chunk = _int_opt(1, MAX_CHUNK_SIZE)
    devices = _int_opt(1, MAX_DEVICES)
    points = _int_opt(1, 2**62)
    radius = _float_opt(0.0, MAX_RADIUS)
    ap = _Parser(prog="jaxsync", description=DESCRIPTION,
                 epilog="Run 'jaxsync COMMAND --help' for a command's options. Exit codes: 0 ok, "
                        "2 bad input, 3 I/O error, 75 output folder locked, 130/143 interrupted "
                        "(docs/reliability.md).")
    ap.add_argument("--debug", action="store_true", help="show tracebacks for bad input")
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="simulate one configuration and write trajectory, summary, figure")
    r.add_argument("config", help="run configuration (YAML), e.g. configs/pelican_pair.yaml")
    r.add_argument("overrides", nargs="*", help="a.b=value overrides (validated like the file)")
    r.add_argument("-o", "--out", help="output folder (default runs/<name>)")
    r.add_argument("--overwrite", action="store_true", help="replace a finished run in the folder")
    r.add_argument("--no-figure", action="store_true",
                   help="write no figure.png/pdf (only the config, trajectory and summary)")
    r.add_argument("--set-file", metavar="FILE", default=None,
                   help="a YAML mapping of dotted keys applied like overrides (before the "
                        "command line's), e.g. the gains.yaml of jaxsync optimize")
    r.set_defaults(func=cmd_run)
    b = sub.add_parser("bounds", help="Theorem 3 constants and gain bounds for a configuration")
    b.add_argument("config")
    b.add_argument("overrides", nargs="*")
    b.add_argument("--variant", choices=THM3_VARIANTS, default=THM3_VARIANTS[0])
    b.add_argument("--eta0", type=_float_opt(0.0, MAX_ETA0), default=0.02,
                   help="fixed eta0 > 0 (condition (23)) for the printed mu2* (default 0.02)")
    b.add_argument("--json", metavar="FILE", help="also write the report as JSON")
    b.set_defaults(func=cmd_bounds)
    s = sub.add_parser("sweep", help="run or resume a sweep of gain sets x initial conditions")
    s.add_argument("sweep")
    s.add_argument("overrides", nargs="*", help="a.b=value overrides of the sweep file")
    s.add_argument("-o", "--out", help="output folder (default runs/<name>); rerun to resume")
    s.add_argument("--overwrite", action="store_true", help="move a different sweep in the folder aside")
    s.add_argument("--allow-large", action="store_true", help="run a sweep above --max-points")
    s.add_argument("--max-points", type=points, default=2_000_000)
    s.add_argument("--chunk-size", type=chunk, default=None,
                   help="runs per chunk (not result-affecting)")
    s.add_argument("--devices", type=devices, default=None,
                   help="CPU host devices (default: one per core)")
    s.add_argument("--distributed", action="store_true",
                   help="multi-host: jax.distributed.initialize() (cluster auto-detected unless "
                        "--coordinator/--num-processes/--process-id are given); every process "
                        "runs the same command on the same (shared) output folder")
    s.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="multi-host coordinator address (process 0's host); implies --distributed")
    s.add_argument("--num-processes", type=_int_opt(1, 65536), default=None,
                   help="multi-host process count")
    s.add_argument("--process-id", type=_int_opt(0, 65535), default=None,
                   help="this process's index")
    s.add_argument("--init-timeout", type=_int_opt(1, MAX_WAIT_S), default=300,
                   help=argparse.SUPPRESS)
    # how long process 0 waits for the chunk files of workers that say they are done (tests)
    s.add_argument("--shared-grace", type=_float_opt(0.0, MAX_WAIT_S, lo_open=False),
                   default=None, help=argparse.SUPPRESS)
    s.add_argument("--no-plot", action="store_true")
    s.add_argument("--set-file", metavar="FILE", default=None,
                   help="a YAML mapping of dotted run-config keys applied to the base (as "
                        "set.KEY=VALUE overrides), e.g. the gains.yaml of jaxsync optimize")
    s.set_defaults(func=cmd_sweep)
    rd = sub.add_parser("radius", help="critical radius per direction by geometric bisection")
    # Defaults of the bisection: jaxsync/sweep/radius.py (DEFAULT_R_MIN, DEFAULT_R_MAX,
    # DEFAULT_RTOL, max_iter 30), written out here so --help needs no numpy import; the
    # procedure: docs/sweeps.md (critical radius).
    rd.add_argument("sweep", help="sweep file (YAML): gain axes, initial.count directions and "
                                  "initial.radii (the first bracket)")
    rd.add_argument("overrides", nargs="*", help="a.b=value overrides of the sweep file")
    rd.add_argument("-o", "--out", help="output folder (default runs/<name>_radius)")
    rd.add_argument("--r-min", type=radius, default=None, metavar="R",
                    help="smallest radius tried [error-space units]; failing there is censored "
                         "below (r_c reported 0) (default 1e-3)")
    rd.add_argument("--r-max", type=radius, default=None, metavar="R",
                    help="search limit [error-space units]; converging there is censored above "
                         "(r_c reported r_max) (default 64)")
    rd.add_argument("--rtol", type=_float_opt(0.0, 1.0, hi_open=True), default=None,
                    metavar="TOL", help="stop when hi/lo - 1 <= TOL (default 0.03)")
    rd.add_argument("--max-iter", type=_int_opt(1, MAX_BISECT_ITER), default=None,
                    metavar="N", help="most bisection steps per element (default 30)")
    rd.add_argument("--chunk-size", type=chunk, default=None,
                    help="elements per compiled call (default: engine.chunk_size of the sweep "
                         "file, at most the element count; not result-affecting)")
    rd.add_argument("--devices", type=devices, default=None,
                    help="CPU host devices (default: one per core)")
    rd.add_argument("--allow-large", action="store_true",
                    help="run a study above --max-points elements")
    rd.add_argument("--max-points", type=points, default=2_000_000,
                    help="most elements (gain points x directions) without --allow-large "
                         "(default 2000000)")
    rd.add_argument("--no-plot", action="store_true",
                    help="write radius.nc and the table only, no figures")
    rd.add_argument("--set-file", metavar="FILE", default=None,
                    help="a YAML mapping of dotted run-config keys applied to the base")
    rd.set_defaults(func=cmd_radius)
    pl = sub.add_parser("plot", help="redraw the figures of a sweep (results.nc) or a radius "
                                     "study (radius.nc) from its output folder",
                        description="Redraw the figures of a sweep folder (results.nc: heatmaps "
                                    "of two grid axes, a line plot for a 1-D sweep) or of a "
                                    "radius study folder (radius.nc: the critical-radius map) "
                                    "into RUN_DIR/figures, without recomputing anything.")
    pl.add_argument("run_dir", metavar="RUN_DIR",
                    help="output folder of jaxsync sweep or jaxsync radius")
    pl.add_argument("--color", choices=HEATMAP_COLORS,
                    help="the statistic drawn: converged_fraction, median_decay_rate and "
                         "ultimate_bound need a sweep's results.nc, critical_radius a radius "
                         "study's radius.nc "
                         "(default: every statistic the folder's file has)")
    pl.add_argument("overrides", nargs="*", help=argparse.SUPPRESS)
    pl.set_defaults(func=cmd_plot)
    rr = sub.add_parser("rerun", help="rerun one run of a finished sweep (trajectory, summary, "
                                      "figure) and check it against results.nc",
                        description="Rerun run INDEX of the sweep in RUN_DIR through the same "
                                    "path as 'jaxsync run' (its gains, initial condition and "
                                    "substeps from results.nc) into RUN_DIR/rerun_INDEX, and "
                                    "print whether its status and metrics equal the stored "
                                    "ones. Exit 0 when they do, 1 when not (docs/sweeps.md).")
    rr.add_argument("run_dir", metavar="RUN_DIR", help="output folder of jaxsync sweep")
    rr.add_argument("index", metavar="INDEX", type=_int_opt(0, 2**62),
                    help="global run index g = gain point * n_ic + initial condition, i.e. the "
                         "C-order flat index of a cell of results.nc's (axes..., ic) arrays")
    rr.add_argument("-o", "--out", help="output folder (default RUN_DIR/rerun_INDEX)")
    rr.add_argument("--overwrite", action="store_true", help="replace a finished rerun there")
    rr.add_argument("--no-figure", action="store_true", help="write no figure.png/pdf")
    rr.set_defaults(func=cmd_rerun)
    th = sub.add_parser("threshold", help="smallest converging value of one gain per gain point "
                                          "of the other axes, by vectorised bisection",
                        description="For every gain point of the sweep's other axes, bisect the "
                                    "smallest value of --gain whose CONVERGED fraction over "
                                    "the sweep's ICs is >= --level, to --rtol, assuming "
                                    "convergence is monotone in the gain; writes threshold.nc "
                                    "and a line plot against the Theorem 3 threshold "
                                    "(docs/sweeps.md). The bracket [--lo, --hi] is checked, not "
                                    "extended: points where lo converges or hi fails are "
                                    "flagged.")
    # Defaults: jaxsync/sweep/threshold.py (DEFAULT_RTOL, DEFAULT_LEVEL, DEFAULT_MAX_ITER),
    # written out here so --help needs no numpy import.
    th.add_argument("sweep", help="sweep file (YAML): the other axes give the gain points, "
                                  "initial.* the ICs; an axis on --gain gives the default "
                                  "bracket (its min and max) and is otherwise ignored")
    th.add_argument("overrides", nargs="*", help="a.b=value overrides of the sweep file")
    th.add_argument("--gain", required=True, metavar="G",
                    help="the bisected gain: mu2, mu1, K_p, K_d, coupling or scale")
    th.add_argument("--lo", type=_float_opt(0.0, MAX_GAIN_OPT), default=None, metavar="X",
                    help="lower end of the bracket: must fail (default: the sweep's axis min)")
    th.add_argument("--hi", type=_float_opt(0.0, MAX_GAIN_OPT), default=None, metavar="X",
                    help="upper end of the bracket: must converge (default: the axis max)")
    th.add_argument("--rtol", type=_float_opt(0.0, 1.0, hi_open=True), default=0.03,
                    metavar="TOL", help="stop when hi/lo - 1 <= TOL (default 0.03)")
    th.add_argument("--level", type=_float_opt(0.0, 1.0), default=1.0, metavar="F",
                    help="'converges' = CONVERGED fraction of the ICs >= F (default 1: all)")
    th.add_argument("--max-iter", type=_int_opt(1, MAX_BISECT_ITER), default=30, metavar="N",
                    help="most bisection steps per gain point (default 30)")
    th.add_argument("--probe", type=_int_opt(0, 64), default=0, metavar="N",
                    help="N extra log-spaced values per point that test the monotonicity "
                         "assumption afterwards (default 0)")
    th.add_argument("-o", "--out", help="output folder (default runs/<name>_threshold)")
    th.add_argument("--chunk-size", type=chunk, default=None,
                    help="runs per compiled call (not result-affecting)")
    th.add_argument("--devices", type=devices, default=None,
                    help="CPU host devices (default: one per core)")
    th.add_argument("--allow-large", action="store_true",
                    help="run a study above --max-points runs per round")
    th.add_argument("--max-points", type=points, default=2_000_000,
                    help="most runs per round (gain points x ICs) without --allow-large")
    th.add_argument("--no-plot", action="store_true", help="write threshold.nc and the table only")
    th.add_argument("--set-file", metavar="FILE", default=None,
                    help="a YAML mapping of dotted run-config keys applied to the base")
    th.set_defaults(func=cmd_threshold)
    op = sub.add_parser("optimize", help="optimise gains by differentiable simulation (optax), "
                                         "with a certified phase, a random-search baseline and "
                                         "held-out validation",
                        description="Optimise the free gains of an optimize file "
                                    "(docs/optimize.md): free optax steps, then (optionally) "
                                    "steps that keep the Theorem 3 margin >= 0, a random search "
                                    "with the same number of simulated trajectories, and a "
                                    "validation on held-out ICs and noise runs. Writes "
                                    "gains.yaml (for jaxsync run --set-file), summary.json and "
                                    "figures; the state is saved after every step and the "
                                    "same command resumes an interrupted run. Exit 4: too many "
                                    "consecutive non-finite steps.")
    op.add_argument("file", help="optimize file (YAML), e.g. configs/optimize_pelican.yaml")
    op.add_argument("overrides", nargs="*", help="a.b=value overrides of the optimize file "
                                                 "(set.KEY=v for the base)")
    op.add_argument("-o", "--out", help="output folder (default runs/<name>); rerun to resume")
    op.add_argument("--overwrite", action="store_true",
                    help="start afresh, replacing the state and results in the folder")
    op.add_argument("--no-figure", action="store_true", help="write no figures")
    op.set_defaults(func=cmd_optimize, resume_done=False)
    ck = sub.add_parser("check", help="check that a sweep/radius/threshold output describes "
                                      "itself (CF units, long_name, decodable flags)")
    ck.add_argument("run_dir", metavar="RUN_DIR",
                    help="output folder of jaxsync sweep, radius or threshold")
    ck.set_defaults(func=cmd_check)
    return ap


def _interrupt_line(args, signum: int) -> str:
    """The one line of an interruption; for a sweep whose folder exists, the resume command."""
    import signal as _signal
    name = _signal.Signals(signum).name
    folder = getattr(args, "_folder", None)
    cmd = getattr(args, "command", None)
    again = "jaxsync " + shlex.join([str(cmd)] + list(getattr(args, "raw_argv", [])))
    if cmd == "sweep" and folder is not None and Path(folder).is_dir():
        line = (f"jaxsync sweep: interrupted ({name}); the chunks saved in {folder} are kept. "
                f"Resume with: {again}")
    elif cmd == "optimize" and folder is not None and Path(folder).is_dir():
        line = (f"jaxsync optimize: interrupted ({name}); the state after the last step is "
                f"saved in {folder}/state.npz. Resume with: {again}")
    elif cmd == "radius":
        line = (f"jaxsync radius: interrupted ({name}); a radius study is not resumable, "
                f"nothing of it was saved. Rerun with: {again}")
    else:
        line = f"jaxsync{' ' + cmd if cmd else ''}: interrupted ({name})"
    return _one_line(line) if len(line) > MAX_LINE_CHARS else line


def _interrupted(args, signum: int) -> int:
    print(_interrupt_line(args, signum), file=sys.stderr, flush=True)
    return 128 + signum


#: the parsed arguments of the command in progress (for the line of a hard stop)
_CURRENT = {"args": None}


def main(argv=None) -> int:
    # Every command compiles with jaxsync's XLA loop options (jaxsync.runtime.LOOP_FLAGS):
    # set before any command's imports can load jax.
    from .runtime import use_loop_flags
    use_loop_flags()
    # Signal handlers first (before argparse, jax or numpy): a SIGINT/SIGTERM at any moment is
    # recorded (sweep, radius: acted on at the next check; a second one stops at once) and
    # ends in one line and exit 130/143, never in a silent kill or a swallowed exception.
    from .sweep.store import signals
    installed = signals.install()
    if installed and argv is None:      # a process: "stop at once" is an immediate exit
        signals.set_hard_stop(lambda signum: _interrupt_line(_CURRENT["args"], signum))
    try:
        code = _main(argv)
    finally:
        # The outcome is decided: a late signal must not print a second line or a traceback.
        # A process (argv None) keeps the recording handlers until it exits; an in-process
        # call (tests, scripts) gets its caller's handlers back.
        signals.settle()
        if installed and argv is not None:
            signals.uninstall()
        elif installed:
            signals.ignore()   # process exit: the interpreter's teardown would reset SIG_DFL
    if argv is None:
        _exit_now(code)
    return code


def _exit_now(code: int) -> None:
    """End a finished jaxsync process without the interpreter's teardown when that is safe.

    The teardown frees every compiled XLA executable one by one (jax's exit hook clears the
    backends): about 1 s after a sweep, measured (docs/performance.md, "The main job,
    measured"). By the time a command returns its exit code everything it writes has been
    written atomically and fsynced, so the process flushes its streams and logging and leaves
    with ``os._exit``. Not in a multi-process run (jax.distributed's own exit hook tells the
    coordination service this process is done) and not where jax never started a backend
    (nothing to free: the normal exit is as fast)."""
    jax = sys.modules.get("jax")
    if jax is None:
        return
    try:
        from jax._src import distributed, xla_bridge
        if not xla_bridge.backends_are_initialized() or distributed.global_state.client is not None:
            return
    except Exception:   # noqa: BLE001  (jax internals moved: exit the ordinary way)
        return
    import logging
    from .runtime import remove_partial_files
    remove_partial_files()   # a daemon thread's write to the trace cache, cut short
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:   # noqa: BLE001  (a closed pipe: nothing more can be said)
            pass
    # as sys.exit would: None is success, an int is the status
    os._exit(0 if code is None else code if isinstance(code, int) else 1)


def _main(argv) -> int:
    from .codes import EXIT_INPUT, EXIT_INTERRUPTED, EXIT_IO
    from .sweep.store import signals
    ap = make_parser()
    # Overrides may also follow options (`bounds cfg --variant x a.b=1`): argparse leaves such
    # trailing a.b=v tokens unrecognised; anything else unrecognised is still an error.
    raw_argv = list(sys.argv[2:] if argv is None else argv[1:])
    args = None
    try:
        try:
            args, extra = ap.parse_known_args(argv)
            args.raw_argv = raw_argv
            bad = [e for e in extra
                   if e.startswith("-") or "=" not in e or not hasattr(args, "overrides")]
            if bad:
                ap.error(f"unrecognized arguments: {' '.join(bad)}")
        except SystemExit as exc:        # argparse: an error (its one line is out) or --help
            if isinstance(exc, signals.TerminatedBySignal):
                raise
            return exc.code if isinstance(exc.code, int) else EXIT_INPUT
        if extra:
            args.overrides = list(args.overrides) + extra
        _CURRENT["args"] = args
        # run/bounds/plot have no chunk boundary to stop at: a signal stops them at once.
        signals.set_graceful(args.command in ("sweep", "radius", "threshold", "optimize"))
        _early_signal_check()
        from .config import ConfigError
        try:
            code = args.func(args)
        except (ConfigError, CliError) as exc:
            if args.debug:
                raise
            print(f"jaxsync: error: {_one_line(exc)}", file=sys.stderr)
            return getattr(exc, "code", EXIT_INPUT)
        except OSError as exc:
            if args.debug:
                raise
            what = (exc.strerror + (f": {exc.filename}" if exc.filename else "")
                    if exc.strerror else str(exc))
            print(f"jaxsync: I/O error: {_one_line(what)}", file=sys.stderr)
            return EXIT_IO
        except MemoryError:
            if args.debug:
                raise
            print("jaxsync: error: out of memory (a smaller sweep, --chunk-size or "
                  "--max-points helps)", file=sys.stderr)
            return EXIT_IO
        if signals.received() is not None and code not in EXIT_INTERRUPTED:
            # a signal after the last check (plots, assembly): the work is saved; say so
            return _interrupted(args, signals.received())
        return code
    except _Interrupted as exc:
        return _interrupted(args, exc.signum)
    except KeyboardInterrupt as exc:   # SIGINT (a second one during a sweep)
        return _interrupted(args, getattr(exc, "signum", 2))
    except signals.TerminatedBySignal as exc:
        return _interrupted(args, exc.signum)


if __name__ == "__main__":
    sys.exit(main())
