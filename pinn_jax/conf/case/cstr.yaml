# @package _global_
# Case A: non-isothermal CSTR (tables S1, S3, S4).
system: cstr

train:
  # the default recipe, with what this case needs (docs/ablations.md, "The CSTR: a network for
  # the operating region"): its box holds ignition corners that react at up to 91 /min, whose
  # residuals take one network's capacity from the operating region, so a local network is
  # trained for the states and inputs visited in operation and blended in by the window; the
  # global network gets 400 Gauss-Newton iterations (200 leave its box 1.5x and its rollouts
  # 2.2-2.5x worse)
  gauss_newton:
    steps: 400
  local:
    enabled: true

mpc:
  rk4_substeps: 16       # true_integrator=rk4: smallest count with a 20-step horizon error <= 1e-4 relative
  P: 20
  M: 6
  alpha: [1.0e4, 0.0]
  beta: [1.0, 1.0]

closed_loop:
  steps: 130
  tracked: 0
  # first step of each segment and its CA setpoint): 0.265 for steps 0-9, 0.30 for 10-49, 0.22 for 50-89, 0.265 after
  setpoint_steps: [0, 10, 50, 90]
  setpoint_values: [0.265, 0.30, 0.22, 0.265]
