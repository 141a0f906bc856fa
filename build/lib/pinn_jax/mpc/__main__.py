"""``python -m pinn_jax.mpc``: a closed loop from the config (``pinn_jax.cli.mpc``)."""

from pinn_jax.cli.mpc import main

main()
