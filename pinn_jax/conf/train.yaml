# PINN training: python -m pinn_jax.train case=cstr   (or case=electrochem)
# Values here are defaults for every case; conf/case/<name>.yaml sets the case's own values and
# conf/preset/<name>.yaml adjusts the recipe (default: the project's best; paper: the paper's).
defaults:
  - app_schema
  - _self_
  - case: cstr
  - preset: best

seed: 0
out_dir: ${hydra:runtime.output_dir}

train:
  # data-parallel training: 1 (one device, the default), a count n (the first n of
  # jax.devices()) or all.  Parameters and optimizer state are replicated, the collocation
  # points split evenly over the devices: train.adam.batch, train.sampling.points,
  # train.ntk.points and train.lbfgs.points must be divisible by the device count.  The batch
  # stays global, so the run follows the one-device run up to float rounding.  On CPU, test with
  # XLA_FLAGS=--xla_force_host_platform_device_count=2 train.devices=all.
  devices: 1
  # the held-out validation error against the reference integrator, recorded over time in
  # metrics.json (history.validation) and shown in the progress bar; train.target_error and
  # train.time_budget_s stop a run on it or on its wall time (docs: usage, training stages)
  validation:
    record: true

hydra:
  job:
    chdir: false
