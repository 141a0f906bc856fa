# @package _global_
# CSTR temperature limit: T <= 400 K (the unconstrained run reaches about 404.6 K on the step to CA = 0.22).
mpc:
  x_max: [null, 400.0]
