"""`jaxsync bounds` end to end (in-process CLI): the report reproduces docs/bounds.md's worked
example, agrees with an independent computation from jaxsync.bounds (closed-form Pelican constants),
writes strict JSON with the same numbers, handles every variant, reports infeasibility as a value,
exits 2 on bad input; and a sufficiency smoke test: bound-satisfying gains converge in simulation.
"""
import json
import math
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402

from jaxsync import bounds as B  # noqa: E402
from jaxsync.bounds_cli import compute_bounds  # noqa: E402
from jaxsync.build import build  # noqa: E402
from jaxsync.cli import main  # noqa: E402
from jaxsync.config import load_run_config  # noqa: E402
from jaxsync.codes import Status  # noqa: E402
from jaxsync.robots.pelican import Pelican  # noqa: E402
from jaxsync.runner import run_built  # noqa: E402
from jaxsync.trajectory import PelicanBenchmark, velocity_bound  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CFG = str(ROOT / "configs" / "pelican_pair.yaml")
A22 = "trajectory.a=[2.0,2.0]"     # the worked example uses the conservative a2 = 2.0

#: Table figures of docs/bounds.md#worked-example-two-pelicans, quoted to 4 / 3 / 2 significant
#: figures (half a unit of the last digit relative to a leading 1: the loosest case).
RTOL_4SF, RTOL_3SF, RTOL_2SF = 5e-4, 5e-3, 5e-2
#: Sampled+refined constants vs the closed form (test_bounds: ~1e-9), propagated through
#: smooth formulas.
RTOL_SAME = 1e-7
#: Location of the global optimum: the requirement is flat there (quadratic minimum), so a
#: 1e-9 change of the constants moves the argmin by ~sqrt(1e-9) relative.
RTOL_ARGMIN = 1e-3


def close(a, b, rtol):
    return abs(a - b) <= rtol * abs(b)


def _strict_json(path):
    def bad(c):
        raise ValueError(f"non-standard JSON constant {c}")
    return json.loads(Path(path).read_text(), parse_constant=bad)


def run_bounds(capsys, *args, json_path=None):
    """main(["bounds", CFG, *args]); overrides must come before options (argparse)."""
    argv = ["bounds", CFG, *args] + (["--json", str(json_path)] if json_path else [])
    rc = main(argv)
    out, err = capsys.readouterr()
    rep = _strict_json(json_path) if (json_path and rc == 0) else None
    return rc, out, err, rep


def _header_ok(out, variant):
    assert f"variant: {variant}" in out
    assert "not certificates" in out
    assert "SUFFICIENT conditions only" in out
    assert "CONTROLLER's model" in out


def test_shipped_config_matches_independent_computation(tmp_path, capsys):
    j = tmp_path / "out.json"
    rc, out, err, rep = run_bounds(capsys, json_path=j)
    assert rc == 0, err
    _header_ok(out, "printed")
    assert "same model as robot 0 (computed once)" in out
    assert [f.name for f in tmp_path.iterdir()] == ["out.json"]      # atomic: no temp left
    # Independent: the trajectory as docs/conventions.md#desired-trajectories defines it,
    # closed-form Pelican constants.
    V = velocity_bound(PelicanBenchmark.default(a=(2.0, 1.8)), 10.0)
    assert close(V, 2.2208, RTOL_4SF) and close(rep["V_M"], V, 1e-12)
    cf = B.closed_form_pelican_constants(Pelican.default(), V)
    for c in rep["constants"]:
        for k in ("M_m", "M_M", "C_M", "M_pM"):
            assert close(c[k], getattr(cf, k), RTOL_SAME), k
    ref = B.bounds_report([cf, cf], dict(K_p=10.0, K_d=1.0, mu1=50.25, mu2=6700.0), K=1.0,
                          variant="printed", eta0=0.02)
    for k in ("mu1_inf_max", "mu1_star_max", "mu2_star_max", "pd_term_max", "mu2_required"):
        assert close(rep[k], ref[k], RTOL_SAME), k
    assert close(rep["eta0_opt"]["eta0"], ref["eta0_opt"]["eta0"], RTOL_SAME)
    assert close(rep["eta0_opt"]["mu2"], ref["eta0_opt"]["mu2"], RTOL_SAME)
    g, gr = rep["global_optimum"], ref["global_optimum"]
    assert close(g["mu2"], gr["mu2"], RTOL_SAME)
    assert close(g["mu1"], gr["mu1"], RTOL_ARGMIN) and close(g["eta0"], gr["eta0"], RTOL_ARGMIN)
    for label in ("best_eta0", "fixed_eta0"):
        t, tr = rep["theorem3"][label], ref["theorem3"][label]
        assert t["satisfied"] == tr["satisfied"] and t["binding"] == tr["binding"]
        assert abs(t["margin"] - tr["margin"]) <= 1e-6
    # The shipped gains satisfy (24)-(25) with the best eta0, not with eta0 = 0.02.
    assert rep["theorem3"]["best_eta0"]["satisfied"] and rep["theorem3"]["best_eta0"]["margin"] > 0
    assert not rep["theorem3"]["fixed_eta0"]["satisfied"]
    # The text shows the same numbers as the JSON.
    for x in (rep["mu1_star_max"], rep["mu2_star_max"], rep["eta0_opt"]["mu2"]):
        assert f"{x:.4g}" in out
    assert f"{rep['theorem3']['best_eta0']['margin']:+.4f}" in out
    assert f"wrote {j}" in out and rep["errors"] == []


