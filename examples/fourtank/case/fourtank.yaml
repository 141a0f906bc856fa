# @package _global_
# The four-tank process (Johansson 2000, minimum phase), a user plant outside pinn_jax:
#   PYTHONPATH=examples/fourtank python -m pinn_jax.train --config-dir examples/fourtank case=fourtank
#   PYTHONPATH=examples/fourtank python -m pinn_jax.mpc --config-dir examples/fourtank case=fourtank
system: fourtank:make
model_dir: models/fourtank

# no train: section: the four-tank trains on the default recipe (pinn_jax.training.TrainSettings)

eval:
  # rollouts under a walk of input levels (each change up to one max move): uniform levels over
  # [0, 6] V drive the levels far beyond the 20 cm box (49 cm at 6 V)
  rollout_inputs: walk
  rollout_walk_moves: 1.0

mpc:
  rk4_substeps: 3       # true_integrator=rk4: smallest count with a 20-step horizon error <= 1e-4 relative
  P: 30
  M: 6
  alpha: [1.0, 1.0, 0.0, 0.0]
  beta: [0.1, 0.1]

closed_loop:
  steps: 160
  tracked: [0, 1]   # h1 and h2
  # segments start at steps 0, 10, 60, 110: both levels up, then apart in opposite directions
  setpoint_steps: [0, 10, 60, 110]
  setpoint_values:
    - [12.26, 14.0, 11.0, 13.5]   # h1 [cm]
    - [12.78, 14.0, 13.5, 11.0]   # h2 [cm]
