"""Codes and names shared by every part of jaxsync, in one place (no jax: numpy at most).

Everything here is a plain constant that more than one module needs: the per-run status
codes and what they mean, the process exit codes, the Theorem 3 bound variants, the coupling
topologies, the robot families and their degrees of freedom, the gain paths a sweep may vary
and the per-run result fields with their dtypes. Other modules import these names; none keeps
a copy. This module imports nothing from jaxsync (tests/test_imports.py checks it), so the
plots, the config loader and the sweep-file loader can use it without pulling in jax.

Meanings of the status codes and of the labelling rule: docs/status.md; exit codes:
docs/reliability.md; the bound variants: docs/bounds.md.
"""
from __future__ import annotations

import enum


__all__ = [
    "Status", "STATUS_MEANINGS", "STATUS_GROUPS",
    "EXIT_OK", "EXIT_BUG", "EXIT_INPUT", "EXIT_IO", "EXIT_LOCKED", "EXIT_SIGINT", "EXIT_SIGTERM",
    "EXIT_INTERRUPTED", "EXIT_MEANINGS", "EXIT_STALLED",
    "THM3_VARIANTS", "THM3_VARIANT_MEANINGS", "TOPOLOGIES", "CONTROLLERS", "TRAJECTORY_KINDS",
    "OBSERVER_STARTS", "FAMILY_DOF", "ROBOT_FAMILY_NAMES", "SWEEPABLE", "RESULT_FIELDS",
    "HEATMAP_COLORS", "MAX_CONFIRM_SUBSTEPS", "OBSERVER_SCHEMES", "PLANT_INTEGRATORS", "SAMPLED_AXES",
]
#: the CF metadata of the stored datasets (below RESULT_FIELDS)
__all__ += ["RESULT_FIELD_ATTRS", "DATASET_VAR_ATTRS", "GAIN_AXIS_UNITS", "FAIL_VAR_FLAGS",
            "THM3_BINDING_FLAGS", "CONFIRMED_FLAGS", "flag_attrs", "status_flag_attrs"]


# --------------------------------------------------------------------------- per-run status

class Status(enum.IntEnum):
    """Outcome of one closed-loop run (uint8 in results; 255 = not run)."""

    CONVERGED = 0
    BOUNDED = 1
    DIVERGED = 2
    INTEGRATOR_UNSTABLE = 3
    UNDER_RESOLVED = 4
    UNDECIDED = 5
    SINGULAR_INERTIA = 6
    SINGULAR_COUPLING = 7
    NONFINITE_INPUT = 8
    STILL_CONVERGING = 9
    NOT_RUN = 255


#: One line per status code (the table of docs/status.md).
STATUS_MEANINGS = {
    Status.CONVERGED: "finite, no excess growth, and every physical error (tracking e_ii, "
                      "synchronization e_ij, observer q_tilde [rad], velocity estimate z "
                      "[rad/s]) stayed within its tolerance over the whole final window "
                      "(ultimate_bound <= 1)",
    Status.BOUNDED: "finite, not converged and not still converging: the errors stay above "
                    "their tolerances without decaying (e.g. at a noise floor; ultimate_bound "
                    "says how far)",
    Status.DIVERGED: "a blow-up (non-finite, a state component above the cap, or excess growth "
                     "of ||s_c||), confirmed at finer steps: the controller, not the integrator",
    Status.INTEGRATOR_UNSTABLE: "blew up at the original step but at neither finer confirmation "
                                "step: the integrator, not the controller",
    Status.UNDER_RESOLVED: "did not blow up, but the step was outside RK4's accuracy regime and "
                           "the peak ||s_c|| changes by more than 1 % at the finer step (or the "
                           "confirmation would need more than 1024 substeps per dt)",
    Status.UNDECIDED: "the two finer confirmation runs disagree; or a blow-up whose "
                      "confirmation would need more than 1024 substeps per dt",
    Status.SINGULAR_INERTIA: "a plant inertia matrix was numerically singular or not positive "
                             "definite at some step",
    Status.SINGULAR_COUPLING: "the inverse of M_c (Lemma 2) is not finite",
    Status.NONFINITE_INPUT: "a gain, a problem parameter or the initial state is NaN/inf",
    Status.STILL_CONVERGING: "finite, not converged, and the physical errors still decaying at T "
                             "(their normalised sup falls over the last three windows, the final "
                             "one below 0.7 times the first): a longer horizon would decide",
    Status.NOT_RUN: "no result (a cell of an incomplete sweep)",
}

