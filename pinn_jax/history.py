"""``python -m pinn_jax.history export DB --out run.csv``: a historian's cycles as plant data
(``pinn_jax.cli.history``)."""

import sys

from pinn_jax.cli.history import main

if __name__ == "__main__":
    sys.exit(main())
