"""Telling integrator instability from controller divergence: rule v2
(docs/status.md, "Finer-step confirmation: rule v2").

A run that blew up, or whose step h is outside RK4's accuracy regime (h rho > 0.5), is rerun at
h1 = min(h/2, 0.5/rho) (rounded down to h / 2^j) and at h1/2:
  both finer runs blow up      -> DIVERGED (the controller, not the integrator)
  neither finer run blows up   -> INTEGRATOR_UNSTABLE if the original blew up; otherwise the
                                  original status, or UNDER_RESOLVED if its metrics differ from
                                  the h1 run by more than METRIC_RTOL
  mixed                        -> UNDECIDED
The naive rule ("any finer run bounded -> integrator") mislabels real divergences that RK4's
damping near the imaginary axis hides; judging both reruns inside the accuracy regime does not.
Written with numpy-compatible elementwise ops so the sweep engine can apply it to whole chunks.
"""
from __future__ import annotations

import math

import numpy as np

from .codes import Status
from .integrate import ACCURACY_LIMIT

__all__ = ["needs_confirmation", "confirmation_substeps", "rule_v2", "METRIC_RTOL"]

#: relative change of the compared metric (peak ||s_c||) between h and h1 above which a bounded,
#: under-resolved run is labelled UNDER_RESOLVED (1 %; test B11 of docs/reliability.md).
METRIC_RTOL = 0.01


def needs_confirmation(status, h, rho):
    """Runs to confirm at finer steps: blow-ups, and any run with h rho > ACCURACY_LIMIT."""
    status = np.asarray(status)
    return (status == Status.DIVERGED) | (np.asarray(h) * np.asarray(rho) > ACCURACY_LIMIT)


def confirmation_substeps(dt: float, substeps: int, rho: float) -> tuple[int, int]:
    """Substeps per dt of the two confirmation runs: h1 <= min(h/2, 0.5/rho) and h1/2.

    h1 is rounded DOWN to h / 2^j (the smallest j >= 1 with h / 2^j <= min(h/2, 0.5/rho)), so
    it is still inside RK4's accuracy regime, and the confirmations of a whole chunk fall into
    a few step sizes: the sweep engine runs one batch per step size."""
    h = dt / substeps
    h1 = min(h / 2.0, ACCURACY_LIMIT / rho) if rho > 0 and math.isfinite(rho) else h / 2.0
    need = max(2 * substeps, math.ceil(dt / h1 - 1e-9))
    s1 = substeps * 2 ** max(1, math.ceil(math.log2(need / substeps) - 1e-12))
    return s1, 2 * s1


def rule_v2(status0, metric0, status1, metric1, status2):
    """Final status from the original run (0) and the confirmations at h1 (1) and h1/2 (2).

    ``metric*``: a scalar per run (e.g. peak ||s_c||) used for the under-resolution check.
    Elementwise over arrays; apply only where ``needs_confirmation`` is True."""
    status0, status1, status2 = (np.asarray(s) for s in (status0, status1, status2))
    m0, m1 = np.asarray(metric0, float), np.asarray(metric1, float)
    b0 = status0 == Status.DIVERGED
    b1 = status1 == Status.DIVERGED
    b2 = status2 == Status.DIVERGED
    with np.errstate(invalid="ignore", divide="ignore"):
        differs = ~(np.abs(m0 - m1) <= METRIC_RTOL * np.maximum(np.abs(m1), np.finfo(float).tiny))
    out = np.where(b1 & b2, Status.DIVERGED,
                   np.where(~b1 & ~b2,
                            np.where(b0, Status.INTEGRATOR_UNSTABLE,
                                     np.where(differs, Status.UNDER_RESOLVED, status0)),
                            Status.UNDECIDED))
    return out.astype(np.uint8)
