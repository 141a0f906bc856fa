# @package _global_
# Case A: non-isothermal CSTR (tables S1, S3, S4).
system: cstr

train:
  # the shipped model's own recipe (Adam, then L-BFGS where it has steps), not the default
  # Gauss-Newton recipe
  stages: [adam, lbfgs]
  precision: float32
  stiffness_weighting: true
  stiffness_state: prediction  # the shipped model's residual weighting
  net:
    width: 64
    depth: 4
    activation: tanh
    ansatz: plain
  sampling:
    points: 12800
    t0_fraction: 0.0
    operating_fraction: 0.8
    operating_level_fraction: 0.0
    resample_every: 1000
  adam:
    steps: 500000
    batch: 1024
    lr: 1.0e-3
    lr_final: 1.0e-6
    warmup: 1000
  lbfgs:
    steps: 1000
    points: 8192
  ntk:
    weighting: ntk
    every: 1000
    points: 256
    decay: 0.9

mpc:
  rk4_substeps: 16       # true_integrator=rk4: smallest count with a 20-step horizon error <= 1e-4 relative
  P: 20
  M: 6
  alpha: [1.0e4, 0.0]
  beta: [1.0, 1.0]

closed_loop:
  steps: 130
  tracked: 0
  # first step of each segment and its CA setpoint): 0.265 for steps 0-9, 0.30 for 10-49, 0.22 for 50-89, 0.265 after
  setpoint_steps: [0, 10, 50, 90]
  setpoint_values: [0.265, 0.30, 0.22, 0.265]
