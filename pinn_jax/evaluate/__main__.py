"""``python -m pinn_jax.evaluate MODEL_DIR``: accuracy of a model (``pinn_jax.cli.evaluate``)."""

import sys

from pinn_jax.cli.evaluate import main

sys.exit(main())
