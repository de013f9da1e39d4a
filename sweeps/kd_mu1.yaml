# K_d x mu1 at fixed mu2 = 6700 (and K_p = 10): the worked example of docs/bounds.md observes mu1* ~
# (K_d / 4) / M_m and mu2* growing ~ mu1 K_d / (2 M_m), i.e. the bound couples K_d and mu1 (the M12
# ~ -K_d/2 cross term of (39)). This map shows that coupling twice: the Theorem 3 zero contour bends
# (a larger K_d needs a larger mu1 AND, at fixed mu2, eventually leaves the bound's region), and the
# simulated converged fraction / decay rate (the s-mode rate ~1.36 K_d grows with K_d while the
# heavy mode is underdamped, K_d < ~3.8, then falls back to ~K_p / K_d, and the fixed observer, mu2
# = 6700, becomes the bottleneck). 8 full-state ICs at radius 0.5; 12 x 16 x 8 = 1536 runs.
#   jaxsync sweep sweeps/kd_mu1.yaml -o runs/kd_mu1
name: kd_mu1
description: two Pelicans, (K_d, mu1) map at mu2 = 6700 vs Theorem 3, 8 full-state ICs at radius 0.5
base: ../configs/pelican_pair.yaml
set:
  simulation.T: 12.0   # the s-mode rate ~1.36 K_d 1/s is 0.68 at K_d = 0.5: T >= 10 / rho_lin
  simulation.dt: 2.0e-3
  robots.friction: null
  gains.mu2: 6700.0
axes:
  gains.K_d: {geomspace: [0.5, 8, 12]}
  gains.mu1: {geomspace: [5, 500, 16]}
combine: grid
initial:
  family: full
  radii: [0.5]
  count: 8
  seed: 0
  scale: {e: 1.0, e_dot: 1.0, q_tilde: 1.0, z: 1.0}
verdict: {tol_abs: 1.0e-3, tol_rel: 1.0e-3, window: 1.0}
thm3: {variant: printed, eta0: null}
engine: {chunk_size: 256, substeps: auto}
