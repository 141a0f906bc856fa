"""pinn_jax: model predictive control of process systems with physics-informed neural networks.

Importing the package enables float64 in JAX (``jax_enable_x64``): the reference integration
and the MPC run in float64; PINN training may run in float32 by configuration.  The
command-line layer (configs, Hydra entry points) lives in ``pinn_jax.cli`` and is not imported
here.
"""

import jax

jax.config.update("jax_enable_x64", True)

from pinn_jax import (  # noqa: E402
    casadi_nmpc,
    certify,
    closed_loop,
    data,
    estimation,
    mpc,
    nets,
    ntk,
    reference,
    residuals,
    scenarios,
    sparsity,
    symbolic,
    systems,
    training,
    tune,
)
from pinn_jax.model import ModelFileError, PINNModel, load_pinn  # noqa: E402
from pinn_jax.systems import System, register  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "ModelFileError",
    "PINNModel",
    "System",
    "casadi_nmpc",
    "certify",
    "closed_loop",
    "data",
    "estimation",
    "load_pinn",
    "mpc",
    "nets",
    "ntk",
    "reference",
    "register",
    "residuals",
    "scenarios",
    "sparsity",
    "symbolic",
    "systems",
    "training",
    "tune",
    "__version__",
]
