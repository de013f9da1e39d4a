# Two 4-DOF robots standing in for the paper's Philips CFT transposers (Section VII).
#
# ASSUMPTIONS: the CFT robot's dynamic model, friction and the experiment's gains, trajectory and
# sampling time are NOT public (docs/equations.md#sources-and-missing-data;
# docs/sweeps.md#things-that-go-wrong, item 20). The plant here is jaxsync's own 4-DOF stand-in
# (jaxsync/robots/cft_standin.py documents every value and why), with its illustrative friction of
# the paper's form (3). Only K12 = K21 = 100 / 0 are printed in the paper; see
# configs/paper_fig3*.yaml for that comparison.
name: cft_standin_pair
description: two CFT stand-ins (assumed parameters), observer-based, friction compensated
robots:
  family: cft_standin
  count: 2
  # friction omitted: the stand-in's documented default friction (an assumption) is used
trajectory:
  kind: sinusoids     # q_d = offset + amp sin(freq t + phase), one sinusoid per joint
  offset: [0.0, 0.6, -0.9, 0.3]
  amp: [[0.5], [0.3], [0.4], [0.3]]
  freq: [[1.0], [1.5], [2.0], [2.5]]
  phase: [[0.0], [0.5], [1.0], [1.5]]
coupling:
  topology: all_to_all
gains:
  K_p: 20.0
  K_d: 4.0
  mu1: 60.0
  mu2: 3000.0
  coupling: 1.0
  friction_compensation: true
controller:
  type: observer
initial:
  e0: [[0.2, -0.1, 0.15, -0.2], [-0.1, 0.2, -0.15, 0.1]]
  observer: explicit
  z0: [[1.0, -1.0, 0.5, -0.5], [-0.5, 0.5, -1.0, 1.0]]
simulation:
  T: 10.0
  dt: 1.0e-3
  substeps: auto
  record_every: 10
