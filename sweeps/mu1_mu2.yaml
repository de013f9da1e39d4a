# The main observer-gain map (docs/bounds.md#the-conditions-23-25 and
# docs/bounds.md#worked-example-two-pelicans): mu1 x mu2 at fixed K_p = 10, K_d = 1 (and coupling 1,
# all-to-all), 8 random full-state initial errors at radius 0.5, against the Theorem 3 bound: the
# heatmap draws thm3_margin's zero contour (printed variant, best eta0) and mu1* of (43). It shows
# how conservative the bound is: at 24 x 24, 98 % of the runs converge although Theorem 3 fails at
# 375 of the 576 gain points (the worked example of docs/bounds.md: even mu1 = 5, mu2 = 20
# converge); the non-converging (BOUNDED) runs sit at mu1 <~ 7 (every mu2) and at mu2 ~ 50 with mu1
# ~ 100-600, none diverged; fixed-step RK4 limits at high gains are checked by rule v2 (mu1 >~ 1500
# gets 6 and 12 substeps; those confirmations dominate the cost). 16 x 16 x 8 = 2048 runs: ~3 min on
# 2 idle CPU cores (measured 3.1 min user CPU, 5.6 min wall on a loaded host); 24 x 24 took 6 min
# wall (axes.gains.mu1.geomspace=[5,2000,24] ...). Frictionless plant (see sweeps/quickstart.yaml);
# dt = 1 ms for the stiff corner (mu1 = 2000: observer rate ~ 2e3 1/s, so substeps = auto picks
# several RK4 steps per dt).
#   jaxsync sweep sweeps/mu1_mu2.yaml -o runs/mu1_mu2
# Critical-radius version of the same map (min over directions, slower):
#   jaxsync radius sweeps/mu1_mu2.yaml -o OUT axes.gains.mu1.geomspace=[5,2000,8] \
#       axes.gains.mu2.geomspace=[50,1e6,8]
name: mu1_mu2
description: two Pelicans, (mu1, mu2) observer-gain map vs Theorem 3, 8 full-state ICs at radius 0.5
base: ../configs/pelican_pair.yaml
set:
  simulation.T: 6.0
  simulation.dt: 1.0e-3
  robots.friction: null
axes:
  gains.mu1: {geomspace: [5, 2000, 16]}
  gains.mu2: {geomspace: [50, 1.0e6, 16]}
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
