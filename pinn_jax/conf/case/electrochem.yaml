# @package _global_
# Case B: thin-film nickel hydroxide electrode, index-1 DAE (tables S2, S3, S4).
system: electrochem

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
    points: 10000
    t0_fraction: 0.1
    operating_fraction: 0.5
    operating_level_fraction: 0.5
    resample_every: 1000
  adam:
    steps: 150000
    batch: 1024
    lr: 1.0e-3
    lr_final: 1.0e-6
    warmup: 1000
  lbfgs:
    steps: 0
    points: 8192
  ntk:
    weighting: ntk
    every: 1000
    points: 256
    decay: 0.9

mpc:
  rk4_substeps: 2       # true_integrator=rk4: smallest count with a 20-step horizon error <= 1e-4 relative
  P: 7
  M: 3
  alpha: [1.0e4, 0.0]
  beta: [0.05]

closed_loop:
  steps: 50
  tracked: 0
  # first step of each segment and its y1 setpoint): 0.90 for steps 0-19, 0.93 for 20-34, 0.89 for 35-49
  setpoint_steps: [0, 20, 35]
  setpoint_values: [0.90, 0.93, 0.89]
