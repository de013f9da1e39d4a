"""Theorem 3 bounds: model constants, the Section V gain tuning, the optimal eta0 and a margin.

Four layers, one module each (plus :mod:`~jaxsync.bounds.formulas`, the formulas that tuning
and margin share); this package re-exports their public names. Background: docs/bounds.md.

1. **Model constants** (:mod:`~jaxsync.bounds.constants`) of one robot, from the model alone, over a joint range (default the whole
   torus [-pi, pi]^n): M_m, M_M (extreme eigenvalues of M(q), P1), C_M (max over q and unit x of
   ||C(q, x)||_2, P3) and M_pM (sup of ||Mdot(q, qdot)||_2 over ||qdot|| <= V_M, P4, with
   Mdot = C + C^T). :func:`model_constants` finds them by dense vectorised sampling (scrambled
   Sobol points in q, quasi-random unit directions) refined by L-BFGS-B from the best samples;
   every figure is an *attained* value (a lower estimate of a sup, an upper estimate of an inf,
   no certificate), and :attr:`ModelConstants.method` records how it was obtained.
   :func:`closed_form_pelican_constants` gives the Pelican values exactly.

2. **Section V tuning** (:mod:`~jaxsync.bounds.tuning`; numpy/scipy, host side): mu1* of (43), mu2* of (44) at the chosen mu1,
   the PD term of (25), each maximised over robots; the least-conservative eta0 and
   the global optimum over (mu1, eta0).

3. **Theorem 3 margin** (:mod:`~jaxsync.bounds.margin`, :func:`theorem3_margin`): a pure-jnp, jit/vmap/grad-able signed margin
   for one gain set, with a fixed eta0 or the best eta0 (closed form candidates plus a
   fixed-iteration golden section; no scipy).

4. **Report** (:mod:`~jaxsync.bounds.report`): :func:`bounds_report`, a JSON-serialisable
   report of all of the above for one team, and :func:`format_bounds_table`, its text table.

Variants (:data:`jaxsync.codes.THM3_VARIANTS`; docs/bounds.md), selected by ``variant``:

* ``"printed"``: (39)-(41), (43), (44) and the PD term of (25) exactly as printed.
* ``"corrected"``: the printed M_v entries with the dimensionally consistent PD term
  mu2_PD = (eta0^2 - M_m X)/M_m^2, X = eta0 mu1 + 2 V_M C_M (mu1 + eta0/M_m).
* ``"sign_safe"``: conservative signs,
  M12 = -1/2 [K_d + V_M C_M + 2 V_M sum_j K_ij (M_{i,M} C_{j,M}/M_{j,m} + C_{i,M})],
  M22 = M_m mu1 - 2 eta0 - M_pM/2 - 2 V_M C_M, M33 = eta0 (mu2 - 2 mu1 V_M C_M/M_m),
  plus the corrected PD term. A heuristic, not derived from the thesis.

Coupling gains K: (p, p) scalars or (p, p, n) per-joint diagonal entries of K_ij; a (p, p, n)
array is reduced to ``max`` over joints, i.e. the induced 2-norm ||K_ij|| of the diagonal matrix,
which is how a norm bound of sum_j K_ij(...) would enter (39). The diagonal K_ii is ignored.

Everything is a sufficient condition of a proof *sketch* (docs/bounds.md): useful as a reference
line on a heatmap, useless as a test oracle for simulated behaviour.
"""
from __future__ import annotations

from .constants import (BoundConstants, ModelConstants, as_numpy_constants,
                        closed_form_pelican_constants, model_constants, team_model_constants)
from .formulas import VARIANTS, check_variant, coupling_matrix
from .margin import (BIND_ETA0, BIND_KD, BIND_KP, BIND_MU1, BIND_MU2, BIND_PD, BINDING_NAMES,
                     DEFAULT_GOLDEN_ITERS, relative_margin, theorem3_margin, theorem3_margin_jit,
                     theorem3_requirements)
from .report import bounds_report, format_bounds_table
from .tuning import (DEFAULT_ETA0, DEFAULT_MU1_FACTOR, eta0_max, global_optimum, mu1_inf,
                     mu1_star, mu2_star, mv_matrix, optimal_eta0, pd_term, tune_gains)

__all__ = [
    "VARIANTS", "BINDING_NAMES", "BIND_KP", "BIND_KD", "BIND_ETA0", "BIND_MU1", "BIND_MU2",
    "BIND_PD", "DEFAULT_ETA0", "DEFAULT_MU1_FACTOR", "DEFAULT_GOLDEN_ITERS", "check_variant",
    "ModelConstants", "BoundConstants", "as_numpy_constants", "model_constants",
    "team_model_constants", "closed_form_pelican_constants",
    "coupling_matrix", "mv_matrix", "mu1_inf", "mu1_star", "mu2_star", "pd_term", "eta0_max",
    "optimal_eta0", "global_optimum", "tune_gains",
    "theorem3_requirements", "theorem3_margin", "theorem3_margin_jit", "relative_margin",
    "bounds_report", "format_bounds_table",
]
