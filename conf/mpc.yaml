# Closed-loop MPC: python -m pinn_jax.mpc case=cstr model=pinn seed=0   (model=true: the
# nonlinear model).  MPC settings (table S4) come from conf/case/<name>.yaml.
defaults:
  - app_schema
  - _self_
  - case: cstr

seed: 0
model: pinn
model_dir: models/${system}

mpc:
  solver: lbfgsb          # lbfgsb | pgd | gn
  maxiter: 100
  tol: 1.0e-8
  starts: 4               # parallel starts: shifted plan, hold, ramp up, ramp down
  offset_free: false
  true_integrator: fast   # model=true: fast = Kvaerno5 with 5 fixed steps per sampling step
  trust_region: 0.0

hydra:
  run:
    dir: outputs/mpc/${system}-${model}-seed${seed}
  job:
    chdir: false
