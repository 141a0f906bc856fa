# @package _global_
# The paper's own setting: the paper's point counts (12 800 CSTR, 10 000 DAE, from the case
# file), 4x64 tanh ResNet, Adam only, uniform sampling over the box, residuals without
# stiffness weighting; NTK weights kept (the paper's NTK update).
train:
  stages: [adam]
  precision: float32
  stiffness_weighting: false
  sampling:
    operating_fraction: 0.0
    resample_every: 0
  lbfgs:
    steps: 0
  net:
    width: 64
    depth: 4
    activation: tanh
