"""``python -m pinn_jax.mpc``: a closed loop from the config (``pinn_jax.cli.mpc``)."""

from pinn_jax.runtime import configure_or_exit

configure_or_exit()  # one XLA compute thread unless PINN_JAX_THREADS=auto or XLA_FLAGS say otherwise

from pinn_jax.cli.mpc import main  # noqa: E402

main()
