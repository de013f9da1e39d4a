"""Rule v2 (jaxsync.labels, docs/status.md), by hand from its definition: the confirmation
steps h1 <= min(h/2, 0.5/rho) rounded down to h/2^j and h2 = h1/2, and the label it gives
from the main run's verdict and the two confirmations."""
import itertools

import numpy as np
import pytest

from jaxsync.codes import Status
from jaxsync.integrate import ACCURACY_LIMIT
from jaxsync.labels import METRIC_RTOL, confirmation_substeps, rule_v2


@pytest.mark.parametrize("dt, substeps, rho, want", [
    (1e-3, 1, 100.0, (2, 4)),        # h/2 binds: h1 = 5e-4, h1 rho = 0.05
    (1e-3, 1, 1000.0, (2, 4)),       # 0.5/rho = 5e-4 = h/2 exactly
    (1e-3, 1, 1001.0, (4, 8)),       # needs 2.002 substeps -> next power of two, 4
    (1e-3, 2, 5000.0, (16, 32)),     # needs 10 -> 2 * 2^3
    (1e-3, 3, 1e4, (24, 48)),        # needs 20 -> 3 * 2^3
    (1e-3, 1, float("nan"), (2, 4)),  # no rate: just halve
])
def test_confirmation_substeps_by_hand(dt, substeps, rho, want):
    assert confirmation_substeps(dt, substeps, rho) == want


@pytest.mark.parametrize("rho", [1.0, 37.0, 999.0, 1234.5, 2.0e4, 3.3e5])
@pytest.mark.parametrize("substeps", [1, 2, 3, 7])
def test_confirmation_step_inside_accuracy_regime_and_minimal(rho, substeps):
    dt = 2e-3
    s1, s2 = confirmation_substeps(dt, substeps, rho)
    h = dt / substeps
    ratio = s1 // substeps
    assert s1 % substeps == 0 and ratio >= 2 and ratio & (ratio - 1) == 0   # h / 2^j, j >= 1
    assert s2 == 2 * s1
    # inside the regime (1e-12: the rule's own slack on exact boundaries) ...
    assert (dt / s1) * rho <= ACCURACY_LIMIT * (1 + 1e-12) and dt / s1 <= h / 2
    # ... and the coarsest such power of two
    if ratio > 2:
        coarser = dt / (s1 // 2)
        assert coarser * rho > ACCURACY_LIMIT or coarser > h / 2


# --- the label ------------------------------------------------------------------------------

D, C, B, U = Status.DIVERGED, Status.CONVERGED, Status.BOUNDED, Status.UNDECIDED
IU, UR = Status.INTEGRATOR_UNSTABLE, Status.UNDER_RESOLVED
#: peak ||s_c|| of the main run vs the h1 run (1.0): a change well inside METRIC_RTOL (1 %) and
#: one well outside it (away from the boundary, where rounding decides).
SAME, CHANGED = 1.0 + 0.5 * METRIC_RTOL, 1.0 + 2.0 * METRIC_RTOL

#: The rule, written out: (main verdict, metric of the main run, confirmation at h1 blew up,
#: confirmation at h1/2 blew up) -> label. Both blow up: the controller diverges. Neither: an
#: original blow-up was the integrator's; a bounded original keeps its verdict unless its
#: metric moved by more than METRIC_RTOL (under-resolved). Mixed: undecided.
TRUTH_TABLE = {
    (D, SAME, True, True): D, (D, SAME, True, False): U, (D, SAME, False, True): U,
    (D, SAME, False, False): IU,
    (D, CHANGED, True, True): D, (D, CHANGED, True, False): U, (D, CHANGED, False, True): U,
    (D, CHANGED, False, False): IU,
    (C, SAME, True, True): D, (C, SAME, True, False): U, (C, SAME, False, True): U,
    (C, SAME, False, False): C,
    (C, CHANGED, True, True): D, (C, CHANGED, True, False): U, (C, CHANGED, False, True): U,
    (C, CHANGED, False, False): UR,
    (B, SAME, True, True): D, (B, SAME, True, False): U, (B, SAME, False, True): U,
    (B, SAME, False, False): B,
    (B, CHANGED, True, True): D, (B, CHANGED, True, False): U, (B, CHANGED, False, True): U,
    (B, CHANGED, False, False): UR,
    (U, SAME, True, True): D, (U, SAME, True, False): U, (U, SAME, False, True): U,
    (U, SAME, False, False): U,
    (U, CHANGED, True, True): D, (U, CHANGED, True, False): U, (U, CHANGED, False, True): U,
    (U, CHANGED, False, False): UR,
}
#: what a confirmation run that did not blow up may report
NOT_BLOWN = (C, B, U)


def test_rule_v2_truth_table():
    """Every combination of main verdict, metric change and the two confirmations, with every
    status a non-blown-up confirmation may have, in one elementwise call."""
    assert len(TRUTH_TABLE) == 4 * 2 * 2 * 2
    rows = []
    for (s0, m0, blow1, blow2), want in TRUTH_TABLE.items():
        for s1, s2 in itertools.product([D] if blow1 else NOT_BLOWN, [D] if blow2 else NOT_BLOWN):
            rows.append((s0, m0, s1, s2, want))
    s0, m0, s1, s2, want = (np.array(c) for c in zip(*rows))
    got = rule_v2(s0.astype(np.uint8), m0, s1.astype(np.uint8), np.ones(len(rows)),
                  s2.astype(np.uint8))
    assert got.dtype == np.uint8
    bad = [(Status(a).name, b, Status(c).name, Status(d).name, Status(w).name, Status(g).name)
           for a, b, c, d, w, g in zip(s0, m0, s1, s2, want, got) if w != g]
    assert not bad, bad
