# Two Pelican arms (Kelly, Santibanez & Loria 2005, Table 5.1; docs/conventions.md#robot-families)
# synchronised with the observer-based controller (14)-(16), (19) and friction compensation (47).
#
# ASSUMPTIONS (not from the paper, whose experiment used a CFT transposer with unpublished
# parameters and gains):
#  - plant friction: the values often quoted for the CICESE arm (Reyes & Kelly 2001), marked
#    unverified (docs/conventions.md#robot-families); used only as illustrative data;
#  - gains: K_p = 10, K_d = 1 and (mu1, mu2) = (50.25, 6700), which satisfy the printed
#    Theorem 3 bounds (43)/(44) with eta0 = 0.187 (docs/bounds.md#worked-example-two-pelicans);
#  - initial errors: those of the same worked example, with velocity-estimate errors so the
#    observer has work to do (docs/sweeps.md#things-that-go-wrong, item 6).
name: pelican_pair
description: two Pelicans, observer-based, friction compensated (docs/bounds.md's worked example)
robots:
  family: pelican
  count: 2
  friction:            # illustrative, unverified (docs/conventions.md); B_f2 = 0: Coulomb + viscous
    B_v: [2.288, 0.175]
    B_f1: [7.17, 1.734]
    w1: [50.0, 50.0]
    B_f2: [0.0, 0.0]
    w2: [1.0, 1.0]
trajectory:
  kind: pelican_benchmark   # q_d = (b + c sin(omega t)) (1 - exp(-a t^3)); a is unverified
  a: [2.0, 1.8]
coupling:
  topology: all_to_all
gains:
  K_p: 10.0
  K_d: 1.0
  mu1: 50.25
  mu2: 6700.0
  coupling: 1.0
  friction_compensation: true
controller:
  type: observer
initial:
  e0: [[0.3, -0.2], [-0.2, 0.4]]
  e_dot0: 0.0
  observer: explicit
  q_tilde0: 0.0
  z0: [[2.0, -2.0], [-1.0, 1.5]]
simulation:
  T: 10.0
  dt: 1.0e-3
  substeps: auto
  record_every: 10
verdict:
  tol_abs: 1.0e-3
  tol_rel: 1.0e-3
  window: 1.0
