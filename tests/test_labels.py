"""Rule v2's confirmation steps (jaxsync.labels.confirmation_substeps), by hand from its rule:
h1 <= min(h/2, 0.5/rho) rounded down to h/2^j, and h2 = h1/2."""
import math

import pytest

from jaxsync.integrate import ACCURACY_LIMIT
from jaxsync.labels import confirmation_substeps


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
    assert math.isfinite(s1)
