"""``python -m pinn_jax.simulate``: plant data for studies (``pinn_jax.cli.simulate``)."""

from pinn_jax.cli.simulate import main

if __name__ == "__main__":
    main()
