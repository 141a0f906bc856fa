"""``python -m pinn_jax.scenarios``: N closed loops in one jitted program
(``pinn_jax.cli.scenarios``)."""

from pinn_jax.runtime import configure_or_exit

configure_or_exit()  # one XLA compute thread unless PINN_JAX_THREADS=auto or XLA_FLAGS say otherwise

from pinn_jax.cli.scenarios import main  # noqa: E402

main()
