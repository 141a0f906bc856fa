# @package _global_
# heat: a plant without a train: section (the default recipe):
#   PYTHONPATH=examples/plants python -m pinn_jax.train --config-dir examples/plants case=heat out_dir=models/heat
#   PYTHONPATH=examples/plants python -m pinn_jax.mpc --config-dir examples/plants case=heat
system: heat:make
model_dir: models/heat
mpc:
  rk4_substeps: 4
  P: 20
  M: 6
  alpha: [100.0, 0.1]
  beta: [0.1, 0.1]
closed_loop:
  steps: 120
  tracked: [0, 1]
  setpoint_steps: [0, 10, 50, 90]
  setpoint_values:
    - [1.09926, 1.18108, 1.03219, 1.09926]
    - [322.672, 324.718, 319.396, 322.672]
