"""``python -m pinn_jax.serve``: the controller as an OPC UA service (``pinn_jax.cli.serve``)."""

from pinn_jax.runtime import configure_or_exit

configure_or_exit()

from pinn_jax.cli.serve import main_serve  # noqa: E402

if __name__ == "__main__":
    main_serve()
