# Gradient-based MPC tuning: python -m pinn_jax.tune case=cstr model=pinn tune.params=[beta,offset_filter]
# (everything of scenarios.yaml and mpc.yaml applies: scenarios.randomize, scenarios.param_spread, ...)
defaults:
  - scenarios
  - _self_

mpc:
  true_integrator: rk4    # the held-out true-model MPC: explicit RK4 with the case's rk4_substeps

scenarios:
  plant: rk4              # the differentiated plant must take fixed steps: rk4 (mpc.rk4_substeps) | fast

tune:
  params: [beta, offset_filter]   # any of alpha, beta, offset_filter
  steps: 20               # Adam steps (each one gradient of the mean closed-loop cost)
  lr: 0.1                 # Adam learning rate on log(alpha), log(beta), logit(offset_filter)
  move_weight: 0.0        # closed-loop cost per scenario: ISE + move_weight * sum((du / du_max)^2)
  grad_dtype: float64     # PINN dtype in the differentiated loop (the held-out runs use mpc.pinn_dtype)
  train:
    n: 16                 # training scenarios
    seed: 0               # randomize=false: noise seeds seed .. seed + n - 1; true: the draw's seed
  heldout:
    n: 16                 # held-out scenarios, disjoint from the training ones
    seed: 1000

hydra:
  run:
    dir: outputs/tune/${hydra:runtime.choices.case}-${model}-seed${tune.train.seed}
  job:
    chdir: false
