# @package _global_
# Four-tank minimum levels in the upper tanks: h3, h4 >= 1.0 cm (the unconstrained run drains
# h3 to about 0.66 cm and h4 to about 0.90 cm on the setpoint changes).
mpc:
  x_min: [null, null, 1.0, 1.0]
