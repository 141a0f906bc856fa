"""The command-line layer: the config schema and its validation (``config``), the one
experiment-setup helper (``setup``: config -> system, MPC settings, setpoint schedule, initial
state, controllers) and the entry points (``train``, ``mpc``, ``evaluate``).

Hydra, OmegaConf and argparse are imported here and in the launchers
(``python -m pinn_jax.train`` / ``pinn_jax.mpc`` / ``pinn_jax.evaluate``) only; the library
modules know nothing of configs or files of runs.
"""
