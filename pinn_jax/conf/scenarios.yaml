# Batched closed loops: python -m pinn_jax.scenarios case=cstr model=pinn scenarios.n=256
# (everything of mpc.yaml applies; scenario i of randomize=false is the closed loop of seed + i)
defaults:
  - mpc
  - _self_

scenarios:
  n: 16
  randomize: false        # true: random start (a steady state), random reachable setpoints, parameter spread
  chunk: null             # scenarios per jitted call (null: all n); bounds the memory
  segments: 3             # randomize: setpoint segments of equal length per schedule
  steady_samples: 256     # randomize: inputs sampled once for the steady-state map of reachable setpoints
  param_spread: null      # e.g. {k0: 0.1}: plant parameter k0 drawn uniform in nominal * [0.9, 1.1]
  plant: checked          # plant integrator: checked (RK4, checked against accurate) | accurate (the
                          # sequential loop's; about 3x slower at n = 64 on the CSTR) | fast | rk4 (mpc.rk4_substeps)
  plant_substeps: 64      # plant=checked: RK4 steps per sampling step (the CSTR needs 64 for 1e-6 per step)
  plant_check: 64         # visited steps integrated again with the accurate integrator after the run (0: none)
  plant_tol: 1.0e-6       # the check fails above this relative deviation per step (checked: exit code 3)
  capacity: null          # scenarios per block of the other multi-starts (null: chunk // 8)

hydra:
  run:
    dir: outputs/scenarios/${hydra:runtime.choices.case}-${model}-n${scenarios.n}-seed${seed}
  job:
    chdir: false
