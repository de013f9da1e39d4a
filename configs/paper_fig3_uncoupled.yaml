# The paper's Section VII / Fig. 3 comparison, reproduced IN KIND: two robots, the uncoupled
# tracking controller K12 = K21 = 0 (this file) against mutual synchronisation K12 = K21 = 100
# (configs/paper_fig3_coupled.yaml). The two files are identical except name, description and
# gains.coupling (tests/test_paper_fig3.py checks this): edit both together.
# Run both and draw the figure with `python -m jaxsync.paper_fig3 OUT_DIR`.
#
# Printed in the paper: only the controller (47) with (14)/(19) and K12 = K21 = 100 vs 0.
# Everything else below is an ASSUMPTION by jaxsync (docs/equations.md#sources-and-missing-data;
# docs/sweeps.md#things-that-go-wrong, item 20); the CFT transposer's model, friction, gains,
# trajectory, initial values and disturbances are not public, so nothing here is, or may be
# presented as, the CFT experiment:
#  - robot model: two identical Pelican 2-DOF arms, book Table 5.1
#    (docs/conventions.md#robot-families), frictionless (the book model; with no plant friction
#    the compensation term f(v_hat) of (47) is zero);
#  - model mismatch: the controller's and observer's model has all inertial parameters (m1, m2,
#    I1, I2) x 0.9, i.e. 10 % underestimated, the same on both robots (model.mass_scale);
#  - disturbance: an unmodelled, ROBOT-DEPENDENT joint torque d_i(t) = d0 + amp sin(omega t +
#    phase) [N m], different offset, amplitude and phase on each robot (below). Coupling can only
#    matter under such a disturbance/mismatch: for identical, exactly modelled robots the error
#    transient does not depend on K (docs/equations.md#error-dynamics-and-what-follows-from-them,
#    "Coupling does not change the nominal transient"; docs/sweeps.md#things-that-go-wrong, item 7);
#  - gains: K_p = 10, K_d = 1 (the setting of "Where coupling matters" in
#    docs/equations.md#error-dynamics-and-what-follows-from-them) and a high-gain observer
#    mu1 = 200, mu2 = 4e5, so that the observer bias an unmodelled torque causes
#    (q_tilde ~ M^-1 d / mu2, z ~ mu1 q_tilde, injected by -K_d s_hat_dot and NOT attenuated by
#    M_c^-1) stays small: K_d mu1 / (mu2 M_m) = 200 / (4e5 x 0.014757) = 0.034 << 1 (same
#    section). With mu2 = 4e4 joint 2's e_12 is attenuated only ~4x instead of ~25x;
#  - trajectory: the Pelican benchmark q_d (docs/conventions.md#desired-trajectories,
#    a = (2.0, 1.8) unverified);
#  - initial errors: those of docs/bounds.md#worked-example-two-pelicans, observer started at
#    the measured position with zero velocity estimate.
# With K = 100, s = M_c e is ~200x e (docs/sweeps.md#things-that-go-wrong, item 8); torques stay
# moderate here because the algebraic loop (Lemma 2) cancels the coupling terms up to the 10 % mass
# error; the summary's peak_torque reports them. substeps: auto keeps h rho <= 0.5 (RK4's accuracy
# regime).
name: paper_fig3_uncoupled
description: Fig. 3 in kind, uncoupled K12 = K21 = 0 (Pelican pair, assumed mismatch/disturbance)
robots:
  family: pelican
  count: 2
model:
  mass_scale: 0.9          # ASSUMED 10 % inertia underestimate, both robots
  friction_scale: 1.0
trajectory:
  kind: pelican_benchmark
  a: [2.0, 1.8]
coupling:
  topology: all_to_all
gains:
  K_p: 10.0
  K_d: 1.0
  mu1: 200.0
  mu2: 4.0e5
  coupling: 0.0            # K12 = K21 = 0 (the paper's uncoupled tracking case)
  friction_compensation: true
controller:
  type: observer
disturbance:               # ASSUMED robot-dependent torques [N m]; rows = robots, columns = joints
  d0: [[0.4, 0.1], [-0.2, -0.05]]
  amp: [[1.0, 0.3], [0.6, 0.2]]
  omega: [[2.0, 3.0], [2.0, 3.0]]
  phase: [[0.0, 0.0], [1.5708, 2.0]]
initial:
  e0: [[0.3, -0.2], [-0.2, 0.4]]
  e_dot0: 0.0
  observer: measured
simulation:
  T: 10.0
  dt: 1.0e-3
  substeps: auto
  record_every: 10
verdict:
  tol_abs: 1.0e-3
  tol_rel: 1.0e-3
  window: 1.0
