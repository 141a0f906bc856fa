system: electrochem
seed: 0
out_dir: models/electrochem
model: pinn
model_dir: models/electrochem
train:
  precision: float32
  stiffness_weighting: true
  dae_residual: reduced
  chunk: 100
  checkpoint_every: 5000
  resume: false
  init_from: null
  fine_tune: false
  net:
    width: 64
    depth: 4
    activation: tanh
    out_scale: null
    ansatz: plain
  sampling:
    points: 10000
    t0_fraction: 0.1
    operating_fraction: 0.5
    operating_trajectories: 64
    operating_steps: 100
    operating_hold: 3
    operating_level_fraction: 0.5
    operating_level_hold: 10
    operating_jitter: 0.02
    operating_u_spread: 1.5
    operating_jump_fraction: 0.0
    resample_every: 1000
  adam:
    steps: 150000
    batch: 1024
    lr: 0.001
    lr_final: 1.0e-06
    warmup: 1000
  lbfgs:
    steps: 0
    points: 8192
    memory: 20
  ntk:
    weighting: ntk
    every: 1000
    points: 256
    decay: 0.9
eval:
  seed: 20231
  box_samples: 1000
  near_trajectories: 20
  near_steps: 50
  near_samples: 1000
  near_hold: 3
  rollouts: 20
  rollout_steps: 90
  rollout_hold: 10
  extrapolation_steps: 90
  figures: true
mpc:
  P: 7
  M: 3
  alpha:
  - 10000.0
  - 0.0
  beta:
  - 0.05
  solver: gn
  maxiter: 100
  tol: 0.001
  starts: 7
  polish: 3
  offset_free: true
  offset_filter: 0.1
  true_integrator: fast
  pinn_dtype: float32
  trust_region: 0.0
  multistart: on_bounds
  peer_elements: 2
  peer_degree: 3
closed_loop:
  steps: 50
  setpoint_steps:
  - 0
  - 20
  - 35
  setpoint_values:
  - 0.9
  - 0.93
  - 0.89
  tracked: 0
  x0: null
  u_prev: null
