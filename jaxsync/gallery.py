"""Regenerate the README gallery: `python -m jaxsync.gallery [WORK_DIR]`.

Runs the studies from scratch (quickstart μ1 × μ2 map, the critical-radius scaling study, the
Fig. 3 analogue, and the sampled-data studies: noise band, sampling limit, friction compensation,
critical radius under torque saturation) into WORK_DIR (default runs/gallery) and copies their key
figures and numbers into sweeps/gallery/, which the README shows. Takes about half an hour on 2
CPU cores.
"""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GALLERY = ROOT / "sweeps" / "gallery"


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    work = Path(argv[0]) if argv else Path("runs") / "gallery"
    from .runtime import default_xla_flags, setup_jax
    default_xla_flags()
    setup_jax()
    from .cli import main as cli_main
    GALLERY.mkdir(parents=True, exist_ok=True)
    numbers = {}

    qs = work / "quickstart"
    rc = cli_main(["sweep", str(ROOT / "sweeps" / "quickstart.yaml"), "-o", str(qs), "--overwrite"])
    if rc:
        return rc
    shutil.copy(qs / "figures" / "heatmap_converged_fraction_mu1_mu2.png",
                GALLERY / "quickstart_heatmap.png")
    import xarray as xr
    with xr.open_dataset(qs / "results.nc") as ds:
        numbers["quickstart"] = {"status_counts": json.loads(ds.attrs["status_counts"]),
                                 "outside_thm3_gain_points": int(ds["outside_thm3"].sum()),
                                 "gain_points": int(ds["outside_thm3"].size)}

    from .sweep.radius import critical_radius_sweep, draw_figures
    from .sweep.spec import load_sweep_config
    rs = work / "radius_scaling"
    cfg = load_sweep_config(ROOT / "sweeps" / "radius_scaling.yaml")
    res = critical_radius_sweep(cfg, rs)
    print(res.table(), file=sys.stderr, flush=True)
    figs = sorted(p for p in draw_figures(res, rs, cfg) if p.suffix == ".png")
    if figs:
        shutil.copy(figs[0], GALLERY / "radius_scaling.png")
    numbers["radius_scaling"] = res.table()

    for name, fig in (("noise_band", "heatmap_ultimate_bound_mu1_mu2"),
                      ("sampling_limit", "heatmap_converged_fraction_sample_time_mu2"),
                      ("friction_compensation", "heatmap_ultimate_bound_friction_compensation_mu2")):
        out = work / name
        rc = cli_main(["sweep", str(ROOT / "sweeps" / f"{name}.yaml"), "-o", str(out),
                       "--overwrite"])
        if rc:
            return rc
        if name != "noise_band":
            cli_main(["plot", str(out), "--color", "ultimate_bound"])
        src = out / "figures" / f"{fig}.png"
        if src.exists():
            shutil.copy(src, GALLERY / f"{name}.png")
        with xr.open_dataset(out / "results.nc") as ds:
            numbers[name] = {"status_counts": json.loads(ds.attrs["status_counts"])}

    rs = work / "radius_saturated"
    cfg = load_sweep_config(ROOT / "sweeps" / "radius_saturated.yaml")
    res = critical_radius_sweep(cfg, rs, r_max=3.14159, rtol=0.05)
    print(res.table(), file=sys.stderr, flush=True)
    figs = sorted(p for p in draw_figures(res, rs, cfg) if p.suffix == ".png")
    if figs:
        shutil.copy(figs[0], GALLERY / "radius_saturated.png")
    numbers["radius_saturated"] = res.table()

    from .paper_fig3 import run_fig3
    f3 = run_fig3(work / "fig3")
    shutil.copy(work / "fig3" / "fig3.png", GALLERY / "fig3.png")
    numbers["fig3"] = f3
    (GALLERY / "numbers.json").write_text(json.dumps(numbers, indent=2, default=str))
    print(f"gallery written to {GALLERY}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
