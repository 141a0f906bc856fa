# @package _global_
# Skogestad's distillation column A in the LV configuration (41 stages, 82 states: the logit
# compositions s1..s41 of the light component, bottom to top, then the holdups M1..M41), a
# user plant outside pinn_jax:
#   PYTHONPATH=examples/column python -m pinn_jax.mpc --config-dir examples/column case=column model=true
#   PYTHONPATH=examples/column python -m pinn_jax.train --config-dir examples/column case=column
system: column:make
model_dir: models/column

# no train: section: the column trains on the default recipe (pinn_jax.training.TrainSettings)

mpc:
  # the true model's MPC on explicit RK4 (0.45-0.65 s per 1-2 iteration step on one core, against
  # 2.0 s on the default Kvaerno5), 16 steps per 1-min sample.  RK4 is unstable below 14
  # (the composition modes reach -33 /min at nominal, -41 /min at the input bounds), 14 fails
  # at the input bounds, 15 is marginal there (1.5e-5); 16 keeps a 20-step error of 2.8e-6 of
  # the box range (2.4e-6 relative where |s| > 1) on input walks and ramps to the bounds
  true_integrator: rk4
  rk4_substeps: 16
  P: 30                 # 30 min: 2.5x the second composition time constant (12 min)
  M: 6
  # weights only on the tracked log compositions: s1 (index 0, bottom, x_B) and s41 (index 40,
  # top, x_D), in logit units (an error of 0.1 is about 10 % of the impurity)
  alpha: [
    1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,   # 0-9: s1..s10
    0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,   # 10-19: s11..s20
    0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,   # 20-29: s21..s30
    0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,   # 30-39: s31..s40
    1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,   # 40-49: s41..M9
    0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,   # 50-59: M10..M19
    0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,   # 60-69: M20..M29
    0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,   # 70-79: M30..M39
    0.0, 0.0                                            # 80-81: M40..M41
  ]
  beta: [1.0, 1.0]      # on moves in kmol/min: a full move (0.1) costs 0.01, a 0.1 logit error 0.01

closed_loop:
  steps: 120            # 50 min on the purer setpoint, 50 back: several closed-loop settling times
  tracked: [40, 0]      # s41 (top, ln(x_D/(1-x_D))) and s1 (bottom, ln(x_B/(1-x_B)))
  # segments start at steps 0, 10, 70: nominal (x_D = 0.99, x_B = 0.01), both products purer
  # (x_D = 0.995, x_B = 0.005: L and V about 0.65 kmol/min up), then back
  setpoint_steps: [0, 10, 70]
  setpoint_values:
    - [4.5951, 5.2933, 4.5951]      # s41: x_D 0.99, 0.995, 0.99
    - [-4.5951, -5.2933, -4.5951]   # s1: x_B 0.01, 0.005, 0.01