#: The groups a heatmap or a summary counts together.
STATUS_GROUPS = {
    "converged": (Status.CONVERGED,),
    "bounded": (Status.BOUNDED,),
    "diverged": (Status.DIVERGED,),
    "unstable": (Status.INTEGRATOR_UNSTABLE, Status.UNDER_RESOLVED),
    "undecided": (Status.UNDECIDED,),
    "still_converging": (Status.STILL_CONVERGING,),
    "invalid": (Status.SINGULAR_INERTIA, Status.SINGULAR_COUPLING, Status.NONFINITE_INPUT),
    "not_run": (Status.NOT_RUN,),
}


# --------------------------------------------------------------------------- exit codes

EXIT_OK = 0
EXIT_BUG = 1          # an internal error (traceback)
EXIT_INPUT = 2        # bad input, or a folder that holds another sweep (one line)
EXIT_IO = 3           # an I/O problem (unwritable folder, disk full)
EXIT_LOCKED = 75      # another process holds the sweep folder's lock (EX_TEMPFAIL)
EXIT_STALLED = 4      # jaxsync optimize: max_bad_steps consecutive non-finite steps (state kept)
EXIT_SIGINT = 130     # stopped by SIGINT (128 + 2), finished work kept
EXIT_SIGTERM = 143    # stopped by SIGTERM (128 + 15), finished work kept
#: the exit codes of a run that was interrupted by a signal (and can be resumed)
EXIT_INTERRUPTED = (EXIT_SIGINT, EXIT_SIGTERM)

EXIT_MEANINGS = {
    EXIT_OK: "done",
    EXIT_BUG: "internal error (a bug: traceback printed)",
    EXIT_INPUT: "bad input (one line, no traceback)",
    EXIT_IO: "I/O error (unwritable output, disk full)",
    EXIT_LOCKED: "the output folder is locked by another running sweep",
    EXIT_STALLED: "jaxsync optimize stopped: too many consecutive non-finite steps (state kept)",
    EXIT_SIGINT: "interrupted (SIGINT); rerun the same command to resume",
    EXIT_SIGTERM: "terminated (SIGTERM); rerun the same command to resume",
}


# --------------------------------------------------------------------------- names

#: Theorem 3 bound variants (jaxsync.bounds), the default first.
THM3_VARIANTS = ("printed", "corrected", "sign_safe")
THM3_VARIANT_MEANINGS = {
    "printed": "(39)-(41), (43), (44) and the PD term of (25) exactly as printed",
    "corrected": "printed M_v entries with the dimensionally consistent PD term "
                 "(docs/bounds.md)",
    "sign_safe": "conservative signs in M_v + corrected PD term (a heuristic, docs/bounds.md)",
}

#: Coupling graphs (jaxsync.coupling.topology_pattern), the default first.
TOPOLOGIES = ("all_to_all", "ring", "chain", "master_slave", "explicit", "none")
#: Closed loops (jaxsync.closed_loop.FIELDS), the default first.
CONTROLLERS = ("observer", "full_state")
#: Desired-trajectory families (jaxsync.trajectory), the default first.
TRAJECTORY_KINDS = ("pelican_benchmark", "sinusoids", "constant")
#: How the observer starts (initial.observer), the default first.
OBSERVER_STARTS = ("measured", "exact", "explicit")

#: Robot families (jaxsync.robots.ROBOT_FAMILIES) and their degrees of freedom n, the default
#: first; then the families whose n comes from a description (docs/robots.md): ``urdf`` (the
#: moving joints of the URDF chain) and ``serial_chain`` (the rows of the DH table).
FAMILY_DOF = {"pelican": 2, "pelican_chain": 2, "cft_standin": 4}
ROBOT_FAMILY_NAMES = tuple(FAMILY_DOF) + ("urdf", "serial_chain")

#: Gain paths a sweep may vary; gains.scale multiplies K_d, mu1 and mu2 jointly.
#: observer discretisations of the sampled-data loop, plant steps between samples
#: (docs/sampled.md).
OBSERVER_SCHEMES = ("euler", "rk4")
PLANT_INTEGRATORS = ("auto", "ros2", "rk4")
SWEEPABLE = ("gains.K_p", "gains.K_d", "gains.mu1", "gains.mu2", "gains.coupling", "gains.scale",
             "gains.friction_compensation", "controller.sample_time", "measurement.noise_std", "actuator.tau_max")
#: the sweepable paths that only the sampled-data loop has (docs/sampled.md).
SAMPLED_AXES = ("controller.sample_time", "measurement.noise_std", "actuator.tau_max")

