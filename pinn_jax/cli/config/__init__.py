"""The config: its schema (Hydra/OmegaConf dataclasses), its composition, and its typed values.

One schema serves every entry point (``pinn_jax.train``, ``pinn_jax.mpc``, the scripts); the
YAML files in the packaged ``pinn_jax/conf/`` fill it in, a ``case`` file per system (a user's
own ``case/NAME.yaml`` joins through Hydra's ``--config-dir DIR``).  OmegaConf rejects unknown
keys and wrong types when the config is composed; the typed builders reject values that are
well typed but meaningless, naming the key and the value, where each object is built:
``experiment`` (a closed loop, ``Experiment``), ``train_run`` (a training run: ``TrainRun`` of
``training.TrainSettings`` and ``evaluate.EvalSettings``), ``scenario_settings`` and
``tune_settings``.  The ``validate_*`` names build the same objects.
"""

from pinn_jax.cli.config._batch import (
                                        ScenarioSettings,
                                        TuneSet,
                                        TuneSettings,
                                        scenario_settings,
                                        tune_settings,
)
from pinn_jax.cli.config._checks import fail, model_name, system
from pinn_jax.cli.config._closed_loop import (
                                        check_mpc_extras,
                                        estimator_settings,
                                        guard_settings,
                                        measured,
                                        mpc_settings,
                                        setpoint_table,
                                        tracked,
)
from pinn_jax.cli.config._experiment import (
                                        MODELS,
                                        Experiment,
                                        experiment,
                                        validate_closed_loop,
                                        validate_scenarios,
                                        validate_tune,
)
from pinn_jax.cli.config._hydra import (
                                        CONF_DIR,
                                        CONFIG_KEYS,
                                        RayLauncherFallback,
                                        check_config_dir,
                                        compose,
                                        config_dir_of,
                                        guard_config_dir,
                                        register,
                                        shadowed_keys,
)
from pinn_jax.cli.config._schema import (
                                        AdamConfig,
                                        AppConfig,
                                        ClosedLoopConfig,
                                        EstimatorConfig,
                                        EvalConfig,
                                        LBFGSConfig,
                                        MPCConfig,
                                        NetConfig,
                                        NTKConfig,
                                        SamplingConfig,
                                        ScenariosConfig,
                                        TrainConfig,
                                        TuneConfig,
                                        TuneSetConfig,
                                        structured,
)
from pinn_jax.cli.config._train import (
                                        TrainRun,
                                        eval_settings,
                                        init_from_dir,
                                        sized,
                                        train_run,
                                        train_settings,
                                        validate_train,
                                        with_sizes,
)

__all__ = ["CONFIG_KEYS", "CONF_DIR", "AdamConfig", "AppConfig", "ClosedLoopConfig",
           "EstimatorConfig", "EvalConfig", "Experiment", "LBFGSConfig", "MODELS", "MPCConfig",
           "NTKConfig",
           "NetConfig", "RayLauncherFallback", "SamplingConfig", "ScenarioSettings",
           "ScenariosConfig", "TrainConfig", "TrainRun", "TuneConfig", "TuneSet", "TuneSetConfig",
           "TuneSettings", "check_config_dir", "check_mpc_extras", "compose", "config_dir_of",
           "estimator_settings", "eval_settings", "experiment", "fail", "guard_config_dir",
           "guard_settings", "init_from_dir", "measured",
           "model_name", "mpc_settings", "register", "scenario_settings", "setpoint_table",
           "shadowed_keys", "sized", "structured", "system", "tracked", "train_run", "train_settings",
           "tune_settings", "validate_closed_loop", "validate_scenarios", "validate_train",
           "validate_tune", "with_sizes"]
