# Coupling gain K12 = K21 x mu2 with an imperfect model, so the coupling matters ("Where coupling
# matters" in docs/equations.md#error-dynamics-and-what-follows-from-them): with identical robots
# and an exact model the errors converge for every coupling and the printed bounds do not depend on
# it. Here the controller's model has 0.9 x the true masses and the robots get DIFFERENT bounded
# torque disturbances, which bias the observer (q_tilde ~ M^-1 d / mu2, z ~ mu1 q_tilde): the loop
# no longer converges to zero, and the synchronisation error e12 settles at a level the coupling
# attenuates (~1/(1 + 2k)) only when K_d mu1 / (mu2 M_m) << 1, i.e. at large mu2. The initial errors
# are tiny (radius 0.01), so peak_e_pair = sup_t |q_1 - q_2| is the disturbance-driven
# synchronisation error measured in the same section (sup|e12| for K = 0 / 1 / 10), not an initial
# transient. Every run is BOUNDED (no convergence to zero: a practical-synchronisation study), so
# the default converged-fraction heatmap is empty; draw
#   jaxsync.plots.heatmap(ds, stem, "coupling", "mu2", color="peak_e_pair")   (min over ICs)
# or compare final_e (tracking, not attenuated by coupling) with peak_e_pair (attenuated).
#   jaxsync sweep sweeps/coupling_mu2.yaml -o runs/coupling_mu2
name: coupling_mu2
description: two Pelicans, (coupling, mu2) map with mass mismatch 0.9 and robot-dependent disturbances, tiny ICs
base: ../configs/pelican_pair.yaml
set:
  simulation.T: 8.0
  simulation.dt: 1.0e-3
  robots.friction: null
  model.mass_scale: 0.9
  disturbance.d0: [[0.5, 0.2], [-0.3, 0.1]]      # constant part, differs per robot [N m]
  disturbance.amp: [[0.3, 0.1], [0.0, 0.0]]      # plus a sinusoid on robot 1 only
  disturbance.omega: [[2.0, 2.0], [0.0, 0.0]]
axes:
  gains.coupling: {list: [0.0, 0.3, 1.0, 3.0, 10.0, 30.0]}
  gains.mu2: {geomspace: [300, 1.0e5, 12]}
combine: grid
initial:
  family: full
  radii: [0.01]
  count: 4
  seed: 0
  scale: {e: 1.0, e_dot: 1.0, q_tilde: 1.0, z: 1.0}
verdict: {tol_abs: 1.0e-3, tol_rel: 1.0e-3, window: 1.0}
thm3: {variant: printed, eta0: null}
engine: {chunk_size: 256, substeps: auto}
