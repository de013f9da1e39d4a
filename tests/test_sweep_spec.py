"""Sweep files, index space, IC sampling, size guard (A8, A9; A16: fingerprint; C12: resolved
YAML round trip; E3: fold_in ICs independent of chunking)."""
from __future__ import annotations

import itertools
import math
import re
import textwrap
import time
import tracemalloc
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from jaxsync.codes import RESULT_FIELDS  # noqa: E402
from jaxsync.config import ConfigError, apply_overrides, load_run_config  # noqa: E402
from jaxsync.sweep import spec as S  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "configs" / "pelican_pair.yaml"

GOOD = f"""\
name: t
base: {BASE}
set:
  simulation.T: 2.0
  robots.friction: null
axes:
  gains.mu1: {{geomspace: [10, 1000, 3]}}
  gains.mu2: {{linspace: [100, 400, 4]}}
initial:
  radii: [0.1, 0.5]
  count: 3
"""


def _write(tmp_path, text, name="sweep.yaml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text), encoding="utf-8")
    return p


def _load(tmp_path, text, overrides=()):
    return S.load_sweep_config(_write(tmp_path, text), overrides)


def _fails(tmp_path, text, pattern, overrides=()):
    with pytest.raises(ConfigError) as ei:
        _load(tmp_path, text, overrides)
    msg = str(ei.value)
    assert "\n" not in msg
    assert re.search(pattern, msg), msg
    return msg


def _sweep(axes: str, extra: str = "") -> str:
    return f"base: {BASE}\nset:\n  simulation.T: 2.0\naxes:\n{axes}{extra}"


# --- bad sweep files ------------------------------------------------------------------------

@pytest.mark.parametrize("text, pattern", [
    # unknown keys / paths, with did-you-mean
    (f"base: {BASE}\naxis:\n  gains.mu1: {{list: [1]}}\n",
     r"sweep\.yaml:2: unknown key axis \(did you mean axes\?\)"),
    (_sweep("  gains.mu3: {list: [1, 2]}\n"),
     r"sweep\.yaml:5: axes\.gains\.mu3: unknown sweep axis 'gains\.mu3' \(did you mean gains\.mu"),
    (_sweep("  mu1: {list: [1, 2]}\n"), r"axes\.mu1: unknown sweep axis 'mu1' \(did you mean "
     r"gains\.mu1\?\)"),
    (_sweep("  gains.friction_compensation: {list: [0.5, 1]}\n"),
     r"axes\.gains\.friction_compensation: values must be 0 \(without \(47\)\) or 1"),
    (_sweep("  gains.friction_comp: {list: [1]}\n"), r"axes\.gains\.friction_comp:"
     r" unknown sweep axis .*did you mean gains\.friction_compensation"),
    (_sweep("  gains.mu1: {list: [1]}\n", "initial:\n  cout: 3\n"),
     r":7: unknown key initial\.cout \(did you mean count\?\)"),
    (_sweep("  gains.mu1: {geomspce: [1, 10, 3]}\n"),
     r"axes\.gains\.mu1\.geomspce: unknown axis spacing 'geomspce' \(did you mean geomspace\?\)"),
    (_sweep("  gains.mu1: {geomspace: [1, 10, 3], list: [1]}\n"),
     r"axes\.gains\.mu1: expected exactly one of geomspace, linspace, list"),
    # A8: empty axes
    (_sweep("  gains.mu2: {list: []}\n"), r"axes\.gains\.mu2\.list: axis gains\.mu2 has 0 points"),
    (_sweep("  gains.mu2: []\n"), r"axes\.gains\.mu2: axis gains\.mu2 has 0 points"),
    (_sweep("  gains.mu2: {linspace: [1, 10, 0]}\n"), r"axis gains\.mu2 has 0 points \(num = 0\)"),
    (_sweep("  gains.mu2: {geomspace: [0, 10, 4]}\n"), r"axis gains\.mu2 has 0 points \(a "
     r"geomspace needs start > 0"),
    (_sweep("  gains.mu2: {geomspace: [-1, 10, 4]}\n"), r"axis gains\.mu2 has 0 points"),
    (_sweep("  gains.mu2: {geomspace: [100, 10, 4]}\n"), r"axis gains\.mu2 has 0 points \(start "
     r"100\.0 > stop 10\.0"),
    (_sweep("  gains.mu2: {linspace: [100, 10, 4]}\n"), r"axis gains\.mu2 has 0 points"),
    (_sweep("  gains.mu2: {linspace: [1, 10, 2.5]}\n"), r"axes\.gains\.mu2\.linspace\[2\]: "
     r"expected an integer number of points, got 2\.5"),
    (_sweep("  gains.mu2: {linspace: [1, 10]}\n"), r"axes\.gains\.mu2\.linspace: expected "
     r"\[start, stop, num\]"),
    (_sweep("  gains.mu2: {geomspace: [1, 10, 1000000000]}\n"), r"axis gains\.mu2 has "
     r"1000000000 points; at most 1000000 per axis"),
    (_sweep("  gains.mu2: {list: [1, 2, 1]}\n"), r"axis gains\.mu2: value 1\.0 appears more "
     r"than once"),
    (_sweep("  gains.mu2: {linspace: [5, 5, 3]}\n"), r"start = stop = 5\.0 with num = 3"),
    # zip length mismatch
    (_sweep("  gains.mu1: {list: [1, 2]}\n  gains.mu2: {list: [1, 2, 3]}\n", "combine: zip\n"),
     r"sweep\.yaml:7: combine: zip needs axes of the same length, got gains\.mu1 has 2, "
     r"gains\.mu2 has 3"),
    (_sweep("  gains.mu1: {list: [1, 2]}\n", "combine: cartesian\n"),
     r"combine: 'cartesian' is not one of grid, zip"),
    # base problems
    ("base: nowhere.yaml\naxes:\n  gains.mu1: {list: [1]}\n",
     r"sweep\.yaml:1: base: cannot load run config 'nowhere\.yaml' \(.*nowhere\.yaml: no such file"),
    ("axes:\n  gains.mu1: {list: [1]}\n", r"base: required"),
    ("base: 3\n", r"sweep\.yaml:1: base: expected a run config path or an inline mapping, got 3"),
    ("base:\n  gains:\n    mu1: -1.0\n", r"sweep\.yaml:3: base\.gains\.mu1: must be > 0"),
    ("base:\n  gains:\n    mu_1: 1.0\n", r"sweep\.yaml:3: unknown key base\.gains\.mu_1 \(did you "
     r"mean mu1\?\)"),
    # set: problems keep the sweep file line
    (f"base: {BASE}\nset:\n  simulation.dtt: 1.0\n", r"sweep\.yaml:3: set: unknown key "
     r"simulation\.dtt \(did you mean dt\?\)"),
    (f"base: {BASE}\nset:\n  simulaton.T: 1.0\n", r"sweep\.yaml:3: set: unknown key simulaton "
     r"\(did you mean simulation\?\)"),
    (f"base: {BASE}\nset:\n  simulation.T: -1.0\n", r"sweep\.yaml:3: simulation\.T: must be > 0"),
    (f"base: {BASE}\nset:\n  simulation.T: 10.0005\n", r"simulation\.T: T / dt = .* not a whole "
     r"number"),
    (f"base: {BASE}\nset: [1, 2]\n", r"sweep\.yaml:2: set: expected a mapping of dotted key"),
    (f"base: {BASE}\nverdict: {{window: 20.0}}\n", r"sweep\.yaml:2: verdict\.window: 20\.0 s is "
     r"longer than the horizon"),
    (f"base: {BASE}\nverdict: {{windw: 2.0}}\n", r"unknown key verdict\.windw \(did you mean "
     r"window\?\)"),
    # wrong types
    (_sweep("  gains.mu1: {list: [1, fast]}\n"), r"axes\.gains\.mu1\.list\[1\]: expected a "
     r"number, got 'fast'"),
    (_sweep("  gains.mu1: {list: [1, yes]}\n"), r"axes\.gains\.mu1\.list\[1\]: expected a number, "
     r"got a boolean"),
    (_sweep("  gains.mu1: 5\n"), r"axes\.gains\.mu1: expected a one-key mapping"),
    (_sweep("  gains.mu1: [1, 2]\n"), r"axes\.gains\.mu1: expected a one-key mapping .*write "
     r"\{list: \[\.\.\.\]\}"),
    (f"base: {BASE}\naxes: [gains.mu1]\n", r"sweep\.yaml:2: axes: expected a mapping"),
    (f"base: {BASE}\ninitial:\n  count: many\n", r":3: initial\.count: expected an integer"),
    (f"base: {BASE}\ninitial:\n  family: partial\n", r"initial\.family: 'partial' is not one of "
     r"full, realistic"),
    (f"base: {BASE}\ninitial:\n  radii: []\n", r"initial\.radii: expected a number or a list of "
     r"numbers, got an empty list"),
    (f"base: {BASE}\ninitial:\n  radii: [0.1, -0.5]\n", r"initial\.radii\[1\]: must be > 0"),
    (f"base: {BASE}\nengine:\n  substeps: sometimes\n", r"engine\.substeps: expected a positive "
     r"integer or 'auto'"),
    (f"base: {BASE}\nthm3:\n  variant: printd\n", r"thm3\.variant: 'printd' is not one of .*did "
     r"you mean printed"),
    # NaN / inf and signs, like the base field
    (_sweep("  gains.mu1: {list: [1, .nan]}\n"), r"axes\.gains\.mu1\.list\[1\]: must be a finite "
     r"number, got nan"),
    (_sweep("  gains.mu1: {geomspace: [1, .inf, 3]}\n"), r"axes\.gains\.mu1\.geomspace\[1\]: must"
     r" be a finite number, got inf"),
    (f"base: {BASE}\ninitial:\n  radii: [.nan]\n", r"initial\.radii\[0\]: must be a finite number"),
    (_sweep("  gains.mu1: {list: [0.0]}\n"), r"axes\.gains\.mu1\.list\[0\]: must be > 0, got 0\.0"),
    (_sweep("  gains.coupling: {list: [0.0, -1.0]}\n"), r"axes\.gains\.coupling\.list\[1\]: must "
     r"be >= 0, got -1\.0"),
    (_sweep("  gains.scale: {linspace: [-1, 2, 4]}\n"), r"axes\.gains\.scale\.linspace\[value 0\]"
     r": must be > 0"),
    (f"base: {BASE}\ninitial:\n  radii: 1.0\n  count: 100000\n  scale: {{z: 0}}\n",
     r"initial\.scale\.z: must be > 0"),
])
def test_bad_sweep_file(tmp_path, text, pattern):
    _fails(tmp_path, text, pattern)


def test_bad_base_file_keeps_its_path(tmp_path):
    base = _write(tmp_path, "gains:\n  mu2: -5.0\n", name="base.yaml")
    msg = _fails(tmp_path, "base: base.yaml\n", r"gains\.mu2: must be > 0")
    assert msg.startswith(f"{base}:2: gains.mu2"), msg
    _write(tmp_path, "gains:\n  mu2: [1\n", name="broken.yaml")
    _fails(tmp_path, "base: broken.yaml\n", r"base: cannot load run config 'broken\.yaml' "
           r"\(.*broken\.yaml:\d+:\d+: syntax error")


@pytest.mark.parametrize("overrides, pattern", [
    (["initial.cont=4"], r"unknown key initial\.cont \(did you mean count\?\)"),
    (["axes.gains.mu9.list=[1]"], r"axes\.gains\.mu9\.list: unknown sweep axis 'gains\.mu9' "
     r"\(did you mean gains\.mu"),
    (["axes.gains.mu1.geomspace=[10, 1, 4]"], r"override .*axes\.gains\.mu1\.geomspace: axis "
     r"gains\.mu1 has 0 points"),
    (["axes.gains.mu1.list.x=1"], r"expected axes\.gains\.mu1=<spec>"),
    (["set.gains.mu1=-1"], r"override 'set\.gains\.mu1=-1': gains\.mu1: must be > 0"),
    (["initial.count=0"], r"override 'initial\.count=0': initial\.count: must be > 0"),
    (["engine.chunk_size=1.5"], r"engine\.chunk_size: expected an integer"),
    (["noequals"], r"expected key\.path=value"),
])
def test_bad_overrides(tmp_path, overrides, pattern):
    _fails(tmp_path, GOOD, pattern, overrides)


def test_too_many_ics(tmp_path):
    radii = ", ".join(str(r) for r in range(1, 301))
    _fails(tmp_path, f"base: {BASE}\ninitial:\n  radii: [{radii}]\n  count: 10000000\n",
           r":4: initial\.count: len\(radii\) \* count = 3000000000 initial conditions is more "
           r"than 2147483647")
    _fails(tmp_path, f"base: {BASE}\ninitial:\n  count: 10000001\n",
           r"initial\.count: must be <= 10000000")
    cfg = _load(tmp_path, f"base: {BASE}\ninitial:\n  radii: [1, 2]\n  count: 10000000\n")
    assert S.n_ic(cfg) == 20_000_000


# --- good sweep files ----------------------------------------------------------------------

def test_axis_values_and_layout(tmp_path):
    cfg = _load(tmp_path, GOOD + "  seed: 3\n")
    mu1, mu2 = cfg.axes
    assert (mu1.path, mu1.name, mu1.spacing) == ("gains.mu1", "mu1", "geomspace")
    assert mu1.values.dtype == np.float64 and not mu1.values.flags.writeable
    np.testing.assert_allclose(mu1.values, [10.0, 100.0, 1000.0], rtol=1e-15)
    assert mu1.values[0] == 10.0 and mu1.values[-1] == 1000.0
    np.testing.assert_array_equal(mu2.values, np.linspace(100, 400, 4))
    assert (mu2.name, mu2.spacing) == ("mu2", "linspace")
    assert S.n_gain_points(cfg) == 12 and S.n_ic(cfg) == 6 and S.n_total(cfg) == 72
    assert S.grid_shape(cfg) == (3, 4, 6) and S.dims(cfg) == ("mu1", "mu2", "ic")
    assert cfg.base.simulation.T == 2.0 and cfg.base.robots.friction is None
    assert cfg.initial.radii == (0.1, 0.5) and cfg.initial.seed == 3
    assert cfg.engine.substeps == "auto" and cfg.thm3.variant == "printed"
    assert cfg.thm3.eta0 is None and cfg.combine == "grid"
    np.testing.assert_array_equal(S.ic_radii(cfg.initial), [0.1] * 3 + [0.5] * 3)
    hash(cfg.initial)  # a static jit argument

    lst = _load(tmp_path, _sweep("  gains.K_p: {list: [5, 1, 2.5]}\n  gains.scale: {list: [2]}\n"))
    np.testing.assert_array_equal(lst.axes[0].values, [5.0, 1.0, 2.5])
    assert lst.axes[0].spacing == "list" and lst.axes[1].name == "scale"
    one = _load(tmp_path, _sweep("  gains.mu1: {geomspace: [7, 7, 1]}\n"))
    np.testing.assert_array_equal(one.axes[0].values, [7.0])


def test_no_axes_and_zip(tmp_path):
    cfg = _load(tmp_path, f"base: {BASE}\n")
    assert cfg.axes == () and S.n_gain_points(cfg) == 1
    assert S.grid_shape(cfg) == (S.n_ic(cfg),) and S.dims(cfg) == ("ic",)
    assert S.gain_values(cfg, np.arange(1)) == {}
    z = _load(tmp_path, _sweep("  gains.mu1: {list: [1, 2, 3]}\n  gains.mu2: {list: [4, 5, 6]}\n",
                               "combine: zip\n"))
    assert S.grid_shape(z) == (3, S.n_ic(z)) and S.dims(z) == ("point", "ic")
    gv = S.gain_values(z, np.array([2, 0]))
    np.testing.assert_array_equal(gv["gains.mu1"], [3.0, 1.0])
    np.testing.assert_array_equal(gv["gains.mu2"], [6.0, 4.0])


def test_gain_values_lexicographic(tmp_path):
    cfg = _load(tmp_path, _sweep("  gains.K_d: {list: [1, 2, 3]}\n  gains.mu1: {list: [10, 20, 30,"
                                 " 40]}\n  gains.coupling: {list: [0, 0.5]}\n"))
    axes = [a.values for a in cfg.axes]
    expect = list(itertools.product(*axes))
    a = np.arange(S.n_gain_points(cfg))
    gv = S.gain_values(cfg, a)
    got = list(zip(gv["gains.K_d"], gv["gains.mu1"], gv["gains.coupling"]))
    assert got == expect
    # vectorised over any index shape; out of range is an error
    sub = S.gain_values(cfg, np.array([[23, 0], [1, 2]]))
    assert sub["gains.K_d"].shape == (2, 2) and sub["gains.K_d"][0, 0] == 3.0
    with pytest.raises(IndexError):
        S.gain_values(cfg, np.array([24]))


def test_sweep_gains_scale_and_per_robot(tmp_path):
    """The gains of every gain point come from the one definition of an element's gains."""
    from jaxsync.build import build
    from jaxsync.sweep.engine import sweep_gains

    def gains(cfg):
        b = build(cfg.base)
        return jax.tree_util.tree_map(np.asarray, sweep_gains(cfg, b, b.pattern)), b

    cfg = _load(tmp_path, _sweep("  gains.K_p: {list: [3, 4]}\n  gains.scale: {list: [1, 10]}\n"))
    g, b = gains(cfg)
    np.testing.assert_array_equal(g.K_p, [[3, 3], [3, 3], [4, 4], [4, 4]])  # all robots alike
    np.testing.assert_array_equal(g.K_d, [[1, 1], [10, 10], [1, 1], [10, 10]])
    np.testing.assert_array_equal(g.mu1, [50.25, 502.5, 50.25, 502.5])
    np.testing.assert_array_equal(g.mu2, [6700.0, 67000.0, 6700.0, 67000.0])
    np.testing.assert_array_equal(g.K, np.broadcast_to(np.asarray(b.gains.K), (4,) + b.gains.K.shape))
    # scale composes with a swept mu1
    c2 = _load(tmp_path, _sweep("  gains.mu1: {list: [2, 3]}\n  gains.scale: {list: [5]}\n"))
    np.testing.assert_array_equal(gains(c2)[0].mu1, [10.0, 15.0])


def test_overrides(tmp_path):
    cfg = _load(tmp_path, GOOD, ["axes.gains.mu1.geomspace=[10,100,4]", "initial.count=4",
                                 "set.simulation.T=4.0", "axes.gains.K_d={list: [1, 2]}",
                                 "axes.gains.mu2=", "verdict.window=0.5", "engine.substeps=3"])
    assert [a.path for a in cfg.axes] == ["gains.mu1", "gains.K_d"]
    np.testing.assert_allclose(cfg.axes[0].values, np.geomspace(10, 100, 4), rtol=1e-15)
    assert cfg.initial.count == 4 and cfg.base.simulation.T == 4.0
    assert cfg.base.verdict.window == 0.5 and cfg.verdict.window == 0.5
    assert cfg.engine.substeps == 3 and cfg.base.simulation.substeps == 3
    # linspace replaces the geomspace spec entirely (one-key mapping)
    c2 = _load(tmp_path, GOOD, ["axes.gains.mu1.linspace=[1, 2, 2]"])
    assert c2.axes[0].spacing == "linspace" and list(c2.axes[0].values) == [1.0, 2.0]


def test_inline_base_and_config_tuple_overrides(tmp_path):
    cfg = _load(tmp_path, "base:\n  gains:\n    K_p: [5.0, 6.0]\nset:\n  gains.mu1: 70.0\n")
    assert cfg.base.gains.K_p == [5.0, 6.0] and cfg.base.gains.mu1 == 70.0
    assert cfg.base_source is None
    # the config module's hook: (key, parsed value, where) overrides
    raw = apply_overrides({}, [("gains.mu2", 5.0, "here:1")])
    assert raw["gains"]["mu2"] == 5.0


def test_shipped_sweeps_load():
    q = S.load_sweep_config(ROOT / "sweeps" / "quickstart.yaml")
    assert q.name == "quickstart" and q.base_source == str(BASE)
    assert [(a.path, a.spacing, len(a)) for a in q.axes] == [("gains.mu1", "geomspace", 16),
                                                             ("gains.mu2", "geomspace", 16)]
    assert q.axes[0].values[0] == 5.0 and q.axes[0].values[-1] == 500.0
    assert q.axes[1].values[0] == 50.0 and q.axes[1].values[-1] == 5.0e4
    assert q.base.simulation.T == 6.0 and q.base.simulation.dt == 2.0e-3
    assert q.base.robots.friction is None and q.verdict.window == 1.0
    assert q.initial.family == "full" and q.initial.radii == (0.5,) and S.n_ic(q) == 8
    assert S.n_total(q) == 2048
    S.check_size(q)
    # the base file itself is untouched (friction is the sweep's override)
    assert load_run_config(BASE).robots.friction is not None
    for other in sorted((ROOT / "sweeps").glob("*.yaml")):
        S.load_sweep_config(other)


# --- fingerprint and resolved YAML ----------------------------------------------------------

def test_fingerprint_stability_and_sensitivity(tmp_path):
    fp = S.sweep_fingerprint(_load(tmp_path, GOOD))
    assert re.fullmatch(r"[0-9a-f]{16}", fp)
    assert S.sweep_fingerprint(_load(tmp_path, GOOD)) == fp
    # not result-affecting: chunk size, names, description, where the files are
    for ov in (["engine.chunk_size=7"], ["name=other"], ["description=words"]):
        assert S.sweep_fingerprint(_load(tmp_path, GOOD, ov)) == fp, ov
    sub = tmp_path / "elsewhere"
    sub.mkdir()
    assert S.sweep_fingerprint(S.load_sweep_config(_write(sub, GOOD, "renamed.yaml"))) == fp
    # result-affecting: any axis change, ICs, base, verdict, thm3, substeps, combine
    for ov in (["axes.gains.mu1.geomspace=[10,1000,4]"], ["axes.gains.mu1.geomspace=[10,1001,3]"],
               ["axes.gains.mu2.linspace=[100,400,4]", "axes.gains.mu1.geomspace=[10,1000,3]",
                "axes.gains.mu1="], ["initial.seed=1"], ["initial.count=4"],
               ["initial.family=realistic"], ["initial.scale.z=2"], ["set.simulation.T=4.0"],
               ["set.gains.K_p=11"], ["verdict.tol_abs=1e-4"], ["thm3.variant=sign_safe"],
               ["thm3.eta0=0.1"], ["engine.substeps=2"]):
        assert S.sweep_fingerprint(_load(tmp_path, GOOD, ov)) != fp, ov
    # axis order is the index order
    swapped = GOOD.replace("  gains.mu1: {geomspace: [10, 1000, 3]}\n  gains.mu2: {linspace: "
                           "[100, 400, 4]}\n", "  gains.mu2: {linspace: [100, 400, 4]}\n  "
                           "gains.mu1: {geomspace: [10, 1000, 3]}\n")
    assert swapped != GOOD and S.sweep_fingerprint(_load(tmp_path, swapped)) != fp
    d = S.config_dict(_load(tmp_path, GOOD))
    assert set(d) == {"version", "base", "axes", "combine", "initial", "verdict", "thm3", "engine"}
    assert d["engine"] == {"substeps": "auto"} and "name" not in d["base"]
    assert d["axes"][0]["path"] == "gains.mu1" and len(d["axes"][1]["values"]) == 4


@pytest.mark.parametrize("text, overrides", [
    (GOOD, ()),
    (GOOD, ("initial.family=realistic", "engine.substeps=2", "thm3.eta0=0.2",
            "verdict.window=0.5")),
    (_sweep("  gains.K_p: {list: [1.1, 2.2, 3.3000000000000003]}\n  gains.scale: {geomspace: "
            "[0.3, 30, 7]}\n", "combine: zip\n"), ("axes.gains.K_p.list=[0.1,0.2,0.3,0.4,0.5,"
                                                  "0.6,0.7]",)),
    ("base:\n  gains: {K_p: [5.0, 6.0]}\n", ()),
])
def test_resolved_yaml_round_trip(tmp_path, text, overrides):
    cfg = _load(tmp_path, text, overrides)
    text2 = S.dump_sweep_yaml(cfg)
    out = tmp_path / "out"
    out.mkdir()
    back = S.load_sweep_config(_write(out, text2, "resolved_config.yaml"))
    assert S.sweep_fingerprint(back) == S.sweep_fingerprint(cfg)
    assert back == cfg
    assert S.dump_sweep_yaml(back) == text2
    shipped = S.load_sweep_config(ROOT / "sweeps" / "quickstart.yaml")
    again = S.load_sweep_string(S.dump_sweep_yaml(shipped))
    assert S.sweep_fingerprint(again) == S.sweep_fingerprint(shipped)


# --- initial conditions (E3) --------------------------------------------------------------

def _spec(tmp_path, family="full", scale="{e: 1.0, e_dot: 1.0, q_tilde: 1.0, z: 1.0}"):
    return _load(tmp_path, f"base: {BASE}\ninitial:\n  family: {family}\n  radii: [0.1, 0.5, 2.0]\n"
                 f"  count: 9\n  seed: 11\n  scale: {scale}\n").initial


def _chunked(f, N, chunk):
    """Indices 0..N-1 in chunks of ``chunk``, the last one padded (as the engine does, so one
    compiled program serves every chunk) and trimmed."""
    xs, rs = [], []
    for s in range(0, N, chunk):
        idx = np.minimum(np.arange(s, s + chunk), N - 1)
        x, r = f(jnp.asarray(idx))
        m = min(chunk, N - s)
        xs.append(x[:m])
        rs.append(r[:m])
    return jnp.concatenate(xs), jnp.concatenate(rs)


def _split_sampler(spec, key, N, chunk, p=2, n=2):
    """The WRONG design (kept as a mutation check): one key per chunk from split(key, n_chunks)."""
    n_chunks = -(-N // chunk)
    keys = jax.random.split(key, n_chunks)
    out = []
    for j, s in enumerate(range(0, N, chunk)):
        m = min(chunk, N - s)
        g = jax.random.normal(keys[j], (m, 4, p, n), jnp.float64)
        out.append(g / jnp.sqrt(jnp.sum(g * g, axis=(1, 2, 3), keepdims=True)))
    return jnp.concatenate(out)


@pytest.mark.parametrize("family", ["full", "realistic"])
def test_e3_ics_independent_of_chunking(tmp_path, family):
    spec = _spec(tmp_path, family)
    key = S.ic_root_key(spec)
    N = len(spec.radii) * spec.count  # 27
    f = jax.jit(lambda cs: S.sample_ics(spec, key, cs, 2, 2, jnp.float64))
    x_all, r_all = f(jnp.arange(N))
    assert x_all.shape == (N, 4, 2, 2) and x_all.dtype == jnp.float64
    for chunk in (7, 8):  # bitwise equal, whatever the chunking
        x_c, r_c = _chunked(f, N, chunk)
        np.testing.assert_array_equal(np.asarray(x_all), np.asarray(x_c))
        np.testing.assert_array_equal(np.asarray(r_all), np.asarray(r_c))
    # any index order, e.g. reversed (a resumed run fills the gaps)
    x_rev, _ = f(jnp.arange(N)[::-1])
    np.testing.assert_array_equal(np.asarray(x_rev)[::-1], np.asarray(x_all))
    # eager (op by op, not one fused program) may differ in the last bit only
    for c in (0, 13, N - 1):
        x1, r1 = S.sample_ic(spec, key, c, 2, 2, jnp.float64)
        np.testing.assert_allclose(np.asarray(x1), np.asarray(x_all[c]), rtol=1e-14, atol=1e-17)
        assert float(r1) == float(r_all[c])
    # distinct ICs, distinct seeds
    assert np.unique(np.asarray(x_all).reshape(N, -1), axis=0).shape[0] == N
    other = S.sample_ics(spec, jax.random.PRNGKey(12), jnp.arange(N), 2, 2, jnp.float64)[0]
    assert not np.allclose(np.asarray(other), np.asarray(x_all))


def test_e3_mutation_split_design_fails(tmp_path):
    spec = _spec(tmp_path)
    key = S.ic_root_key(spec)
    N = 27
    whole, by7 = _split_sampler(spec, key, N, N), _split_sampler(spec, key, N, 7)
    assert whole.shape == by7.shape
    assert not np.allclose(np.asarray(whole), np.asarray(by7))  # chunking changes the ICs


def test_ic_index_radius_direction_and_norms(tmp_path):
    spec = _spec(tmp_path)
    assert S.ic_radius_direction(spec, 0) == (0, 0)
    assert S.ic_radius_direction(spec, 10) == (1, 1)
    assert S.ic_radius_direction(spec, 26) == (2, 8)
    r, d = S.ic_radius_direction(spec, jnp.arange(27))
    np.testing.assert_array_equal(np.asarray(r * spec.count + d), np.arange(27))
    x, rad = S.sample_ics(spec, S.ic_root_key(spec), jnp.arange(27), 2, 3, jnp.float64)
    assert x.shape == (27, 4, 2, 3)
    np.testing.assert_array_equal(np.asarray(rad), S.ic_radii(spec))
    norms = np.linalg.norm(np.asarray(x).reshape(27, -1), axis=1)
    np.testing.assert_allclose(norms, S.ic_radii(spec), rtol=1e-13)  # unit direction x radius
    # nominal scales stretch each block; dividing them out gives the radius again
    sp2 = _spec(tmp_path, scale="{e: 0.5, e_dot: 2.0, q_tilde: 0.1, z: 5.0}")
    x2, _ = S.sample_ics(sp2, S.ic_root_key(sp2), jnp.arange(27), 2, 3, jnp.float64)
    unit = np.asarray(x2) / np.array([0.5, 2.0, 0.1, 5.0])[None, :, None, None]
    np.testing.assert_allclose(np.linalg.norm(unit.reshape(27, -1), axis=1), S.ic_radii(sp2),
                               rtol=1e-13)
    np.testing.assert_allclose(unit, np.asarray(x), rtol=1e-13)  # same directions
    # float32 works too (strict dtype promotion)
    x32, r32 = S.sample_ic(spec, S.ic_root_key(spec), 3, 2, 2, jnp.float32)
    assert x32.dtype == jnp.float32 and r32.dtype == jnp.float32


def test_realistic_family_and_state_from_xi(tmp_path):
    from jaxsync.trajectory import Sinusoids
    spec = _spec(tmp_path, "realistic")
    key = S.ic_root_key(spec)
    qd0 = jnp.asarray([0.3, -0.7])
    x, rad = S.sample_ics(spec, key, jnp.arange(27), 2, 2, jnp.float64, q_dot_d0=qd0)
    x = np.asarray(x)
    assert np.all(x[:, 2] == 0.0)                                  # q_tilde = 0
    np.testing.assert_allclose(x[:, 3], x[:, 1] + np.asarray(qd0), rtol=0, atol=1e-15)  # z = q_dot
    np.testing.assert_allclose(np.linalg.norm(x[:, :2].reshape(27, -1), axis=1), S.ic_radii(spec),
                               rtol=1e-13)
    traj = Sinusoids(offset=jnp.asarray([0.1, 0.2]), amp=jnp.asarray([[0.5], [0.25]]),
                     freq=jnp.asarray([[0.6], [-2.8]]), phase=jnp.asarray([[0.0], [0.0]]))
    q_d, q_dot_d, _ = traj.evaluate(jnp.zeros((), jnp.float64))
    np.testing.assert_allclose(np.asarray(q_dot_d), [0.3, -0.7])
    xi = jnp.asarray(x[5])
    st = S.state_from_xi(traj, xi, "realistic")
    np.testing.assert_allclose(np.asarray(st.q), np.asarray(q_d) + x[5, 0])
    np.testing.assert_allclose(np.asarray(st.q_dot), np.asarray(q_dot_d) + x[5, 1])
    np.testing.assert_array_equal(np.asarray(st.q_hat), np.asarray(st.q))       # q_hat = q
    np.testing.assert_array_equal(np.asarray(st.v_hat), np.zeros((2, 2)))       # v_hat = 0
    # z = q_dot - v_hat holds: the error-space point is consistent with the state
    np.testing.assert_allclose(np.asarray(st.q_dot - st.v_hat), x[5, 3], atol=1e-15)
    # full family: q_hat = q - q_tilde, v_hat = q_dot - z; jit and vmap through it
    full = _spec(tmp_path)
    xs, _ = S.sample_ics(full, S.ic_root_key(full), jnp.arange(4), 2, 2, jnp.float64)
    sts = jax.jit(jax.vmap(lambda v: S.state_from_xi(traj, v, "full")))(xs)
    xs = np.asarray(xs)
    np.testing.assert_allclose(np.asarray(sts.q - sts.q_hat), xs[:, 2], atol=1e-15)
    np.testing.assert_allclose(np.asarray(sts.q_dot - sts.v_hat), xs[:, 3], atol=1e-15)
    np.testing.assert_allclose(np.asarray(sts.q) - np.asarray(q_d), xs[:, 0], atol=1e-15)
    with pytest.raises(ValueError):
        S.state_from_xi(traj, xi, "other")


# --- A9 size guard --------------------------------------------------------------------------

HUGE = _sweep("  gains.mu1: {geomspace: [1, 1000, 1000]}\n  gains.mu2: {geomspace: [1, 1000, 1000]"
              "}\n  gains.K_d: {linspace: [1, 10, 1000]}\n", "initial:\n  radii: 1.0\n  count: 1\n")


def test_a9_huge_sweep_refused_fast_without_allocation(tmp_path):
    path = _write(tmp_path, HUGE)
    tracemalloc.start()
    t0 = time.perf_counter()
    cfg = S.load_sweep_config(path)
    with pytest.raises(ConfigError) as ei:
        S.check_size(cfg, free_bytes=40 * 10**9)
    elapsed = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    msg = str(ei.value)
    assert elapsed < 1.0, elapsed
    assert peak < 20 * 2**20, peak
    assert S.n_total(cfg) == 10**9
    assert re.search(r"^sweep has 1000000000 points \(gains\.mu1 1000 x gains\.mu2 1000 x "
                     r"gains\.K_d 1000 x 1 ICs .*est\. "
                     + re.escape(f"{1e9 * len(RESULT_FIELDS) * 8 / 1e9:.3g}")
                     + r" GB of results vs 40 GB free on .*est\. "
                     + re.escape(f"{1e9 * 2000 / S.THROUGHPUT_STEPS_PER_S / 86400:.2g}")
                     + r" days .*pass --allow-large", msg), msg
    # the estimate itself: Python ints, consistent numbers
    est = S.estimate(cfg, substeps=3)
    assert est["n_total"] == 10**9 and isinstance(est["n_total"], int)
    assert est["bytes_results"] == 10**9 * len(RESULT_FIELDS) * 8
    assert est["est_seconds"] == pytest.approx(10**9 * 2000 * 3 / S.THROUGHPUT_STEPS_PER_S)
    assert est["bytes_per_chunk"] < 10**7
    # overrides: allow_large, or a higher max_points with enough disk
    assert S.check_size(cfg, allow_large=True, free_bytes=1)["n_total"] == 10**9
    assert S.check_size(cfg, max_points=10**10, free_bytes=10**12)["n_total"] == 10**9


def test_a9_disk_space_and_default_free_bytes(tmp_path):
    cfg = _load(tmp_path, GOOD)
    est = S.check_size(cfg, out_dir=str(tmp_path / "not" / "yet"))   # real disk_usage
    assert est["n_total"] == 72
    with pytest.raises(ConfigError, match=r"sweep has 72 points .* vs 100 B free .*not enough "
                       r"disk space; pass --allow-large"):
        S.check_size(cfg, free_bytes=100)
    with pytest.raises(ConfigError, match=r"more than --max-points 10"):
        S.check_size(cfg, max_points=10)
    z = _load(tmp_path, GOOD, ["combine=zip", "axes.gains.mu2.linspace=[100, 300, 3]"])
    with pytest.raises(ConfigError, match=r"sweep has 18 points \(zip of 3 points \(gains\.mu1, "
                       r"gains\.mu2\) x 6 ICs"):
        S.check_size(z, max_points=10)
    assert math.isfinite(S.estimate(cfg, 1)["est_seconds"])


#: budget of the CLI's size guard above a plain config error (same interpreter start-up, same
#: file parsing): the guard must not import jax or build anything.
GUARD_EXTRA_RSS_BYTES = 50 * 2**20


def _cli_rusage(args, cwd, python_opts=()):
    """``python -m jaxsync ARGS`` in a child: (exit code, stderr, wall s, peak RSS bytes)."""
    import os
    import subprocess
    import sys
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, *python_opts, "-m", "jaxsync", *map(str, args)],
                         cwd=cwd, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    err = p.stderr.read()
    _, status, ru = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    return p.returncode, err, time.perf_counter() - t0, ru.ru_maxrss * 1024


def test_a9_cli_size_guard_before_jax(tmp_path):
    """`jaxsync sweep` of a 1e9-point sweep is refused from the sweep file alone: jax is never
    imported, and the peak memory is within 50 MB of what a plain config error costs (it used
    to import jax and build the config first: ~3 s, ~360 MB). No wall-clock bound: timings
    belong in benchmarks/, and one failed here under load."""
    huge = _write(tmp_path, HUGE)
    bad = tmp_path / "bad.yaml"
    bad.write_text(HUGE.replace("count: 1", "count: -1"))
    rc0, err0, _, rss_bad = _cli_rusage(["sweep", bad, "-o", tmp_path / "o"], tmp_path)
    assert rc0 == 2 and "initial.count" in err0, err0
    rc, err, _, rss_huge = _cli_rusage(["sweep", huge, "-o", tmp_path / "o"], tmp_path)
    assert rc == 2 and "sweep has 1000000000 points" in err and "--allow-large" in err, err
    assert err.count("\n") == 1
    assert rss_huge - rss_bad < GUARD_EXTRA_RSS_BYTES, (rss_huge, rss_bad)
    assert not (tmp_path / "o").exists()
    # -X importtime lists every module imported (stderr, one line each, before the error)
    rc, err, _, _ = _cli_rusage(["sweep", huge, "-o", tmp_path / "o"], tmp_path,
                                python_opts=("-X", "importtime"))
    imported = {ln.rsplit("|", 1)[-1].strip() for ln in err.splitlines() if "import time:" in ln}
    assert rc == 2 and "jaxsync.cli" in imported and "jax" not in imported, sorted(imported)
