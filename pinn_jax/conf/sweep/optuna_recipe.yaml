# @package _global_
# Optuna search over the PINN recipe (the `sweeps` extra: hydra-optuna-sweeper):
#   python -m pinn_jax.train -m case=cstr +sweep=optuna_recipe
# Each trial trains and evaluates one model in <sweep dir>/<trial>/ (model, metrics.json); the
# objective, minimised, is what `pinn_jax.train` returns: the near-operation one-step error
# of the evaluation (the median of the worst state, metrics.json accuracy.near).  The TPE
# sampler is seeded, so a sweep repeats.  Hydra writes the best trial to
# <sweep dir>/optimization_results.yaml.  Everything is overridable on the command line:
# hydra.sweeper.n_trials=50, a search dimension replaced (train.net.width='choice(48,64)') or
# fixed (train.net.width=64), a longer budget (train.adam.steps=100000).
defaults:
  - override /hydra/sweeper: optuna
  - override /hydra/sweeper/sampler: tpe

# a screening budget per trial (the case recipe's 500 000 Adam steps + L-BFGS would take
# hours each): about 2 min of Adam on one core for the CSTR
train:
  adam:
    steps: 20000
  lbfgs:
    steps: 0
eval:
  figures: false

hydra:
  sweeper:
    direction: minimize
    n_trials: 20
    n_jobs: 2  # trials asked per batch (run in parallel with hydra/launcher=joblib)
    sampler:
      seed: 0
      n_startup_trials: 8  # random trials before TPE models the results
    params:
      train.adam.lr: tag(log, interval(1.0e-4, 3.0e-3))
      train.net.width: choice(32, 64, 96)
      train.net.depth: choice(3, 4, 5)
      train.ntk.every: choice(250, 500, 1000)
      train.sampling.operating_fraction: interval(0.5, 0.95)
