# @package _global_
# 4 cooled exothermic CSTRs in series (8 states: CA1..CA4, T1..T4), a user plant:
#   PYTHONPATH=examples/cascade python -m pinn_jax.train --config-dir examples/cascade case=cascade8
#   PYTHONPATH=examples/cascade python -m pinn_jax.mpc --config-dir examples/cascade case=cascade8
system: cascade:cascade8
model_dir: models/cascade8

# no train: section: the cascade trains on the default recipe (pinn_jax.training.TrainSettings)

mpc:
  P: 30                 # 3 min: about three passes of the feed through the cascade
  M: 6
  # the outlet concentration (index 3, mol/L) and temperature (index 7, K): an error of
  # 0.05 mol/L weighs as one of 2.5 K
  alpha: [0, 0, 0, 400.0, 0, 0, 0, 0.16]
  beta: [0.004, 0.025]  # a move of 5 L/min weighs as one of 2 K

closed_loop:
  steps: 120
  tracked: [3, 7]
  # segments start at steps 0, 10, 50, 90: the steady outlets at (q, Tc) = (100, 330), (90, 335),
  # (95, 325), (100, 330)
  setpoint_steps: [0, 10, 50, 90]
  setpoint_values:
    - [0.3634, 0.2742, 0.4142, 0.3634]
    - [350.29, 354.42, 343.76, 350.29]
