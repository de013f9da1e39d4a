"""What a new user trips over: every `plot --color` choice, plotting a radius study's folder,
the files `run --no-figure` says it wrote, file modes under the umask, the top-level and radius
help texts, the radius table's legend, the line plot of a 1-D sweep, an ETA that leaves the
compile out, and censored cells of a radius map. Synthetic datasets where a simulation is not
the point; one tiny 1-D sweep (subprocess, under umask 022) and one short run."""
import io
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402

from jaxsync import plots  # noqa: E402
from jaxsync.cli import main  # noqa: E402
from jaxsync.codes import HEATMAP_COLORS  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_plots import MU1, MU2, make_ds  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
#: search limit of the synthetic radius study [error-space units]
R_MAX = 64.0
#: cells of the synthetic radius map (mu1 index, mu2 index) whose every direction converges at
#: R_MAX (censored above), and one cell with a direction failing already at r_min
ABOVE = {(5, 4), (4, 4)}
BELOW = {(0, 0)}


def radius_ds(n_dir=3):
    """A radius.nc as `jaxsync radius` writes it (docs/sweeps.md, critical radius): mu1 x mu2 x
    direction, censored cells at ABOVE (every direction = r_max) and BELOW (one direction 0)."""
    rng = np.random.default_rng(2)
    rc = rng.uniform(1.0, 30.0, size=(MU1.size, MU2.size, n_dir))
    code = np.zeros(rc.shape, np.int8)
    for i, j in ABOVE:
        rc[i, j, :] = R_MAX
        code[i, j, :] = 1
    rc[3, 3, 0], code[3, 3, 0] = R_MAX, 1            # one censored direction: min not censored
    for i, j in BELOW:
        rc[i, j, 1], code[i, j, 1] = 0.0, 2
    code[2, 2, 2] |= 16                              # a flagged (uncertain) element
    m1, m2 = np.meshgrid(MU1, MU2, indexing="ij")
    margin = 0.2 * (np.log(m1) + np.log(m2) - np.log(3000.0))
    g = ("mu1", "mu2")
    ds = xr.Dataset(
        {"critical_radius": (g + ("direction",), rc), "bisect_status": (g + ("direction",), code),
         "critical_radius_min": (g, rc.min(-1)), "thm3_margin": (g, margin),
         "outside_thm3": (g, (margin <= 0).astype(np.int8))},
        coords={"mu1": ("mu1", MU1, {"path": "gains.mu1", "spacing": "geomspace"}),
                "mu2": ("mu2", MU2, {"path": "gains.mu2", "spacing": "geomspace"}),
                "direction": ("direction", np.arange(n_dir, dtype=np.int32))})
    ds.attrs.update(r_max=R_MAX, r_min=1e-3, thm3_variant="printed", horizon=6.0,
                    bisect_status_names=json.dumps({"0": "ok", "1": "above_r_max",
                                                    "2": "below_r_min", "3": "max_iter",
                                                    "16": "uncertain (flag)"}))
    return ds


def results_dir(tmp_path, ds=None):
    run = tmp_path / "run"
    run.mkdir()
    ds = make_ds() if ds is None else ds
    ds.assign(status=ds["status"].astype(np.int16)).to_netcdf(run / "results.nc", engine="scipy")
    return run


# ------------------------------------------------------------------ plot --color

@pytest.mark.parametrize("color", ["converged_fraction", "median_decay_rate"])
def test_plot_color_choice_draws(tmp_path, capsys, color):
    """`jaxsync plot --color C RUN` draws the C heatmap (it was a TypeError for every C)."""
    run = results_dir(tmp_path)
    assert main(["plot", "--color", color, str(run)]) == 0
    out = capsys.readouterr().out
    png = run / "figures" / f"heatmap_{color}_mu1_mu2.png"
    assert png.is_file() and str(png) in out
    assert sorted(p.name for p in (run / "figures").iterdir()) == sorted([png.name,
                                                                       png.stem + ".pdf"])


