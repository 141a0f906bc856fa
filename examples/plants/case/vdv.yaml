# @package _global_
# vdv: a plant without a train: section (the default recipe):
#   PYTHONPATH=examples/plants python -m pinn_jax.train --config-dir examples/plants case=vdv out_dir=models/vdv
#   PYTHONPATH=examples/plants python -m pinn_jax.mpc --config-dir examples/plants case=vdv
system: vdv:make
model_dir: models/vdv
mpc:
  rk4_substeps: 4
  P: 20
  M: 6
  alpha: [10.0, 100.0]
  beta: [10.0, 0.1]
closed_loop:
  steps: 120
  tracked: [0, 1]
  setpoint_steps: [0, 10, 50, 90]
  setpoint_values:
    - [2.4392, 3.0, 1.7827, 2.4392]
    - [0.98356, 1.15385, 0.75537, 0.98356]
