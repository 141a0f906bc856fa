"""What every typed builder of the config shares: the error naming a key and its value, plain
values of config nodes, the system and the model name."""

from __future__ import annotations

from typing import Any, NoReturn

from omegaconf import OmegaConf

from pinn_jax import systems
from pinn_jax.systems.base import System


def fail(key: str, value: Any, why: str) -> NoReturn:
    """Raise ``ValueError("config KEY=VALUE: WHY")``."""
    raise ValueError(f"config {key}={value!r}: {why}")


def plain(v: Any) -> Any:
    """A config node as plain Python containers (other values unchanged)."""
    return OmegaConf.to_container(v) if OmegaConf.is_config(v) else v


def model_name(cfg: Any) -> str:
    """``cfg.model`` normalised: a command-line ``model=true`` arrives as the YAML boolean."""
    return str(cfg.model).lower()


def system(cfg: Any) -> System:
    """The system of ``cfg.system`` (a registered name or ``module:function``); a bad spec
    raises ``ValueError`` naming the key and the value."""
    try:
        return systems.get(cfg.system)
    except ValueError as err:
        why = str(err).removeprefix(f"system {cfg.system!r}: ")
        raise ValueError(f"config system={cfg.system!r}: {why}") from err
