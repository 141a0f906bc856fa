"""pinn_jax: model predictive control of process systems with physics-informed neural networks.

Importing the package enables float64 in JAX (``jax_enable_x64``): the reference integration
and the MPC run in float64; PINN training may run in float32 by configuration.
"""

import jax

jax.config.update("jax_enable_x64", True)

from pinn_jax import (  # noqa: E402
    casadi_nmpc,
    config,
    mpc,  # noqa: E402
    nets,
    ntk,
    reference,
    residuals,
    systems,
    training,
)
from pinn_jax.model import ModelFileError, PINNModel, load_pinn  # noqa: E402
from pinn_jax.systems import System  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "ModelFileError",
    "PINNModel",
    "System",
    "casadi_nmpc",
    "config",
    "load_pinn",
    "mpc",
    "nets",
    "ntk",
    "reference",
    "residuals",
    "systems",
    "training",
    "__version__",
]
