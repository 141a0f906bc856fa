"""``python -m pinn_jax.scenarios``: N closed loops in one jitted program
(``pinn_jax.cli.scenarios``)."""

import sys

from pinn_jax.cli._env import configure

try:  # one XLA compute thread unless PINN_JAX_THREADS=auto or XLA_FLAGS say otherwise
    configure()
except ValueError as err:
    print(f"error: {err}", file=sys.stderr)
    raise SystemExit(2) from err

from pinn_jax.cli.scenarios import main  # noqa: E402

main()
