"""Command line: `jaxsync run|bounds ...`. Argument parsing, precision, exit codes; no maths.

Exit codes (RELIABILITY §3): 0 ok; 1 internal bug (traceback); 2 bad input (one line, no
traceback unless --debug); 3 I/O error (unwritable output, disk full).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from .codes import EXIT_INPUT, EXIT_IO, EXIT_OK, EXIT_SIGINT, HEATMAP_COLORS, THM3_VARIANTS
from .runtime import default_cpu_devices, setup_jax


class CliError(Exception):
    def __init__(self, message, code=EXIT_INPUT):
        super().__init__(message)
        self.code = code


def _probe_writable(out: Path):
    """Pre-flight: fail with exit 3 before any compile if the output folder is unwritable."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".jaxsync_probe"
        with open(probe, "wb") as fh:
            fh.write(b"ok")
        probe.unlink()
    except OSError as exc:
        raise CliError(f"cannot write to output folder {out}: {exc.strerror or exc}", EXIT_IO)


def cmd_run(args) -> int:
    from .config import dump_yaml, load_run_config
    cfg = load_run_config(args.config, args.overrides)
    out = Path(args.out) if args.out else Path("runs") / cfg.name
    if (out / "summary.json").exists() and not args.overwrite:
        raise CliError(f"output folder {out} already holds a finished run; pass --overwrite to "
                       f"replace it or -o to choose another folder")
    _probe_writable(out)
    setup_jax()
    from .runner import run_to_folder
    s = run_to_folder(cfg, out, dump_yaml(cfg), figure=not args.no_figure)
    integ = s["integration"]
    print(f"{cfg.name}: {s['verdict']}  (status {s['status']})")
    for k, v in s["errors"].items():
        print(f"  {k}: final {v['final']:.3e} rad, peak {v['peak']:.3e} rad")
    print(f"  decay rate of ||s_c||: {s['decay_rate_s_c']} 1/s;  peak torque: "
          + ", ".join(f"{k} {v:.3g} N m" for k, v in s["peak_torque"].items()))
    print(f"  RK4: dt {integ['dt']:g} s x {integ['substeps']} substeps, h*rho = {integ['h_rho']:.3g}"
          + ("" if integ["step_ok"] else f"  WARNING: {integ['warning']}"))
    print(f"  wrote {out}/ (resolved_config.yaml, trajectory.npz, summary.json, figure.png/pdf)")
    return EXIT_OK


def cmd_bounds(args) -> int:
    from .config import load_run_config
    cfg = load_run_config(args.config, args.overrides)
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


def cmd_sweep(args) -> int:
    from .sweep.spec import load_sweep_config
    distributed = _check_distributed_args(args)
    cfg = load_sweep_config(args.sweep, args.overrides)
    out = Path(args.out) if args.out else Path("runs") / cfg.name
    _probe_writable(out)
    if args.devices:
        os.environ["JAXSYNC_DEVICES"] = str(args.devices)
    default_cpu_devices()
    setup_jax()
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


def cmd_radius(args) -> int:
    from .sweep.spec import load_sweep_config
    cfg = load_sweep_config(args.sweep, args.overrides)
    out = Path(args.out) if args.out else Path("runs") / f"{cfg.name}_radius"
    _probe_writable(out)
    if args.devices:
        os.environ["JAXSYNC_DEVICES"] = str(args.devices)
    default_cpu_devices()
    setup_jax()
    from .sweep.radius import run_radius
    return run_radius(cfg, out, r_min=args.r_min, r_max=args.r_max, rtol=args.rtol,
                      max_iter=args.max_iter, chunk_size=args.chunk_size,
                      plot=not args.no_plot, argv=["radius"] + list(args.raw_argv))


def cmd_plot(args) -> int:
    from .plots import plot_run_dir
    run_dir = Path(args.run_dir)
    if not (run_dir / "results.nc").is_file():
        raise CliError(f"{run_dir} holds no results.nc (run or finish the sweep first)")
    opts = {}
    if args.color:
        opts["color"] = args.color
    for pth in plot_run_dir(run_dir, **opts):
        print(f"jaxsync plot: wrote {pth}")
    return EXIT_OK


