# @package _global_
# bio: a plant without a train: section (the default recipe):
#   PYTHONPATH=examples/plants python -m pinn_jax.train --config-dir examples/plants case=bio out_dir=models/bio
#   PYTHONPATH=examples/plants python -m pinn_jax.mpc --config-dir examples/plants case=bio
system: bio:make
model_dir: models/bio
mpc:
  rk4_substeps: 4
  P: 20
  M: 6
  alpha: [1.0, 10.0]
  beta: [100.0, 0.1]
closed_loop:
  steps: 120
  tracked: [0, 1]
  setpoint_steps: [0, 10, 50, 90]
  setpoint_values:
    - [4.6504, 5.7816, 3.9365, 4.6504]
    - [0.69926, 0.43675, 1.12702, 0.69926]
