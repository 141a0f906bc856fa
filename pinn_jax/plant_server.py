"""``python -m pinn_jax.plant_server``: a simulated plant as an OPC UA server
(``pinn_jax.cli.serve``)."""

from pinn_jax.runtime import configure_or_exit

configure_or_exit()

from pinn_jax.cli.serve import main_plant_server  # noqa: E402

if __name__ == "__main__":
    main_plant_server()
