"""``python -m pinn_jax.train``: train a PINN from the config (``pinn_jax.cli.train``)."""

from pinn_jax.cli.train import main

if __name__ == "__main__":
    main()
