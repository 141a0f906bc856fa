# Closed-loop MPC: python -m pinn_jax.mpc case=cstr model=pinn seed=0   (model=true: the
# nonlinear model; model=casadi: the CasADi + IPOPT peer NMPC, pip install -e .[peers]).
# MPC settings (table S4) come from conf/case/<name>.yaml.
defaults:
  - app_schema
  - _self_
  - case: cstr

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
  true_integrator: fast   # model=true: fast = Kvaerno5 with 5 fixed steps per sampling step
  pinn_dtype: float32     # PINN predictor dtype inside the MPC (float64: 1.2-1.5x slower, same ISE to 4 digits)
  trust_region: 0.0
  peer_elements: 2        # model=casadi: Radau IIA finite elements per sampling step
  peer_degree: 3          # model=casadi: collocation points per element

hydra:
  run:
    dir: outputs/mpc/${hydra:runtime.choices.case}-${model}-seed${seed}
  job:
    chdir: false