def test_theory_s10_reproduced(tmp_path, capsys):
    """a = (2, 2), mu1 = 2 mu1* = 28.19: mu1* = 14.09, mu2* = 18 873, PD -15 272, eta0* = 0.0733
    -> 7 972, global optimum (49.3, 0.182, 6 545)."""
    rc, out, err, rep = run_bounds(capsys, A22, "gains.mu1=28.19", json_path=tmp_path / "r.json")
    assert rc == 0, err
    assert close(rep["V_M"], 2.3343, RTOL_4SF)
    assert close(rep["constants"][0]["M_pM"], 0.068644, RTOL_4SF)
    assert close(rep["mu1_star_max"], 14.09, RTOL_4SF) and "14.09" in out
    assert close(rep["mu2_star_max"], 18873, RTOL_4SF)
    assert close(rep["pd_term_max"], -15272, RTOL_4SF)
    assert rep["mu2_binding"] == "mu2*" and close(rep["mu2_required"], 18873, RTOL_4SF)
    assert close(rep["eta0_opt"]["eta0"], 0.0733, RTOL_3SF)
    assert close(rep["eta0_opt"]["mu2"], 7972, RTOL_4SF)
    g = rep["global_optimum"]
    assert close(g["mu1"], 49.3, RTOL_3SF) and close(g["eta0"], 0.182, RTOL_3SF)
    assert close(g["mu2"], 6545, RTOL_4SF)
    # mu2 = 6700 < 7972: violated even with the best eta0 at this mu1.
    assert not rep["theorem3"]["best_eta0"]["satisfied"]
    assert rep["summary"]["theorem3"]["best_eta0"]["binding"] == "mu2 > mu2*"


def test_config_gains_satisfy_theorem3_with_best_eta0(capsys, tmp_path):
    """Worked example (docs/bounds.md): (mu1, mu2) = (50.25, 6700) satisfy (43)/(44) with
    eta0 = 0.187."""
    rc, out, err, rep = run_bounds(capsys, A22, json_path=tmp_path / "g.json")
    assert rc == 0, err
    best = rep["theorem3"]["best_eta0"]
    assert best["satisfied"] and best["margin"] > 0
    assert close(rep["eta0_opt"]["eta0"], 0.187, RTOL_3SF)
    assert rep["eta0_opt"]["mu2"] < 6700
    assert not rep["theorem3"]["fixed_eta0"]["satisfied"]
    assert rep["theorem3"]["fixed_eta0"]["margin"] < 0
    assert "SATISFIED" in out and "NOT satisfied" in out


@pytest.mark.parametrize("variant, mu1_inf, mu1_star, glob", [
    # Worked-example table (docs/bounds.md): the corrected variant keeps the printed M_v entries.
    ("corrected", (11.4, RTOL_3SF), (14.09, RTOL_4SF), None),
    # sign-safe, K_d = 1, K = 1 (the config's all_to_all x 1).
    ("sign_safe", (212, RTOL_3SF), (215, RTOL_3SF), ((836, RTOL_3SF), (3.08, RTOL_3SF),
                                                     (1.36e6, RTOL_3SF))),
])
def test_variants(capsys, tmp_path, variant, mu1_inf, mu1_star, glob):
    rc, out, err, rep = run_bounds(capsys, A22, "gains.mu1=28.19", "--variant", variant,
                                   json_path=tmp_path / "v.json")
    assert rc == 0, err
    _header_ok(out, variant)
    assert rep["variant"] == variant
    assert close(rep["mu1_inf_max"], *mu1_inf) and close(rep["mu1_star_max"], *mu1_star)
    if variant == "corrected":
        assert close(rep["pd_term_max"], -224, RTOL_3SF)        # worked example: -224 corrected
        assert close(rep["mu2_star_max"], 18873, RTOL_4SF)
    else:
        g = rep["global_optimum"]
        for k, (v, tol) in zip(("mu1", "eta0", "mu2"), glob):
            assert close(g[k], v, tol), k
        # mu1 = 28.19 < mu1_inf = 212: every mu2 requirement is infeasible, shown as a value.
        s = rep["summary"]
        assert s["mu2_star_at_mu1"] == "infeasible" and s["eta0_opt"] == "infeasible"
        assert rep["mu2_star_max"] is None
        assert s["theorem3"]["best_eta0"]["binding"] == "mu1 > mu1*"
        assert "infeasible" in out