#: finer-step confirmations above this many substeps per dt are not run (sweeps and jaxsync
#: run); such runs keep UNDER_RESOLVED (bounded) or UNDECIDED (blown up) instead of an
#: unconfirmed verdict (docs/status.md).
MAX_CONFIRM_SUBSTEPS = 1024
#: Per-run arrays written to every chunk and to results.nc, with their dtypes (layout:
#: docs/sweeps.md).
RESULT_FIELDS = {
    "status": "uint8", "peak_s_c": "float64", "final_s_c": "float64", "s_c0": "float64",
    "window_max": "float64", "decay_rate": "float64", "ise": "float64",
    "peak_tau": "float64", "final_e": "float64", "peak_e_pair": "float64",
    "t_fail": "float64", "fail_var": "int8", "last_above": "float64", "h_rho": "float64",
    "raw_status": "uint8", "confirmed": "uint8", "substeps": "int32",
    "sat_frac": "float64",
    "ultimate_bound": "float64", "ub_e": "float64", "ub_e_pair": "float64",
    "ub_q_tilde": "float64", "ub_z": "float64", "tail_ratio": "float64",
}

#: CF metadata of every per-run field of RESULT_FIELDS: name -> (units, long_name), units as
#: CF/UDUNITS strings ("1" = dimensionless). A field added to RESULT_FIELDS needs one entry
#: here (tests/test_results_cf.py fails otherwise); the store writes it into results.nc and
#: codes with flags (status, raw_status, fail_var, confirmed) get flag_values/flag_meanings.
#: ||s_c|| (34) mixes rad and rad s-1 ("error-space units", docs/conventions.md): its fields
#: are "1" with that said in the long_name.
RESULT_FIELD_ATTRS = {
    "status": ("1", "run status after rule v2 (docs/status.md)"),
    "peak_s_c": ("1", "peak of ||s_c|| (34) over [0, T] (error-space units)"),
    "final_s_c": ("1", "||s_c|| (34) at T (error-space units)"),
    "s_c0": ("1", "||s_c|| (34) at t = 0 (error-space units)"),
    "window_max": ("1", "max of ||s_c|| (34) over the final verdict window (error-space units)"),
    "decay_rate": ("s-1", "fitted decay rate of ||s_c|| (NaN without a good fit)"),
    "ise": ("rad2 s", "integral over [0, T] of sum_i ||q_i - q_d||^2"),
    "peak_tau": ("N m", "max over robots, joints and time of |tau|"),
    "final_e": ("rad", "max over robots of ||q_i(T) - q_d(T)||"),
    "peak_e_pair": ("rad", "max over robot pairs of sup_t ||q_i - q_j||"),
    "t_fail": ("s", "end of the step where the state blew up (inf if none)"),
    "fail_var": ("1", "first state block that blew up"),
    "last_above": ("s", "last time ||s_c|| exceeded the tolerance"),
    "h_rho": ("1", "RK4 step h times the closed-loop rate estimate rho (accurate <= 0.5)"),
    "raw_status": ("1", "status of the main run before the rule-v2 confirmation"),
    "confirmed": ("1", "whether rule v2 confirmed the run at finer steps (metrics from h1/2)"),
    "substeps": ("1", "RK4 substeps per output step dt of the stored metrics"),
    # the sampled-data loop's metric (docs/sampled.md)
    "sat_frac": ("1", "fraction of the horizon during which the actuator saturated"),
    # the verdict on the physical errors (docs/status.md, verdict metrics)
    "ultimate_bound": ("1", "max over error kinds of the ultimate bound / its tolerance "
                            "(<= 1: within the tolerances)"),
    "ub_e": ("rad", "ultimate bound of the tracking error: sup over the final window of "
                    "max_i ||q_i - q_d||"),
    "ub_e_pair": ("rad", "ultimate bound of the synchronization error: sup over the final "
                         "window of max_{i<j} ||q_i - q_j||"),
    "ub_q_tilde": ("rad", "ultimate bound of the observer position error ||q_i - q_hat_i||"),
    "ub_z": ("rad s-1", "ultimate bound of the velocity-estimate error ||q_dot_i - v_hat_i||"),
    "tail_ratio": ("1", "sup of the normalised error over the final window / over the window "
                        "two before (still-converging test)"),
}

