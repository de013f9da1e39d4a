"""The realistic-loop rows of benchmarks/sweep_throughput.py run the loops they are named for.

``jaxsync_friction`` and ``jaxsync_sampled`` time the sweep engine's production path
(make_chunk_program + _call + _rates) on configs/pelican_pair.yaml with its friction and
compensation (47) on, in the continuous loop and in the sampled-data loop of docs/sampled.md
(keys of sweeps/noise_band.yaml). Their figures only describe those loops if:

1. the problem the worker built is that loop (friction on, (47) on; sampling with noise,
   quantization and torque limits, or none);
2. it runs at the substeps the engine chooses for stiff friction: at least what the friction
   alone needs for RK4 (a closed-form lower bound from the config's friction and the Pelican's
   inertia), and ROS2's ``auto`` count in the sampled loop;
3. no run blows up or reports bad input (a loop that is not what it claims, e.g. friction at one
   RK4 step per ms, is not worth timing);
4. the reported rates are the arithmetic they claim (batch x steps / run s, x substeps).

Each worker runs in this process at batch 16 over a shortened horizon (the hidden --horizon),
so that the persistent compilation cache (conftest) serves later runs; compiling the two kernels
cold takes minutes on a loaded 2-core machine, hence slow.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import numpy_reference as R  # noqa: E402
import sweep_throughput as st  # noqa: E402

from jaxsync.codes import Status  # noqa: E402
from jaxsync.integrate import ACCURACY_LIMIT  # noqa: E402
from jaxsync.sweep.engine import MAX_AUTO_SUBSTEPS  # noqa: E402

pytestmark = pytest.mark.slow

#: batch of the tiny run (two 8-row float64 blocks: one compiled chunk, no padding)
BATCH = 16
#: shortened horizon [s]: 100 output steps, long enough for the friction's transient (its time
#: scale is ~0.2 ms) and for the first samples to saturate, short enough to run in a second
HORIZON = 0.1
#: rates are computed as batch x steps / run s: only float rounding separates the two sides
RATE_RTOL = 1e-12
#: outcomes of a finite, well-posed run (at T = 0.1 s nothing can have converged yet)
FINITE_OUTCOMES = {Status.CONVERGED, Status.BOUNDED, Status.STILL_CONVERGING}
#: configs/pelican_pair.yaml's friction of joint 2 (eq. (3)): its slope at zero speed
#: L_f = B_v + B_f1 w1 + B_f2 w2 [N m s/rad]
L_F2 = 0.175 + 1.734 * 50.0 + 0.0 * 1.0


@pytest.fixture(scope="module")
def records():
    """impl -> the one RESULT record of its worker at BATCH, float64, 1 device."""
    out = {}
    mp = pytest.MonkeyPatch()
    mp.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))   # _jax_setup edits it
    mp.setattr(st, "_emit", lambda rec: out.setdefault(rec["impl"], []).append(rec))
    try:
        for impl in st.REALISTIC:
            st.WORKERS[impl](argparse.Namespace(worker=impl, dtype="float64", devices=1,
                                                batches=[BATCH], cap_s=60.0, horizon=HORIZON))
    finally:
        mp.undo()
    assert sorted(out) == sorted(st.REALISTIC) and all(len(v) == 1 for v in out.values())
    return {k: v[0] for k, v in out.items()}


def _check_common(r, case):
    assert r["case"] == case and r["batch"] == BATCH and r["n_steps"] == round(HORIZON / st.DT)
    # statuses: every run finite and well-posed
    codes = {Status(int(k)) for k in r["status_counts"]}
    assert codes <= FINITE_OUTCOMES, r["status_counts"]
    assert sum(r["status_counts"].values()) == BATCH
    # the rates are what they say
    assert r["run_s"] == pytest.approx(float(np.median(r["runs"])), rel=RATE_RTOL)
    assert r["steps_per_s"] == pytest.approx(BATCH * r["n_steps"] / r["run_s"], rel=RATE_RTOL)
    assert r["substeps_per_s"] == pytest.approx(r["steps_per_s"] * r["substeps"], rel=RATE_RTOL)
    assert r["compile_s"] > 0 and r["compile_shared"] is False


def test_friction_case_runs_the_stiff_continuous_loop(records):
    r = records["jaxsync_friction"]
    _check_common(r, "friction")
    assert r["loop"]["friction_on"] and r["loop"]["friction_compensation"] == 1.0
    assert r["loop"]["sampling"] is None and r["integrator"] == "RK4"
    # rho_fric = rho(M(q0)^-1 diag(L_f)) >= L_f2 / M_22 (Rayleigh quotient at e_2), and the
    # Pelican's M_22 = theta_3 is constant: RK4 inside h rho <= ACCURACY_LIMIT needs at least
    need = math.ceil(st.DT * (L_F2 / R.pelican_theta()[2]) / ACCURACY_LIMIT)
    assert need > 1
    assert need <= r["substeps"] <= MAX_AUTO_SUBSTEPS


def test_sampled_case_runs_the_noisy_saturated_sampled_loop(records):
    from jaxsync.build import ROS2_FRICTION_SUBSTEPS
    r = records["jaxsync_sampled"]
    _check_common(r, "sampled")
    assert r["loop"]["friction_on"] and r["loop"]["friction_compensation"] == 1.0
    s = r["loop"]["sampling"]
    assert s is not None and s["sample_time"] == pytest.approx(1e-3, rel=RATE_RTOL)
    assert s["noisy"] and s["noise_std"] == 5e-5
    assert s["quantized"] and s["enc_step"] == pytest.approx(2 * np.pi / 65536, rel=RATE_RTOL)
    assert s["saturated"] and s["tau_max"] == [[50.0, 15.0], [50.0, 15.0]]
    assert s["observer"] == "euler" and not s["delay"]
    # ROS2 treats the friction implicitly: substeps: auto gives its fixed count per sample
    assert s["plant"] == "ros2" and r["integrator"] == "ROS2"
    assert r["substeps"] == ROS2_FRICTION_SUBSTEPS


def test_realistic_rows_reach_the_tables(records):
    rows = [records["jaxsync_friction"], records["jaxsync_sampled"]]
    md = st.realistic_table(rows)
    assert "| friction | float64 | 1 dev | 16 | " + f"{rows[0]['substeps']} x RK4 |" in md
    assert "| sampled | float64 | 1 dev | 16 | 2 x ROS2 |" in md
    main = st.markdown_table(rows)
    assert "| jaxsync friction | float64 | 1 dev |" in main
    assert "| jaxsync sampled | float64 | 1 dev |" in main
