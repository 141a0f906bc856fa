system: cascade:cascade20
seed: 0
out_dir: pinn_jax/models/cascade20
model: pinn
model_dir: models/cascade20
calibrated: false
plant:
  params: {}
simulate:
  steps: 200
  inputs: walk
  hold: 3
  noise: true
  measured: null
  out: plant_data.csv
train:
  precision: float64
  stiffness_weighting: true
  stiffness_state: start
  dae_residual: reduced
  chunk: 100
  checkpoint_every: 5000
  resume: false
  init_from: null
  fine_tune: false
  devices: 1
  stages:
  - adam
  - gauss_newton
  time_budget_s: null
  target_error: null
  net:
    width: 24
    depth: 3
    activation: tanh
    out_scale: null
    ansatz: exponential
  sampling:
    points: 12800
    t0_fraction: 0.0
    operating_fraction: 1.0
    operating_trajectories: 64
    operating_steps: 100
    operating_hold: 3
    operating_level_fraction: 0.0
    operating_level_hold: 10
    operating_jitter: 0.0
    operating_u_spread: 1.5
    operating_jump_fraction: 0.0
    resample_every: 1000
    bank_solver: kvaerno5
  adam:
    steps: 3000
    batch: 1024
    lr: 0.001
    lr_final: 0.0001
    warmup: 500
  lbfgs:
    steps: 0
    points: 8192
    memory: 20
  gauss_newton:
    steps: 200
    points: 2048
    resample_every: 25
    damping: 0.001
    line_search: 10
    max_params: 6000
    rar_candidates: 0
    self_loop_fraction: 0.0
    self_loop_steps: 50
    gram: float64
    cg_steps: 5
    linalg: matrix_free
    max_jacobian_mb: 1024.0
    matrix_free_steps: 50
    matrix_free_tol: 0.0001
    box_weight: 1.0
    robust_scale: 5.0
    short_step: 0.125
    short_growth: 3.0
  ntk:
    weighting: ntk
    every: 500
    points: 256
    decay: 0.9
  validation:
    samples: 256
    seed: 7919
    adam_every: 5000
    lbfgs_every: 1
    gauss_newton_every: 10
    record: true
  local:
    enabled: false
    width: 24
    depth: 3
    gauss_newton_steps: 200
    operating_fraction: 0.98
    operating_level_fraction: 0.0
    robust_scale: 0.0
    centres: 32
    radius:
    - 2.5
    - 4.0
  data: []
  data_horizon: 1
  data_collocation: 0.85
  data_noise: null
  learn_params: []
  param_bounds: null
  refine_params: true
  calibration: retrain
  calibration_stages:
  - adam
  polish_steps: 100
  polish_share: 0.5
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
  rollout_inputs: walk
  rollout_walk_moves: 2.0
  extrapolation_steps: 90
  figures: true
mpc:
  P: 30
  M: 6
  alpha:
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 400.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.16
  beta:
  - 0.004
  - 0.025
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
  x_min: null
  x_max: null
  state_penalty: 10000.0
  state_penalty_width: 0.001
  mode: converged
  rti_iterations: 4
  rti_damping: 0.1
  rti_tol: 0.05
  jacobian: auto
  rk4_substeps: 10
  guard:
    enabled: true
    tolerance: 0.01
    steps: 0
    fallback: accurate
    hysteresis: 3
closed_loop:
  steps: 120
  setpoint_steps:
  - 0
  - 10
  - 50
  - 90
  setpoint_values:
  - - 0.32
    - 0.2226
    - 0.3736
    - 0.32
  - - 351.79
    - 355.79
    - 344.69
    - 351.79
  tracked:
  - 9
  - 19
  x0: null
  u_prev: null
  measured: null
estimator:
  kind: none
  q: null
  q_dist: null
  r: null
  p0: null
  p0_dist: null
  window: 10
  maxiter: 20
  tol: 1.0e-05
scenarios:
  'n': 16
  randomize: false
  chunk: null
  segments: 3
  steady_samples: 256
  param_spread: null
  plant: checked
  capacity: null
  plant_substeps: 64
  plant_check: 64
  plant_tol: 1.0e-06
tune:
  params:
  - beta
  - offset_filter
  steps: 20
  lr: 0.1
  move_weight: 0.0
  grad_dtype: float64
  train:
    'n': 16
    seed: 0
  heldout:
    'n': 16
    seed: 1000
opcua:
  endpoint: opc.tcp://127.0.0.1:4840/pinn_jax/
  deterministic: false
  time_factor: 1.0
  staleness_s: null
  reject_limit: 3
  cycles: 0
  deadline_s: null
  loops: 1
  duration_s: 0.0
  historian: historian.db
  tags: {}
  allow_insecure: false
  security:
    mode: SignAndEncrypt
    certificate: null
    private_key: null
    server_certificate: null
    users_file: null
    user: null
    password_file: null
    password_env: null
