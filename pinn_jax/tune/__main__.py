"""``python -m pinn_jax.tune``: gradient-based MPC tuning (``pinn_jax.cli.tune``)."""

from pinn_jax.runtime import configure_or_exit

configure_or_exit()  # one XLA compute thread unless PINN_JAX_THREADS=auto or XLA_FLAGS say otherwise

from pinn_jax.cli.tune import main  # noqa: E402

main()
