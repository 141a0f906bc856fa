# @package _global_
# 5 cooled exothermic CSTRs in series (10 states: CA1..CA5, T1..T5), a user plant:
#   PYTHONPATH=examples/cascade python -m pinn_jax.train --config-dir examples/cascade case=cascade10
#   PYTHONPATH=examples/cascade python -m pinn_jax.mpc --config-dir examples/cascade case=cascade10
system: cascade:cascade10
model_dir: models/cascade10

# no train: section: the cascade trains on the default recipe (pinn_jax.training.TrainSettings)

mpc:
  P: 30                 # 3 min: about three passes of the feed through the cascade
  M: 6
  # the outlet concentration (index 4, mol/L) and temperature (index 9, K): an error of
  # 0.05 mol/L weighs as one of 2.5 K
  alpha: [0, 0, 0, 0, 400.0, 0, 0, 0, 0, 0.16]
  beta: [0.004, 0.025]  # a move of 5 L/min weighs as one of 2 K

closed_loop:
  steps: 120
  tracked: [4, 9]
  # segments start at steps 0, 10, 50, 90: the steady outlets at (q, Tc) = (100, 330), (90, 335),
  # (95, 325), (100, 330)
  setpoint_steps: [0, 10, 50, 90]
  setpoint_values:
    - [0.3497, 0.2581, 0.4015, 0.3497]
    - [350.73, 354.82, 344.03, 350.73]
