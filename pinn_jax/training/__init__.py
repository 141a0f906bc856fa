"""PINN training: collocation sampling, jitted Adam steps with NTK weights, then L-BFGS.

``train(system, settings)`` runs the whole schedule for a ``TrainSettings`` recipe and returns
a ``TrainResult``; the Hydra entry point (``pinn_jax.train``) builds the settings from the
config (``pinn_jax.cli.config.train_settings``) and writes the model files.
"""

from pinn_jax.training._adam import adam_schedule
from pinn_jax.training._lbfgs import lbfgs
from pinn_jax.training._loop import init_params, make_net, train
from pinn_jax.training._parallel import DATA_AXIS, Placement, data_devices, placement, resolve_devices
from pinn_jax.training._sampling import (
                                         box_walk,
                                         operating_bank,
                                         random_input_sequences,
                                         random_level_sequences,
                                         sample_pool,
)
from pinn_jax.training._settings import (
                                         AdamSettings,
                                         LBFGSSettings,
                                         NetSettings,
                                         NTKSettings,
                                         SamplingSettings,
                                         TrainSettings,
                                         dtype_of,
)
from pinn_jax.training._state import (
                                         TrainingDiverged,
                                         TrainResult,
                                         TrainState,
                                         load_checkpoint,
                                         save_checkpoint,
)

__all__ = ["DATA_AXIS", "AdamSettings", "LBFGSSettings", "NTKSettings", "NetSettings", "Placement",
           "SamplingSettings", "TrainResult", "TrainSettings", "TrainState", "TrainingDiverged",
           "adam_schedule", "box_walk", "data_devices", "dtype_of", "init_params",
           "lbfgs", "load_checkpoint", "make_net", "operating_bank", "placement",
           "random_input_sequences", "random_level_sequences", "resolve_devices", "sample_pool",
           "save_checkpoint", "train"]
