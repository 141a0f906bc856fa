"""``python -m pinn_jax.serve``: the controller as an OPC UA service (``pinn_jax.cli.serve``);
``python -m pinn_jax.serve certs --out DIR [--host HOST]``: self-signed certificate pairs for
the plant server and the service."""

import sys

from pinn_jax.runtime import configure_or_exit

if __name__ == "__main__" and sys.argv[1:2] == ["certs"]:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m pinn_jax.serve certs")
    ap.add_argument("--out", required=True)
    ap.add_argument("--host", default="127.0.0.1")
    args = ap.parse_args(sys.argv[2:])
    from pinn_jax.opcua import make_certificates

    for name, path in make_certificates(args.out, args.host).items():
        print(f"{name}: {path}")
    sys.exit(0)

configure_or_exit()

from pinn_jax.cli.serve import main_serve  # noqa: E402

if __name__ == "__main__":
    main_serve()