def test_infeasible_and_odd_eta0_are_values(capsys, tmp_path):
    rc, out, err, rep = run_bounds(capsys, "gains.mu1=5", json_path=tmp_path / "i.json")
    assert rc == 0, err
    assert rep["summary"]["eta0_opt"] == "infeasible"
    assert rep["summary"]["mu2_required_at_mu1"] == "infeasible"
    assert rep["theorem3"]["fixed_eta0"]["binding"] == "mu1 > mu1*"
    assert rep["errors"] == [] and "infeasible" in out
    # eta0 <= 0 from the command line is bad input (exit 2, one line); the library reports it
    # as the violated condition (23)
    rc, out, err, rep = run_bounds(capsys, "--eta0", "-0.1", json_path=tmp_path / "e.json")
    assert rc == 2 and "--eta0" in err and err.count("\n") == 1, err
    rep = compute_bounds(load_run_config(CFG), eta0=-0.1)
    assert rep["theorem3"]["fixed_eta0"]["binding"] == "eta0 > 0"
    assert rep["theorem3"]["best_eta0"]["satisfied"]        # does not depend on eta0


def test_bad_input_exits_2(capsys):
    for args, pattern in ((["gains.mu1=-1"], "gains.mu1"), (["gains.mu_1=3"], "mu_1"),
                          (["--eta0", "nan"], "--eta0")):
        rc, out, err, _ = run_bounds(capsys, *args)
        assert rc == 2, args
        assert pattern in err and "Traceback" not in err
        assert len(err.strip().splitlines()) == 1


def test_unwritable_json_exits_3(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc, out, err, _ = run_bounds(capsys, json_path=blocker / "r.json")
    assert rc == 3 and "I/O error" in err and str(blocker / "r.json") in err
    assert "mu1*" not in out              # refused before computing (pre-flight of --json)


def test_sufficiency_smoke_margin_positive_converges():
    """Gains with a positive Theorem 3 margin and small initial errors converge.
    (Sufficient only: the converse is not tested, low gains converge too, as in
    docs/bounds.md, "Worked example: two Pelicans".)"""
    cfg = load_run_config(CFG, ["simulation.T=8.0", "initial.e0=0.05", "initial.z0=0.1"])
    rep = compute_bounds(cfg, variant="printed")
    best = rep["theorem3"]["best_eta0"]
    assert best["satisfied"] and best["margin"] > 0
    b = build(cfg)
    m, _tr, _conf = run_built(b)
    assert int(m.status) == Status.CONVERGED
    assert all(math.isfinite(float(e)) and float(e) < 1e-3 for e in m.final_e)


def test_unwritable_json_refused_before_computing(tmp_path, capsys, monkeypatch):
    """`bounds C --json /proc/x.json`: exit 3 at once, naming the path given (it computed for
    seconds first and then named its temp file)."""
    import jaxsync.bounds_cli as BC

    def boom(*a, **k):
        raise AssertionError("bounds computed before the --json path was checked")
    monkeypatch.setattr(BC, "bounds_for_config", boom)
    cfg = Path(__file__).resolve().parents[1] / "configs" / "pelican_pair.yaml"
    for target in ("/proc/x.json", str(tmp_path)):
        rc = main(["bounds", str(cfg), "--json", target])
        err = capsys.readouterr().err
        assert rc == 3, err
        assert err.count("\n") == 1 and f"--json {target}" in err and ".tmp" not in err


def test_json_writer_names_the_users_path(tmp_path):
    import jaxsync.bounds_cli as BC
    with pytest.raises(OSError) as ei:
        BC.write_json_report(Path("/proc/x.json"), "{}")
    assert "cannot write /proc/x.json" in str(ei.value) and ".tmp" not in str(ei.value)
