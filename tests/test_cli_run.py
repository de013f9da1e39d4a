"""End-to-end `jaxsync run`: shipped configs produce every listed file; bad input exits 2 with
one line naming the key and no traceback; finished runs are never silently overwritten."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxsync.cli import main

ROOT = Path(__file__).resolve().parents[1]
FILES = ("resolved_config.yaml", "trajectory.npz", "summary.json", "figure.png", "figure.pdf")


@pytest.mark.parametrize("config", ["pelican_pair.yaml", "cft_standin_pair.yaml"])
def test_run_shipped_configs(tmp_path, config, capsys):
    out = tmp_path / "out"
    # A 2 s horizon keeps CI short; the full 10 s runs are in the closing notes.
    rc = main(["run", str(ROOT / "configs" / config), "simulation.T=2.0", "-o", str(out)])
    assert rc == 0
    for f in FILES:
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] in ("CONVERGED", "BOUNDED", "STILL_CONVERGING")   # finite, not diverged
    assert {"e_11", "e_22", "e_12"} <= set(s["errors"])
    assert s["integration"]["step_ok"]
    tr = np.load(out / "trajectory.npz")
    p, n = tr["q"].shape[1:]
    for k in ("t", "q", "q_dot", "q_hat", "v_hat", "q_d", "tau"):
        assert k in tr.files
    assert tr["q_d"].shape == (tr["t"].shape[0], n)
    assert tr["t"][-1] == pytest.approx(2.0)
    # A second run into the same folder is refused (exit 2), the first is kept.
    before = (out / "summary.json").read_bytes()
    assert main(["run", str(ROOT / "configs" / config), "-o", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert (out / "summary.json").read_bytes() == before


def test_fixed_step_violation_is_reported(tmp_path):
    """A user-fixed dt outside RK4's accuracy regime is said in the summary and confirmed at
    finer steps (rule v2), never silently accepted."""
    out = tmp_path / "o"
    rc = main(["run", str(ROOT / "configs" / "pelican_pair.yaml"), "simulation.T=1.0",
               "simulation.dt=0.01", "simulation.substeps=1", "-o", str(out), "--no-figure"])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert not s["integration"]["step_ok"]
    assert "exceeds" in s["integration"]["warning"]
    assert "confirmation" in s
    assert s["status"] != "CONVERGED" or s["confirmation"]["status_at"]


BAD = [
    ("unknown key", "gains:\n  mu_2: 1.0\n", r"unknown key gains\.mu_2 \(did you mean mu2\?\)"),
    ("wrong type", "gains:\n  K_p: fast\n", r"gains\.K_p"),
    ("bool as number", "gains:\n  mu1: no\n", r"gains\.mu1"),
    ("negative gain", "gains:\n  K_d: -1.0\n", r"gains\.K_d.*> 0"),
    ("negative coupling", "gains:\n  coupling: -1.0\n", r"gains\.coupling"),
    ("nan", "gains:\n  mu2: .nan\n", r"gains\.mu2"),
    ("duplicate", "gains:\n  mu1: 10.0\n  mu1: 20.0\n", r"duplicate.*mu1"),
    ("shape", "initial:\n  e0: [1.0, 2.0, 3.0]\n", r"initial\.e0"),
    ("p < 2", "robots:\n  count: 1\n", r"robots\.count"),
    ("dt > T", "simulation:\n  T: 1.0\n  dt: 2.0\n", r"simulation\.dt"),
    ("python tag", "gains: !!python/object/apply:os.system ['true']\n", r"tag|python"),
    ("syntax", "gains: [1, 2\n", r"bad\.yaml:\d+:\d+: syntax error"),
]


@pytest.mark.parametrize("name,text,pattern", BAD, ids=[b[0] for b in BAD])
def test_bad_configs_exit_2(tmp_path, capsys, name, text, pattern):
    import re
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("name: bad\n" + text)
    rc = main(["run", str(cfg), "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxsync: error:"), err
    assert re.search(pattern, lines[0]), lines[0]
    assert not (tmp_path / "o" / "summary.json").exists()


def test_bad_override_and_missing_file(tmp_path, capsys):
    assert main(["run", str(ROOT / "configs" / "pelican_pair.yaml"), "gains.mu2=-1"]) == 2
    assert "gains.mu2" in capsys.readouterr().err
    assert main(["run", str(tmp_path / "missing.yaml")]) == 2
    assert "missing.yaml" in capsys.readouterr().err


def test_unwritable_output_exits_3(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc = main(["run", str(ROOT / "configs" / "pelican_pair.yaml"), "-o", str(blocker / "sub")])
    assert rc == 3
    assert "cannot write" in capsys.readouterr().err


def test_module_entry_point_no_traceback(tmp_path):
    """`python -m jaxsync` on a bad file: exit 2, one line on stderr, no traceback."""
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("name: x\nobserver:\n  mu3: 1\n")
    r = subprocess.run([sys.executable, "-m", "jaxsync", "run", str(cfg)], capture_output=True,
                       text=True, cwd=tmp_path)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0


def test_gain_beyond_float64_range_refused(tmp_path, capsys):
    """mu2 = 1e308 overflowed the closed loop (h*rho became "inf", the printing crashed, or the
    friction rate hid it and step_ok said true): the schema bounds every gain."""
    for ov in ("gains.mu2=1.0e+308", "gains.mu1=1.0e+150", "gains.K_p=1.0e+200",
               "gains.coupling=1.0e+101"):
        rc = main(["run", str(ROOT / "configs" / "pelican_pair.yaml"), ov, "-o",
                   str(tmp_path / "o")])
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1, err
        assert ov.split("=")[0] in err and "must be <= 1e+100" in err
    assert not (tmp_path / "o").exists()


def test_huge_representable_gain_is_contained(tmp_path, capsys):
    """mu2 = 1e50 is representable but no RK4 step resolves it: the run finishes (it used to
    ask for 2e22 substeps and die with an OverflowError), is labelled UNDECIDED, says the step
    is not ok, and every number it prints is a number."""
    out = tmp_path / "o"
    rc = main(["run", str(ROOT / "configs" / "pelican_pair.yaml"), "gains.mu2=1.0e+50",
               "simulation.T=0.02", "verdict.window=0.01", "-o", str(out), "--no-figure"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    s = json.loads((out / "summary.json").read_text())
    integ = s["integration"]
    assert s["status"] == "UNDECIDED"
    assert integ["step_ok"] is False and integ["substeps"] == 1024
    assert integ["substeps_needed"] > 10**20
    assert integ["h_rho"] == pytest.approx(integ["h"] * integ["rho_estimate"])
    assert "no finer-step confirmation" in integ["warning"]
    assert s["confirmation"]["substeps"] == []
    assert f"h*rho = {integ['h_rho']:.3g}" in cap.out


def test_summary_number_formatting_handles_non_finite():
    from jaxsync.cli import _num
    assert _num("inf", ".3g") == "inf" and _num(None, ".3g") == "n/a"
    assert _num(float("nan"), ".3g") == "nan" and _num(1234.5, ".3g") == "1.23e+03"


def test_long_values_shortened_in_errors(tmp_path, capsys):
    """A 200 000-character family, a 100 000-digit number: one short line (it was 100-200 kB)."""
    for text in ("robots:\n  family: " + "a" * 200_000 + "\n", "gains:\n  mu2: " + "9" * 100_000):
        cfg = tmp_path / "long.yaml"
        cfg.write_text(text)
        rc = main(["run", str(cfg), "-o", str(tmp_path / "o")])
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and len(err) < 1000, len(err)
        assert "characters]" in err


def test_stiffness_estimate_is_inf_when_a_rate_is_not_finite():
    """At mu2 = 1e308 (beyond the schema's bound, reachable from Python) the closed-loop
    Jacobian overflows; the estimate must say the time scale is unknown (inf) instead of
    returning the finite friction rate, which made jaxsync run claim step_ok (h rho = 0.46)."""
    import dataclasses
    import math
    from pathlib import Path

    import jax.numpy as jnp

    from jaxsync.build import build, stiffness_estimate
    from jaxsync.config import load_run_config
    b = build(load_run_config(Path(__file__).resolve().parents[1] / "configs" / "pelican_pair.yaml"))
    assert math.isfinite(stiffness_estimate(b.problem, b.gains, b.y0, 1.0, "observer", samples=2))
    huge = dataclasses.replace(b.gains, mu2=jnp.asarray(1e308))
    assert stiffness_estimate(b.problem, huge, b.y0, 1.0, "observer", samples=2) == math.inf


def test_build_without_the_rate_estimate_differs_only_in_rho_and_substeps(monkeypatch):
    """build(estimate_rate=False), for a caller that chooses ``substeps: auto`` itself (the
    sweep engine): the stiffness estimate is not run, rho is NaN, substeps is the friction time
    scale's count alone; every pytree is the one build() gives, bit for bit. Fixed substeps
    and the sampled-data loop never run the estimate's substep choice, so they are unchanged."""
    import math
    from pathlib import Path

    import jax
    import numpy as np

    import jaxsync.build as B
    from jaxsync.config import load_run_config
    from jaxsync.integrate import choose_substeps
    pair = Path(__file__).resolve().parents[1] / "configs" / "pelican_pair.yaml"
    cfg = load_run_config(pair, ["simulation.T=1.0"])
    assert cfg.simulation.substeps == "auto" and cfg.controller.sample_time is None
    full = B.build(cfg)

    def refuse(*a, **k):
        raise AssertionError("stiffness_estimate ran")
    monkeypatch.setattr(B, "stiffness_estimate", refuse)
    lean = B.build(cfg, estimate_rate=False)
    assert math.isnan(lean.rho) and full.rho_fric > 0 and lean.rho_fric == full.rho_fric
    assert lean.substeps == choose_substeps(cfg.simulation.dt, full.rho_fric) <= full.substeps
    assert lean.substeps_auto
    for name in ("problem", "gains", "y0", "pattern"):
        a, b = (jax.tree_util.tree_leaves(getattr(x, name)) for x in (full, lean))
        assert len(a) == len(b) and all(np.asarray(u).tobytes() == np.asarray(v).tobytes()
                                        for u, v in zip(a, b)), name
    with pytest.raises(AssertionError, match="stiffness_estimate ran"):
        B.build(load_run_config(pair, ["simulation.substeps=2"]), estimate_rate=False)
    sampled = B.build(load_run_config(pair, ["controller.sample_time=1.0e-3"]), estimate_rate=False)
    assert math.isfinite(sampled.rho)


def test_sweep_with_auto_substeps_skips_the_base_rate_estimate(monkeypatch, tmp_path):
    """The sweep engine chooses ``substeps: auto`` from its gain points, so it builds the base
    without the stiffness estimate (a fixed count, or the sampled-data loop, keeps it)."""
    from pathlib import Path

    import jaxsync.build as B
    from jaxsync.sweep import engine as E
    from jaxsync.sweep import spec as S
    seen = []

    class Stop(Exception):
        pass

    def fake_build(cfg, run_index=0, *, estimate_rate=True):
        seen.append(estimate_rate)
        raise Stop
    monkeypatch.setattr(B, "build", fake_build)
    sweep = Path(__file__).resolve().parents[1] / "tests" / "data" / "sweep_tiny.yaml"
    for ov, want in ((["engine.substeps=auto"], False), ([], True),
                     (["engine.substeps=auto", "set.controller.sample_time=1.0e-3"], True)):
        with pytest.raises(Stop):
            E.run_sweep(S.load_sweep_config(sweep, ov), tmp_path / f"s{len(seen)}", plot=False)
        assert seen[-1] is want, ov