def test_plot_color_not_in_results_is_one_line(tmp_path, capsys):
    """A choice the folder's file cannot give: exit 2, one line naming what works."""
    run = results_dir(tmp_path)
    assert main(["plot", "--color", "critical_radius", str(run)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "critical_radius" in err and "converged_fraction" in err and "radius.nc" in err


def test_plot_radius_dir(tmp_path, capsys):
    """`jaxsync plot --color critical_radius RADIUS_DIR` draws the radius map from radius.nc (it
    said "holds no results.nc"); the plain command does the same; a results-only statistic is
    refused in one line saying what works."""
    rd = tmp_path / "rad"
    rd.mkdir()
    radius_ds().to_netcdf(rd / "radius.nc", engine="scipy")
    assert main(["plot", "--color", "critical_radius", str(rd)]) == 0
    png = rd / "figures" / "heatmap_critical_radius_mu1_mu2.png"
    assert png.is_file() and str(png) in capsys.readouterr().out
    png.unlink()
    assert main(["plot", str(rd)]) == 0 and png.is_file()
    capsys.readouterr()
    assert main(["plot", "--color", "converged_fraction", str(rd)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "radius.nc" in err and "critical_radius" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["plot", str(empty)]) == 2
    assert "results.nc" in capsys.readouterr().err


def help_text(capsys, argv) -> str:
    """stdout of ``jaxsync ARGV --help`` run in-process (exit 0, returned or raised)."""
    try:
        rc = main(argv + ["--help"])
    except SystemExit as exc:
        rc = exc.code
    assert rc in (0, None)
    return capsys.readouterr().out


def test_plot_color_help_says_what_works(capsys):
    text = " ".join(help_text(capsys, ["plot"]).split())
    assert "radius.nc" in text and all(c in text for c in HEATMAP_COLORS)


# ------------------------------------------------------------------ censored radius cells

def test_censored_radius_cells_are_marked(tmp_path):
    """Cells whose min r_c is censored (every direction converges at r_max, or one fails at
    r_min) carry a marker and a legend entry; a cell with one censored direction does not."""
    res = plots.heatmap(radius_ds(), tmp_path / "c", "mu1", "mu2", color="critical_radius")
    d = res.data[0]
    got_above = {(ix, iy) for iy, ix in zip(*np.nonzero(d["censored_above"]))}
    got_below = {(ix, iy) for iy, ix in zip(*np.nonzero(d["censored_below"]))}
    assert got_above == ABOVE and got_below == BELOW
    markers = {ln.get_marker(): len(ln.get_xdata()) for ln in res.axes[0].get_lines()
               if ln.get_linestyle() in ("None", "none", "")}
    assert markers.get("^") == len(ABOVE) and markers.get("v") == len(BELOW)
    labels = " ".join(t.get_text().replace("\n", " ") for t in res.figure.legends[0].get_texts())
    assert "r_c ≥ r_max = 64" in labels and "r_c < r_min" in labels
    # a results map has no censoring
    res2 = plots.heatmap(make_ds(), tmp_path / "f", "mu1", "mu2")
    assert not res2.data[0]["censored_above"].any()


# ------------------------------------------------------------------ 1-D sweeps

def one_d_ds():
    """make_ds sliced to mu1 = 100: a 1-D sweep over mu2 whose margin changes sign."""
    ds = make_ds().isel(mu1=-1)
    return ds.drop_vars("mu1")


def test_one_d_sweep_line_plot(tmp_path):
    """A 1-D sweep gets a line plot (it got "need two grid dims" and no figure): converged
    fraction and median decay rate per point, the Theorem 3 threshold where the margin changes
    sign (log-interpolated on a geomspace axis)."""
    run = results_dir(tmp_path, one_d_ds())
    paths = plots.plot_run_dir(run)
    assert sorted(p.name for p in paths) == ["lines_mu2.pdf", "lines_mu2.png"]
    res = plots.line_plot(xr.open_dataset(run / "results.nc").load(), tmp_path / "l", "mu2")
    d = res.data[0]
    ds = one_d_ds()
    st = ds["status"].values
    want = [np.mean(st[j][np.isin(st[j], (0, 1, 2))] == 0) if np.isin(st[j], (0, 1, 2)).any()
            else np.nan for j in range(MU2.size)]
    np.testing.assert_allclose(d["converged_fraction"], want, equal_nan=True)
    assert set(d) >= {"x", "converged_fraction", "median_decay_rate", "threshold"}
    # margin 0.2 (log 100 + log mu2 - log 3000) = 0 at mu2 = 30
    (thr,) = d["threshold"]
    assert thr == pytest.approx(30.0, rel=1e-9)
    assert res.axes[0].get_xscale() == "log" and len(res.axes) == 2
    vlines = [ln for ln in res.axes[0].get_lines()
              if len(ln.get_xdata()) == 2 and np.ptp(ln.get_xdata()) == 0]
    assert vlines and vlines[0].get_xdata()[0] == pytest.approx(30.0)


def test_one_d_radius_line_plot(tmp_path):
    ds = radius_ds().isel(mu1=-1).drop_vars("mu1")
    res = plots.line_plot(ds, tmp_path / "r", "mu2", colors=["critical_radius"])
    d = res.data[0]
    np.testing.assert_allclose(d["critical_radius"], ds["critical_radius"].values.min(-1))
    assert list(np.flatnonzero(d["censored_above"])) == [4]


# ------------------------------------------------------------------ files and modes

def modes(folder):
    return {p.relative_to(folder).as_posix(): stat.S_IMODE(p.stat().st_mode)
            for p in Path(folder).rglob("*") if p.is_file()}


def test_atomic_write_honours_umask(tmp_path):
    """atomic_write creates files as open(2) would, 0666 & ~umask (it gave 0600 always)."""
    from jaxsync.runtime import atomic_write
    old = os.umask(0o022)
    try:
        atomic_write(tmp_path / "a", b"x")
        os.umask(0o027)
        atomic_write(tmp_path / "b", lambda fh: fh.write(b"y"))
        atomic_write(tmp_path / "a", b"again")       # replacing keeps the new file's mode
    finally:
        os.umask(old)
    assert modes(tmp_path) == {"a": 0o640, "b": 0o640}
    old = os.umask(0o022)
    try:
        atomic_write(tmp_path / "a", b"x")
    finally:
        os.umask(old)
    assert modes(tmp_path)["a"] == 0o644


def test_run_no_figure_says_only_what_it_wrote(tmp_path, capsys):
    """`run --no-figure` lists the files it wrote, no figure (it claimed figure.png/pdf); under
    umask 022 every file is 0644."""
    out = tmp_path / "o"
    old = os.umask(0o022)
    try:
        rc = main(["run", str(ROOT / "configs" / "pelican_pair.yaml"), "simulation.T=0.1",
                   "verdict.window=0.05", "--no-figure", "-o", str(out)])
    finally:
        os.umask(old)
    assert rc == 0
    line = [ln for ln in capsys.readouterr().out.splitlines() if "wrote" in ln]
    assert len(line) == 1 and "figure." not in line[0].split(str(out), 1)[1]
    files = modes(out)
    assert set(files) == {"resolved_config.yaml", "trajectory.npz", "summary.json"}
    for name in files:
        assert name in line[0]
    assert set(files.values()) == {0o644}


def test_one_d_sweep_end_to_end_modes(tmp_path):
    """A 1-D sweep (3 gain points x 2 ICs, T = 0.1 s) under umask 022 in a subprocess: every
    output 0644 (results.nc, config.json, provenance.json, resolved_config.yaml, chunk files were
    0600), a line plot written, 'compiling' said before the first chunk."""
    sw = tmp_path / "one.yaml"
    sw.write_text(f"name: one\nbase: {ROOT / 'configs' / 'pelican_pair.yaml'}\n"
                  "set: {simulation.T: 0.1, simulation.dt: 2.0e-3, robots.friction: null}\n"
                  "verdict: {window: 0.05}\n"
                  "axes:\n  gains.mu2: {geomspace: [100, 10000, 3]}\ncombine: grid\n"
                  "initial: {family: full, radii: [0.3], count: 2, seed: 0}\n"
                  "engine: {chunk_size: 2, substeps: 1}\n")
    out = tmp_path / "out"
    code = ("import os, sys; os.umask(0o022); from jaxsync.cli import main; "
            f"sys.exit(main(['sweep', {str(sw)!r}, '-o', {str(out)!r}]))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    files = modes(out)
    for name in ("results.nc", "config.json", "provenance.json", "resolved_config.yaml"):
        assert files.pop(name) == 0o644, name
    assert any("chunk" in n for n in files)
    assert {n: m for n, m in files.items() if m != 0o644} == {}
    assert "figures/lines_mu2.png" in files
    assert "compiling" in p.stderr
    assert p.stderr.index("compiling") < p.stderr.index("/6 runs (")


# ------------------------------------------------------------------ help texts

def test_top_level_help_is_a_description(capsys):
    text = help_text(capsys, [])
    assert "no maths" not in text and "Argument parsing" not in text
    assert "simulat" in text and "gain" in text


def test_radius_options_have_help_with_defaults(capsys):
    text = help_text(capsys, ["radius"])
    opts = text.split("options:", 1)[1]
    blocks = [b.strip() for b in opts.split("\n  -")[1:]]
    for b in blocks:
        name = b.split()[0].lstrip("-").rstrip(",")
        if name in ("h",):
            continue
        assert len(b.split()) > 2, f"--{name} has no help: {b!r}"
    from jaxsync.sweep import radius
    for opt, default, value in (("--r-min", "1e-3", radius.DEFAULT_R_MIN),
                                ("--r-max", "64", radius.DEFAULT_R_MAX),
                                ("--rtol", "0.03", radius.DEFAULT_RTOL),
                                ("--max-iter", "30", radius._radius_options(None, None, None,
                                                                            None, None)[3])):
        blk = " ".join(next(b for b in blocks if b.startswith(opt[1:] + " ")).split())
        assert f"(default {default})" in blk, blk
        assert float(default) == value      # the help states the code's default


def test_radius_table_flag_legend(monkeypatch):
    """The printed table ends with a legend of its columns ('flag' was unexplained); the same
    words are in docs/sweeps.md."""
    from jaxsync.sweep import radius

    class Fake:
        def table(self):
            return "  r_c min  >r_max  <r_min  flag"
    monkeypatch.setattr(radius, "critical_radius_sweep", lambda *a, **k: Fake())
    buf = io.StringIO()
    assert radius.run_radius(None, "unused", plot=False, stream=buf) == 0
    text = buf.getvalue()
    assert "flag" in text.split("\n", 1)[1] and "uncertain" in text and ">r_max" in text.split(
        "\n", 1)[1]
    docs = (ROOT / "docs" / "sweeps.md").read_text()
    assert "`flag`" in docs and "`>r_max`" in docs


# ------------------------------------------------------------------ ETA

def test_eta_leaves_the_compile_out(monkeypatch):
    """'compiling' until the first chunk is done; then the ETA comes from run time only,
    measured from the end of the first chunk (it divided by the time including the compile)."""
    from jaxsync.sweep import engine
    clock = [0.0]
    monkeypatch.setattr(engine.time, "perf_counter", lambda: clock[0])
    buf = io.StringIO()
    pr = engine.Progress(40, 0, buf, every_s=0.0)
    assert "compiling" in buf.getvalue()
    st = np.zeros(10, np.uint8)
    clock[0] = 100.0                  # 90 s compile + 10 s of runs
    pr.update(10, st)
    first = buf.getvalue().splitlines()[-1]
    assert "ETA" in first and "ETA    300 s" not in first
    clock[0] = 110.0                  # 10 more runs in 10 s: 1 run/s, 20 runs left
    pr.update(10, st)
    assert "ETA     20 s" in buf.getvalue().splitlines()[-1]


# ------------------------------------------------------------------ the run figure

def test_run_page_answers_did_it_synchronize(tmp_path):
    """The run figure shows every joint of every robot, e_ii and e_ij on log axes, observer
    errors (log), every torque with its limits, the verdict, and the gains and overrides in
    its title (it showed joint 1 only, linear, nothing else)."""
    p, n, T = 3, 2, 200
    t = np.linspace(0.0, 2.0, T)
    decay = np.exp(-2.0 * t)[:, None, None]
    q_d = np.stack([np.sin(t), np.cos(t)], axis=1)
    q = q_d[:, None, :] + 0.3 * decay * np.arange(1, p + 1)[None, :, None]
    tr = dict(t=t, q=q, q_d=q_d, q_dot=np.gradient(q, t, axis=0), q_hat=q - 1e-3 * decay,
              v_hat=np.gradient(q, t, axis=0), tau=np.ones((T, p, n)))
    tr["v_hat"][:] -= 1e-2 * decay                  # z = q_dot - v_hat = 1e-2 exp(-2 t)
    summary = {"verdict": "converged", "status": "CONVERGED",
               "errors": {"e_11": {"final": 1e-4, "peak": 0.3}}, "decay_rate_s_c": 2.0,
               "peak_torque": {"tau_1": 1.0}}
    title = plots.run_title("pair", {"K_p": [10.0, 10.0, 10.0], "mu1": 60.0,
                                     "topology": "ring"}, ["gains.mu1=60"])
    paths = plots.run_page(tr, tmp_path / "figure", title=title, summary=summary,
                           tau_limits=5.0)
    assert [f.name for f in paths] == ["figure.png", "figure.pdf"]
    assert all(f.stat().st_size > 1000 for f in paths)
    ax = paths.data[0]
    assert len(ax["positions"].get_lines()) == n + p * n          # q_d per joint + every q_i
    for k in ("tracking", "synchronization", "observer"):
        assert ax[k].get_yscale() == "log", k
    assert len(ax["tracking"].get_lines()) == p
    assert len(ax["synchronization"].get_lines()) == p * (p - 1) // 2
    assert len(ax["observer"].get_lines()) == 2 * p
    z1 = ax["observer"].get_lines()[1].get_ydata()
    np.testing.assert_allclose(z1, np.sqrt(n) * 1e-2 * np.exp(-2.0 * t), rtol=1e-12)
    lim = [ln for ln in ax["torques"].get_lines() if np.ptp(ln.get_ydata()) == 0
           and abs(ln.get_ydata()[0]) == 5.0]
    assert len(ax["torques"].get_lines()) == p * n + 2 * n and len(lim) == 2 * n
    text = " ".join(t_.get_text() for t_ in ax["summary"].texts)
    assert "converged" in text and "decay rate" in text
    assert paths.figure.get_suptitle().startswith("pair: K_p = 10, μ1 = 60, topology ring")
    assert "overrides: gains.mu1=60" in paths.figure.get_suptitle()
