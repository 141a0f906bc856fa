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

hydra:
  job:
    chdir: false
