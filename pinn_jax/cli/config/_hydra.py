"""Hydra's side of the config: the packaged config directory, the schema's registration, the
composition outside a Hydra app, and the check for folders of a ``--config-dir`` that Hydra
would take for config groups."""

from __future__ import annotations

import dataclasses
import functools
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from omegaconf import DictConfig, OmegaConf

from pinn_jax.cli.config._schema import AppConfig

CONF_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                        "conf")
"""The packaged Hydra configs (``pinn_jax/conf``), by absolute path."""


@dataclass
class _RayConf:
    init: dict[str, Any] = field(default_factory=lambda: {"address": None})  # ray.init(**init)
    remote: dict[str, Any] = field(default_factory=dict)  # ray.remote(**remote) per job


@dataclass
class RayLauncherFallback:
    """``hydra/launcher=ray`` where hydra-ray-launcher is not installed: a copy of the plugin's
    own ``RayLauncherConf`` (1.2.2), so that the option composes (tests, ``--cfg hydra``); a
    ``-m`` run with it stops at once with Hydra's ``Unknown plugin class``.  Where the plugin
    is installed its own entry is used instead: nothing is registered then (a YAML file of the
    same name in ``conf/`` would shadow it and be validated against it with a deprecation
    warning)."""

    _target_: str = "hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher"
    ray: _RayConf = field(default_factory=_RayConf)


def register() -> None:
    """Register the schema with Hydra's ConfigStore as ``app_schema`` (idempotent), and
    ``hydra/launcher/ray`` where the Ray launcher plugin is absent (``RayLauncherFallback``)."""
    import importlib.util

    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    schema = OmegaConf.structured(AppConfig)
    # plant.params takes any of the system's parameter names (plant.params.k0=...): an open
    # node, whose names and values config.experiment checks
    OmegaConf.set_struct(schema.plant.params, False)
    cs.store(name="app_schema", node=schema)
    try:
        ray_plugin = importlib.util.find_spec("hydra_plugins.hydra_ray_launcher") is not None
    except ModuleNotFoundError:  # no hydra_plugins namespace at all (no plugin installed)
        ray_plugin = False
    if not ray_plugin:
        cs.store(group="hydra/launcher", name="ray", node=RayLauncherFallback, provider="pinn_jax")


CONFIG_KEYS = tuple(f.name for f in dataclasses.fields(AppConfig))
"""The top-level keys of the config (``model``, ``seed``, ``mpc``, ...): values, not groups."""


def shadowed_keys(config_dir: str, overrides: Sequence[str]) -> list[str]:
    """The top-level config keys that ``overrides`` set (``model=pinn``, ``+seed=1``) while
    ``config_dir`` holds a folder of that name: Hydra reads such a folder as a config group and
    the override then fails ("Could not override 'model'. No match in the defaults list")."""
    folders = {k for k in CONFIG_KEYS if os.path.isdir(os.path.join(config_dir, k))}
    out = []
    for o in overrides:
        key = o.partition("=")[0].lstrip("+~")
        if "=" in o and key in folders and key not in out:
            out.append(key)
    return out


def check_config_dir(config_dir: str, overrides: Sequence[str]) -> None:
    """Raise ``ValueError`` naming the folder to rename when ``config_dir`` holds a folder that
    shadows a config key the ``overrides`` set (see ``shadowed_keys``)."""
    bad = shadowed_keys(config_dir, overrides)
    if not bad:
        return
    key = bad[0]
    given = next(o for o in overrides if o.partition("=")[0].lstrip("+~") == key)
    case = next((o.partition("=")[2] for o in overrides if o.startswith("case=")), "NAME")
    path = os.path.join(config_dir, key)
    hint = (f" (a trained model: move it to {os.path.join(config_dir, 'models', case)} and pass "
            f"model_dir={os.path.join(config_dir, 'models', case)})" if key == "model" else "")
    raise ValueError(
        f"--config-dir {config_dir!r} holds a folder {key!r} ({path}) that Hydra takes for a "
        f"config group, so the override {given} cannot apply: rename that folder{hint}, or "
        "keep the config files (case/NAME.yaml) in a directory of their own")


def config_dir_of(argv: Sequence[str]) -> str | None:
    """The ``--config-dir`` / ``-cd`` value of a Hydra command line, or None."""
    for i, a in enumerate(argv):
        if a in ("--config-dir", "-cd") and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--config-dir="):
            return a.partition("=")[2]
    return None


def guard_config_dir(main: Callable[..., Any]) -> Callable[..., Any]:
    """Wrap a ``hydra.main`` entry point: before Hydra composes, a ``--config-dir`` folder that
    shadows an overridden config key exits with code 2 and says what to rename."""

    @functools.wraps(main)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        argv = sys.argv[1:]
        config_dir = config_dir_of(argv)
        if config_dir is not None and os.path.isdir(config_dir):
            try:
                check_config_dir(config_dir, [a for a in argv if not a.startswith("-")])
            except ValueError as err:
                print(f"error: {err}", file=sys.stderr)
                raise SystemExit(2) from err
        return main(*args, **kwargs)

    return wrapper


def compose(config_name: str, overrides: list[str] | None = None,
            config_dir: str | None = None) -> DictConfig:
    """Compose ``conf/<config_name>.yaml`` with Hydra overrides, outside a Hydra app (for
    scripts and tests); ``config_dir`` adds a user's config directory (holding
    ``case/NAME.yaml``), as ``--config-dir`` does on the command line.  Interpolations of
    ``hydra:`` nodes are left unresolved.  A group option with no file (a user plant's case
    without ``config_dir``) raises ``ValueError`` naming it."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.errors import MissingConfigException

    register()
    extra = list(overrides or [])
    if config_dir is not None:
        if not os.path.isdir(config_dir):
            raise ValueError(f"config directory {config_dir!r} does not exist")
        check_config_dir(config_dir, extra)
        extra.append(f"hydra.searchpath=[file://{os.path.abspath(config_dir)}]")
    with initialize_config_dir(version_base="1.3", config_dir=CONF_DIR):
        try:
            return hydra_compose(config_name, overrides=extra)
        except MissingConfigException as err:
            if err.missing_cfg_file is None:
                raise
            group, _, name = err.missing_cfg_file.rpartition("/")
            raise ValueError(
                f"{group or 'config'} {name!r} has no {err.missing_cfg_file}.yaml in the shipped "
                f"configs ({', '.join(err.options or [])}) or config_dir={config_dir!r}: a user "
                f"plant's {group or 'config'} needs --config-dir DIR (the folder holding "
                f"{err.missing_cfg_file}.yaml)") from err
