# Plant data for studies: python -m pinn_jax.simulate case=cstr plant.params.k0=1.15e10
#   simulate.inputs=walk (a random walk within the move limits) | closed_loop (the MPC of
#   model=..., on the plant) writes simulate.out, a CSV file of pinn_jax.data's format.
defaults:
  - app_schema
  - _self_
  - case: cstr

seed: 0
model: pinn
model_dir: models/${system}

hydra:
  run:
    dir: outputs/simulate/${hydra:runtime.choices.case}-seed${seed}
  job:
    chdir: false
