# Quick observer-gain map for two Pelicans: 16 x 16 (mu1, mu2) gain sets x 8 initial conditions
# (2048 runs, 6 s each at dt = 2 ms). Frictionless plant: the base's illustrative tanh friction
# (w1 = 50) makes fixed-step RK4 stiff (many substeps); friction_compensation then adds nothing.
name: quickstart
description: two Pelicans, (mu1, mu2) observer-gain map, 8 random full-state ICs at radius 0.5
base: ../configs/pelican_pair.yaml
set:
  simulation.T: 6.0
  simulation.dt: 2.0e-3
  robots.friction: null        # the Pelican family default: frictionless
axes:
  gains.mu1: {geomspace: [5, 500, 16]}
  gains.mu2: {geomspace: [50, 5.0e4, 16]}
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