def make_parser():
    ap = argparse.ArgumentParser(prog="jaxsync", description=__doc__.splitlines()[0])
    ap.add_argument("--debug", action="store_true", help="show tracebacks for bad input")
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="simulate one configuration and write trajectory, summary, figure")
    r.add_argument("config")
    r.add_argument("overrides", nargs="*", help="a.b=value overrides (validated like the file)")
    r.add_argument("-o", "--out", help="output folder (default runs/<name>)")
    r.add_argument("--overwrite", action="store_true", help="replace a finished run in the folder")
    r.add_argument("--no-figure", action="store_true")
    r.set_defaults(func=cmd_run)
    b = sub.add_parser("bounds", help="Theorem 3 constants and gain bounds for a configuration")
    b.add_argument("config")
    b.add_argument("overrides", nargs="*")
    b.add_argument("--variant", choices=THM3_VARIANTS, default=THM3_VARIANTS[0])
    b.add_argument("--eta0", type=float, default=0.02, help="fixed eta0 for the printed mu2* (default 0.02)")
    b.add_argument("--json", metavar="FILE", help="also write the report as JSON")
    b.set_defaults(func=cmd_bounds)
    s = sub.add_parser("sweep", help="run or resume a sweep of gain sets x initial conditions")
    s.add_argument("sweep")
    s.add_argument("overrides", nargs="*", help="a.b=value overrides of the sweep file")
    s.add_argument("-o", "--out", help="output folder (default runs/<name>); rerun to resume")
    s.add_argument("--overwrite", action="store_true", help="move a different sweep in the folder aside")
    s.add_argument("--allow-large", action="store_true", help="run a sweep above --max-points")
    s.add_argument("--max-points", type=int, default=2_000_000)
    s.add_argument("--chunk-size", type=int, default=None, help="runs per chunk (not result-affecting)")
    s.add_argument("--devices", type=int, default=None, help="CPU host devices (default: one per core)")
    s.add_argument("--distributed", action="store_true",
                   help="multi-host: jax.distributed.initialize() (cluster auto-detected unless "
                        "--coordinator/--num-processes/--process-id are given); every process "
                        "runs the same command on the same (shared) output folder")
    s.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="multi-host coordinator address (process 0's host); implies --distributed")
    s.add_argument("--num-processes", type=int, default=None, help="multi-host process count")
    s.add_argument("--process-id", type=int, default=None, help="this process's index")
    s.add_argument("--init-timeout", type=int, default=300, help=argparse.SUPPRESS)
    # how long process 0 waits for the chunk files of workers that say they are done (tests)
    s.add_argument("--shared-grace", type=float, default=None, help=argparse.SUPPRESS)
    s.add_argument("--no-plot", action="store_true")
    s.set_defaults(func=cmd_sweep)
    rd = sub.add_parser("radius", help="critical radius per direction by geometric bisection")
    rd.add_argument("sweep")
    rd.add_argument("overrides", nargs="*")
    rd.add_argument("-o", "--out", help="output folder (default runs/<name>_radius)")
    rd.add_argument("--r-min", type=float, default=None)
    rd.add_argument("--r-max", type=float, default=None)
    rd.add_argument("--rtol", type=float, default=None)
    rd.add_argument("--max-iter", type=int, default=None)
    rd.add_argument("--chunk-size", type=int, default=None)
    rd.add_argument("--devices", type=int, default=None)
    rd.add_argument("--no-plot", action="store_true")
    rd.set_defaults(func=cmd_radius)
    pl = sub.add_parser("plot", help="redraw the figures of a finished sweep from results.nc")
    pl.add_argument("run_dir")
    pl.add_argument("--color", choices=HEATMAP_COLORS)
    pl.add_argument("overrides", nargs="*", help=argparse.SUPPRESS)
    pl.set_defaults(func=cmd_plot)
    return ap


def main(argv=None) -> int:
    ap = make_parser()
    # Overrides may also follow options (`bounds cfg --variant x a.b=1`): argparse leaves such
    # trailing a.b=v tokens unrecognised; anything else unrecognised is still an error.
    raw_argv = list(sys.argv[2:] if argv is None else argv[1:])
    args, extra = ap.parse_known_args(argv)
    args.raw_argv = raw_argv
    bad = [e for e in extra if e.startswith("-") or "=" not in e or not hasattr(args, "overrides")]
    if bad:
        ap.error(f"unrecognized arguments: {' '.join(bad)}")
    if extra:
        args.overrides = list(args.overrides) + extra
    from .config import ConfigError
    try:
        return args.func(args)
    except (ConfigError, CliError) as exc:
        if args.debug:
            raise
        print(f"jaxsync: error: {exc}", file=sys.stderr)
        return getattr(exc, "code", EXIT_INPUT)
    except OSError as exc:
        if args.debug:
            raise
        print(f"jaxsync: I/O error: {exc}", file=sys.stderr)
        return EXIT_IO
    except KeyboardInterrupt:  # a second Ctrl-C during a sweep, or one outside it
        print("jaxsync: interrupted", file=sys.stderr)
        return EXIT_SIGINT


if __name__ == "__main__":
    sys.exit(main())
