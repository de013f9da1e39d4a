# Differentiable gain optimisation (docs/optimize.md) for two Pelicans on a realistic loop: a
# 1 kHz digital controller with a forward-Euler observer, noisy and quantized encoders, the
# plant's tanh friction ON and compensated (47), torque limits (the loop of
# sweeps/noise_band.yaml).
#
# ASSUMPTIONS (none of these come from the paper, whose CFT robot and gains are unpublished):
#  - the loop: K_p = 30, K_d = 5 start gains, encoder 65536 counts/rev, sigma = 5e-5 rad of
#    noise, |tau| <= 50 N m (joint 1) and 15 N m (joint 2), the illustrative friction of
#    configs/pelican_pair.yaml (as sweeps/noise_band.yaml);
#  - the start observer gains mu1 = 400, mu2 = 3e5: inside the printed Theorem 3 region with the
#    best eta0 (signed margin +0.15, `jaxsync bounds`), so the certified phase has a
#    certified start; forward Euler at 1 kHz is stable up to mu2 < mu1 / Ts (docs/sampled.md);
#  - the objective: tracking and synchronisation ISE plus a small torque-effort price
#    (1e-4 rad^2 per N^2 m^2), over a 1.5 s horizon: higher K_p, K_d buy faster error decay
#    at the cost of torque, and high observer gains amplify the encoder noise, so the optimum is
#    inside the box;
#  - the boxes of the free gains, the batch (4 realistic ICs of radius 0.2, 1 noise run each),
#    adam with learning rate 0.3 (cosine decay to 0.03) for 40 steps, 8 held-out ICs.
name: optimize_pelican
description: K_p, K_d, mu1, mu2 of two Pelicans at 1 kHz with noise, quantization, friction + (47), torque limits
base: pelican_pair.yaml
set:
  controller.sample_time: 0.001
  controller.observer_discretization: euler
  simulation.dt: 0.002
  simulation.T: 3.0
  gains.K_p: 30.0
  gains.K_d: 5.0
  gains.mu1: 400.0
  gains.mu2: 3.0e+5
  measurement.noise_std: 5.0e-5
  measurement.encoder_counts: 65536
  actuator.tau_max: [[50.0, 15.0], [50.0, 15.0]]
initial:
  family: realistic
  radii: [0.2]
  seed: 0
optimize:
  T: 1.5
  free:
    K_p: {lo: 1.0, hi: 1000.0}
    K_d: {lo: 0.1, hi: 100.0}
    mu1: {lo: 5.0, hi: 1000.0}
    mu2: {lo: 10.0, hi: 5.0e+5}
  weights: {ise_e: 1.0, ise_pair: 1.0, effort: 1.0e-4}
  batch: {ics: 4, noise_runs: 1}
  optimizer: adam
  learning_rate: 0.3
  schedule: cosine
  final_lr_fraction: 0.1
  steps: 40
  gradient: auto
  max_bad_steps: 5
  certified: {enabled: true, variant: printed, eta0: null}
  validation: {ics: 8, seed: 1}
  random_search: true
  seed: 0
