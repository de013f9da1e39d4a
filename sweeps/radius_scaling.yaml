# Semi-global check (step 6 of docs/sweeps.md#an-honest-procedure-for-empirical-regions; gap 3 of
# docs/bounds.md#gaps-in-the-proof-sketch): the empirical critical radius r_c per direction against
# a JOINT scale factor s of (K_d, mu1, mu2). Theorem 3 predicts a region that grows only when K_d,
# mu1 and mu2 grow together (lambda_m(M_v) saturates in mu2 alone), so the axis is gains.scale:
# effective K_d = s * 1, mu1 = s * 50.25, mu2 = s * 6700 (the base gains satisfy Theorem 3's printed
# bounds at s = 1; the per-gain thm3_margin in radius.nc says where they hold along the path).
# K_p = 10 and the coupling (1, all-to-all) stay fixed.
#
# Run with the bisection driver (not `jaxsync sweep`, which runs the radii as a grid):
#   jaxsync radius sweeps/radius_scaling.yaml -o OUT --r-max 64 --rtol 0.03
# -> OUT/radius.nc and OUT/figures/radius_scaling.{png,pdf} (min_d r_c and 10/50/90 % quantiles
# over the 8 directions vs s). initial.radii only seed the bracket [4, 8]; r_max = 64 caps the
# search EXPLICITLY (pass --r-max 64; it is also the driver's default).
#
# READ THE RESULT AS A TREND, NOT A REGION: the plant has no torque or velocity saturation, so radii
# of tens of (rad, rad/s) units are physically meaningless, and high observer gains INCREASE the
# peaking transient (docs/sweeps.md#things-that-go-wrong, items 21-22, and the demo in
# docs/sweeps.md#an-honest-procedure-for-empirical-regions: |q_dot| ~ 1e3 rad/s at r ~ 17 for the
# bound-satisfying gains). At these radii the horizon matters more than the gains: runs still
# decaying at T are UNDECIDED, counted as failing and flagged (bisect_status + 16), so a flagged r_c
# is a lower estimate. Frictionless plant, as in sweeps/quickstart.yaml (the base's tanh friction
# makes fixed-step RK4 stiff). T = 15 s, not 6: the s-mode rate is ~1.36 K_d 1/s (0.68 at s = 0.5),
# and with T = 6 s the s = 0.5 point "failed" at r ~ 0.004 only because it had not decayed by 1e-3
# yet (a horizon artefact, not a region).
#
# Results (2 CPU cores, 8 directions, rtol 0.03):
#  - r_max = 64 (2.2 min): every direction converges at r = 64 for s >= 1 (all censored);
#    s = 0.5: min r_c = 62, the other 7 directions >= 64.
#  - r_max = 1024 (3 min, exploratory, physically meaningless radii): min_d r_c = 62, 102, 200,
#    191, 147 at s = 0.5, 1, 2, 4, 8, but 37 of 40 elements are flagged and the smallest failing
#    run is mostly INTEGRATOR_UNSTABLE / UNDECIDED: beyond ~60 the radius is set by peaking and
#    the RK4 step (the same gains gave 102 at 2 substeps and 127 at 4), not by the dynamics.
#  - NOTE the linear path s (K_d, mu1, mu2) leaves Theorem 3's (printed) region for s >= 2
#    (thm3_margin 0.48, 0.003, -0.41, -0.68, -0.83): mu2* grows faster than mu1 K_d. A path that
#    stays inside it for s >= 1 needs mu2 ~ s^2.5 (margins -0.001, 0.003, 0.08, 0.21, 0.35):
#      jaxsync radius sweeps/radius_scaling.yaml -o OUT combine=zip \
#        "axes.gains.mu2={list: [2368.8, 6700, 18950.5, 53600, 151603.7]}" --r-max 1024
#    (6 min) gave min_d r_c = 301 (3 censored), 127, 102, 71, 12.5: the region SHRINKS as the
#    observer gains outgrow K_d (more peaking; at s = 8 every failing run is UNDER_RESOLVED).
name: radius_scaling
description: two Pelicans, critical radius per direction vs joint (K_d, mu1, mu2) scale
base: ../configs/pelican_pair.yaml
set:
  simulation.T: 15.0   # >= 10 / rho_lin at scale 0.5 (s-mode rate ~0.68 1/s; docs/sweeps.md step 1)
  simulation.dt: 2.0e-3
  robots.friction: null
axes:
  gains.scale: {geomspace: [0.5, 8, 5]}
combine: grid
initial:
  family: full
  radii: [4.0, 8.0]     # initial bracket only (the driver bisects per direction)
  count: 8
  seed: 0
  scale: {e: 1.0, e_dot: 1.0, q_tilde: 1.0, z: 1.0}
verdict: {tol_abs: 1.0e-3, tol_rel: 1.0e-3, window: 1.0}
thm3: {variant: printed, eta0: null}
engine: {chunk_size: 256, substeps: auto}
