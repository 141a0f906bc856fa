# @package _global_
# Case B: thin-film nickel hydroxide electrode, index-1 DAE (tables S2, S3, S4).
system: electrochem

train:
  # the default recipe, with what this case needs (docs/ablations.md, "The electrode on the
  # default recipe"): its Gauss-Newton loss is still falling at 200 iterations, and 600 bring
  # the box y1 median from 2.2e-4 to 1.4e-5 and y2 below 5 uV; its damping falls to 1e-7 and
  # grows by 2 after a step of 1/4 or less (the default: by 3 after 1/8 or less), which lowers
  # the box p95 and max and the rollouts' error by 0.7-0.8x on seeds 0 and 1 ("The Gauss-Newton
  # damping rule, over seeds"); the bank by Dopri8 takes 7 s instead of Kvaerno5's 27 s, within
  # the 5 min of one core
  gauss_newton:
    steps: 600
    short_step: 0.25
    short_growth: 2.0
  sampling:
    bank_solver: dopri8

mpc:
  rk4_substeps: 2       # true_integrator=rk4: smallest count with a 20-step horizon error <= 1e-4 relative
  P: 7
  M: 3
  alpha: [1.0e4, 0.0]
  beta: [0.05]

closed_loop:
  steps: 50
  tracked: 0
  # first step of each segment and its y1 setpoint): 0.90 for steps 0-19, 0.93 for 20-34, 0.89 for 35-49
  setpoint_steps: [0, 20, 35]
  setpoint_values: [0.90, 0.93, 0.89]
