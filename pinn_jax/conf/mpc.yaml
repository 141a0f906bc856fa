# Closed-loop MPC: python -m pinn_jax.mpc case=cstr model=pinn seed=0   (model=true: the
# nonlinear model; model=casadi: the CasADi + IPOPT peer NMPC, pip install -e .[peers];
# model=casadi_pinn: the same IPOPT NMPC on the PINN).
# MPC settings (table S4) come from conf/case/<name>.yaml.
defaults:
  - app_schema
  - _self_
  - case: cstr
  - limits: null          # limits=NAME: state limits from limits/NAME.yaml (limits=cstr: T <= 400 K)

seed: 0
model: pinn
model_dir: models/${system}

mpc:
  solver: gn              # gn (projected Gauss-Newton, fastest here) | lbfgsb | pgd (jaxopt)
  maxiter: 100
  tol: 1.0e-3            # projected-gradient tolerance on J (decisions scaled to [-1, 1])
  starts: 7               # screened: shifted plan, hold, ramp to the box centre, ramps up/down, mixed ramps
  polish: 3               # optimised in parallel: shifted plan, hold, centre ramp (escapes corner optima)
  multistart: on_bounds   # on_bounds: the other starts only when the warm solution touches an input
                          # bound or fails (where the corner optima lie); always: every step
  offset_free: true       # output-disturbance estimate (measured - predicted) carried over the horizon
  offset_filter: 0.1      # its first-order filter gain per step (1: the last innovation, unfiltered)
  true_integrator: fast   # model=true: fast = Kvaerno5 with 5 fixed steps per sampling step;
                          # accurate = adaptive Dopri8 (rtol 1e-10); stiff = adaptive Kvaerno5 (rtol
                          # 1e-8); rk4 = explicit RK4, rk4_substeps steps
  rk4_substeps: 10        # per sampling step (the case files set the number that meets 1e-4 over the horizon)
  mode: converged         # converged: solve to tol every step | rti: real-time iteration
  rti_iterations: 4       # rti: at most this many damped Gauss-Newton steps per sample, from the shifted
                          # plan and prediction (1: classic RTI)
  rti_tol: 0.05           # rti: a further step only while the last moved a decision (in [-1, 1]) by more
  rti_damping: 0.1        # rti: Levenberg-Marquardt damping (relative to the diagonal of J^T J)
  jacobian: auto          # the predictor's derivative in the gn solver and rti: reverse (each node's
                          # full Jacobian, nx cotangents) | forward (M nu + 1 tangents along the
                          # horizon) | auto (forward when M nu + 1 < nx: the large plants)
  x_min: null             # state limits, one entry per state, null for none (or from limits=NAME)
  x_max: null
  state_penalty: 1.0e4    # exact (L1 + quadratic) penalty weight on the predicted excess over the limits,
                          # the excess in fractions of the state's range; 0: limits reported, not enforced
  state_penalty_width: 1.0e-3  # width of the penalty's quadratic part, fraction of the state's range
  pinn_dtype: float32     # PINN predictor dtype inside the MPC (float64: 1.2-1.5x slower, same ISE to 4 digits)
  trust_region: 0.0
  peer_elements: 2        # model=casadi: Radau IIA finite elements per sampling step
  peer_degree: 3          # model=casadi: collocation points per element
  guard:                  # model=pinn: each plan's error bound (pinn_jax.certify) checked every sample
    enabled: true
    tolerance: 0.01       # largest admissible bound, fraction of each state's range (or one per state)
    steps: 0              # horizon steps checked (0: all P)
    fallback: accurate    # above tolerance the sample is solved on this error-controlled true model:
                          # accurate (adaptive Dopri8, rtol 1e-10) | stiff (adaptive Kvaerno5, rtol 1e-8)
    hysteresis: 3         # samples under tolerance after a trigger before the PINN is used again

closed_loop:
  measured: null          # measured state indices (null: every state); a partial list needs an estimator,
                          # e.g. closed_loop.measured=[1] estimator.kind=ekf (CSTR: T measured, CA estimated)

estimator:
  kind: none              # none: the MPC starts from the measurement | ekf | mhe, on the controller's predictor
  q: null                 # process-noise std per sampling step, one per differential state (null: 1e-3 of the range)
  q_dist: null            # random-walk std of the output disturbance of each measured state (null: 1e-2 noise std);
                          # the disturbances are estimated when mpc.offset_free=true
  r: null                 # measurement-noise std per measured state (null: the system's noise_std)
  p0: null                # initial std per differential state (null: 10 noise std)
  p0_dist: null           # initial std per disturbance (null: 1 noise std)
  window: 10              # mhe: samples in the moving window (arrival cost from the EKF)
  maxiter: 20             # mhe: projected Gauss-Newton iterations per update, at most
  tol: 1.0e-5             # mhe: stop when the projected gradient or a step is below (states scaled to [-1, 1])

hydra:
  run:
    dir: outputs/mpc/${hydra:runtime.choices.case}-${model}-seed${seed}
  job:
    chdir: false
