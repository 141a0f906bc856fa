"""``python -m pinn_jax.export MODEL_DIR --format casadi|c|onnx|rti --out DIR`` (``pinn_jax.cli.export``)."""

import sys

from pinn_jax.cli.export import main

sys.exit(main())
