# @package _global_
# The Adam-only recipe the default replaced (the four-tank's earlier shipped recipe): a 4x64
# tanh ResNet in float32, 60 000 Adam steps (batch 1024, lr 1e-3 -> 1e-6, warm-up 1 000), NTK
# weights every 1 000 steps, stiffness weights at the prediction; the benchmark's baseline.
train:
  stages: [adam]
  precision: float32
  stiffness_state: prediction
  net:
    width: 64
    depth: 4
  adam:
    steps: 60000
    batch: 1024
    lr: 1.0e-3
    lr_final: 1.0e-6
    warmup: 1000
  ntk:
    every: 1000
