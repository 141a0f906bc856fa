# @package _global_
# Fine-tuning stage: continue from a trained model directory (train.init_from=DIR, required)
# with a short Adam run at a low learning rate on fresh collocation pools and fresh NTK weights.
# The pools put more points on the operating bank (0.9) and give 15 % of those an input drawn
# uniform over the bounds (the pairs a jump of the input levels visits); docs/ablations.md.
train:
  stages: [adam]
  adam:
    steps: 30000
    lr: 1.0e-4
    lr_final: 1.0e-6
    warmup: 100
  lbfgs:
    steps: 0
  sampling:
    operating_fraction: 0.9
    operating_jump_fraction: 0.15
  fine_tune: true  # train.init_from=<model directory> is required
