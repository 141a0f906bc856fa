# @package _global_
# Fine-tuning stage: continue from a trained model directory (train.init_from=DIR, required)
# with a short Adam run at a low learning rate on fresh collocation pools and fresh NTK weights.
train:
  adam:
    steps: 30000
    lr: 1.0e-4
    lr_final: 1.0e-6
    warmup: 100
  lbfgs:
    steps: 0
  fine_tune: true  # train.init_from=<model directory> is required
