# @package _global_
# Adaptation to plant data: continue from a trained model (train.init_from=DIR, required) on
# plant records (train.data=[...]) with unknown parameters learned (train.learn_params=[...]),
# a short default-recipe run: 1 000 Adam steps at a low learning rate, then 100 Gauss-Newton
# iterations (docs: your own plant, adapting to the plant).
train:
  stages: [adam, gauss_newton]
  adam:
    steps: 1000
    lr: 1.0e-4
    lr_final: 1.0e-5
    warmup: 100
  gauss_newton:
    steps: 100
  fine_tune: true  # train.init_from=<model directory> is required
