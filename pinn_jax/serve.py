"""``python -m pinn_jax.serve``: the controller as an OPC UA service (``pinn_jax.cli.serve``);
``python -m pinn_jax.serve certs --out DIR [--host HOST]``: self-signed certificate pairs for
the plant server and the service."""

import sys

from pinn_jax.runtime import configure_or_exit

if __name__ == "__main__" and sys.argv[1:2] == ["certs"]:
    from pinn_jax.cli.serve import main_certs

    sys.exit(main_certs(sys.argv[2:]))

configure_or_exit()

from pinn_jax.cli.serve import main_serve  # noqa: E402

if __name__ == "__main__":
    main_serve()