#: CF metadata of the other variables and coordinates of results.nc, radius.nc and
#: threshold.nc (per gain point, per IC, per direction): name -> (units, long_name).
DATASET_VAR_ATTRS = {
    "thm3_margin": ("1", "signed relative margin of Theorem 3 (23)-(25) (> 0: conditions hold)"),
    "thm3_binding": ("1", "Theorem 3 condition attaining the margin"),
    "outside_thm3": ("1", "1 where the Theorem 3 margin is <= 0"),
    "computed": ("1", "1 where the run was computed, 0 where it is missing"),
    "ic": ("1", "initial-condition index c = radius index * count + direction index"),
    "ic_radius": ("1", "error-space radius of the initial condition (nominal units)"),
    "robot": ("1", "robot index"),
    "joint": ("1", "joint index"),
    "e0": ("rad", "initial joint error q_i(0) - q_d(0)"),
    "e_dot0": ("rad s-1", "initial velocity error q_dot_i(0) - q_dot_d(0)"),
    "q_tilde0": ("rad", "initial observer error q_i(0) - q_hat_i(0)"),
    "z0": ("rad s-1", "initial observer error q_dot_i(0) - v_hat_i(0)"),
    # radius.nc
    "direction": ("1", "initial-condition direction index"),
    "quantile": ("1", "quantile level over directions"),
    "critical_radius": ("1", "empirical critical radius (censored: r_max above, 0 below; see "
                             "bisect_status)"),
    "r_lo": ("1", "largest radius seen to converge"),
    "r_hi": ("1", "smallest radius seen to fail (or uncertain); inf when r_max converges"),
    "bisect_status": ("1", "outcome of the bisection"),
    "n_runs": ("1", "simulations made for the element"),
    "n_uncertain": ("1", "uncertain runs counted as failing"),
    "status_at_lo": ("1", "run status at the lower end of the bracket"),
    "status_at_hi": ("1", "run status at the upper end of the bracket"),
    "critical_radius_min": ("1", "min over directions of the critical radius: the empirical "
                                 "ball estimate (an upper estimate of the worst case)"),
    "critical_radius_quantile": ("1", "quantile over directions of the critical radius"),
    "n_censored_above": ("1", "directions still converging at r_max"),
    "n_censored_below": ("1", "directions failing already at r_min"),
    "n_flagged": ("1", "directions where an uncertain run was counted as failing"),
    # threshold.nc (units of the bisected gain: set by the writer from GAIN_AXIS_UNITS)
    "threshold": (None, "smallest gain value that converges (to rtol)"),
    "gain_lo": (None, "largest gain value seen to fail"),
    "gain_hi": (None, "smallest gain value seen to converge"),
    "threshold_status": ("1", "outcome of the threshold bisection"),
    "converged_fraction_lo": ("1", "fraction of ICs CONVERGED at gain_lo"),
    "converged_fraction_hi": ("1", "fraction of ICs CONVERGED at gain_hi"),
    "thm3_threshold": (None, "smallest gain value from which the Theorem 3 margin is positive "
                             "(NaN: none in the searched range)"),
}

#: Units of each sweepable setting (the coordinate of its axis; docs/conventions.md).
GAIN_AXIS_UNITS = {"gains.K_p": "N m rad-1", "gains.K_d": "N m s rad-1", "gains.mu1": "s-1",
                   "gains.mu2": "s-2", "gains.coupling": "1", "gains.scale": "1",
                   "controller.sample_time": "s", "measurement.noise_std": "rad",
                   "actuator.tau_max": "N m", "gains.friction_compensation": "1"}

#: fail_var codes (jaxsync.metrics): the first state block that blew up.
FAIL_VAR_FLAGS = {-1: "none", 0: "q", 1: "q_dot", 2: "q_hat", 3: "v_hat"}
#: thm3_binding codes (the order of jaxsync.bounds.BINDING_NAMES; tests check it).
THM3_BINDING_FLAGS = {0: "K_p_positive", 1: "K_d_positive", 2: "eta0_positive",
                      3: "mu1_above_mu1_star", 4: "mu2_above_mu2_star", 5: "mu2_above_PD_term"}
CONFIRMED_FLAGS = {0: "not_confirmed", 1: "confirmed"}


def flag_attrs(codes) -> dict:
    """CF ``flag_values`` (a list of ints; the writer casts it to the variable's type) and
    ``flag_meanings`` (space-separated words) of ``{code: name}``."""
    items = sorted((int(k), str(v)) for k, v in dict(codes).items())
    for _, name in items:
        if not name or any(c.isspace() for c in name):
            raise ValueError(f"flag meaning {name!r} must be one word")
    return {"flag_values": [k for k, _ in items],
            "flag_meanings": " ".join(v for _, v in items)}


def status_flag_attrs() -> dict:
    """flag_values/flag_meanings of a status variable: every Status code with its name in
    lower case (a new Status appears automatically)."""
    return flag_attrs({int(s): s.name.lower() for s in Status})


#: The colourings ``jaxsync plot --color`` offers (jaxsync.plots.heatmap), the default first.
HEATMAP_COLORS = ("converged_fraction", "median_decay_rate", "critical_radius",
                  "ultimate_bound")
