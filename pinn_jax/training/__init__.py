"""PINN training: collocation sampling and the stages of a recipe (jitted Adam steps with NTK
weights, L-BFGS, damped Gauss-Newton), steered by a wall-clock budget or a target validation
error.

``train(system, settings)`` runs the whole schedule for a ``TrainSettings`` recipe and returns
a ``TrainResult``; the Hydra entry point (``pinn_jax.train``) builds the settings from the
config (``pinn_jax.cli.config.train_settings``) and writes the model files.
"""

from pinn_jax.training._adam import adam_schedule
from pinn_jax.training._calibrate import calibrated, check_learnable, refine, standard_errors
from pinn_jax.training._gauss_newton import (
    GNStep,
    gauss_newton,
    gauss_newton_direction,
    gauss_newton_iteration,
    host_direction,
    next_damping,
    residual_pool,
    resolved_linalg,
    self_loop_points,
)
from pinn_jax.training._lbfgs import lbfgs
from pinn_jax.training._local import combine, local_run_settings, window_centres, window_spread
from pinn_jax.training._loop import init_params, make_net, n_params, train
from pinn_jax.training._matrix_free import damped_cg, frobenius_sq, matrix_free_iteration
from pinn_jax.training._objective import Objective, initial_coords, make_objective, to_physical
from pinn_jax.training._parallel import DATA_AXIS, Placement, data_devices, placement, resolve_devices
from pinn_jax.training._sampling import (
    box_walk,
    in_box,
    near_set,
    operating_bank,
    random_input_sequences,
    random_level_sequences,
    sample_pool,
    true_step_fn,
)
from pinn_jax.training._settings import (
    LARGE_PLANT,
    AdamSettings,
    GaussNewtonSettings,
    LBFGSSettings,
    LocalSettings,
    NetSettings,
    NTKSettings,
    SamplingSettings,
    TrainSettings,
    ValidationSettings,
    dtype_of,
    size_defaults,
)
from pinn_jax.training._state import (
    TrainingDiverged,
    TrainResult,
    TrainState,
    load_checkpoint,
    save_checkpoint,
)
from pinn_jax.training._steer import STAGES, Steer, make_validation, validation_set

__all__ = ["DATA_AXIS", "LARGE_PLANT", "STAGES",
           "AdamSettings", "GNStep", "GaussNewtonSettings", "LBFGSSettings",
           "LocalSettings",
           "NTKSettings", "NetSettings", "Objective", "Placement", "SamplingSettings", "Steer", "TrainResult",
           "TrainSettings", "TrainState", "TrainingDiverged", "ValidationSettings",
           "adam_schedule", "box_walk", "calibrated", "check_learnable", "combine", "damped_cg",
           "data_devices",
           "dtype_of", "frobenius_sq", "gauss_newton",
           "gauss_newton_direction", "gauss_newton_iteration", "host_direction", "in_box",
           "init_params", "initial_coords", "lbfgs",
           "load_checkpoint", "local_run_settings", "make_net", "make_objective", "make_validation",
           "matrix_free_iteration",
           "n_params", "near_set", "next_damping",
           "operating_bank", "placement", "random_input_sequences", "random_level_sequences",
           "refine", "residual_pool", "resolve_devices", "resolved_linalg", "sample_pool", "save_checkpoint",
           "self_loop_points", "size_defaults",
           "standard_errors", "to_physical", "train", "true_step_fn", "validation_set",
           "window_centres", "window_spread"]
