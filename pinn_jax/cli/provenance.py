"""What a results file records of the run that wrote it: package versions, the runtime
settings and the resolved config."""

from __future__ import annotations

import platform
from typing import Any

from omegaconf import OmegaConf
from omegaconf.errors import InterpolationResolutionError

from pinn_jax.runtime import runtime


def versions() -> dict[str, str]:
    """Versions of Python and of the packages that shape numerical results."""
    import importlib.metadata as md

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("jax", "jaxlib", "flax", "optax", "diffrax", "jaxopt", "equinox", "numpy", "casadi"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "absent"
    return out


def resolved(cfg: Any) -> dict[str, Any]:
    """``cfg`` as plain containers, interpolations resolved; outside a Hydra app a
    ``${hydra:...}`` value (``out_dir`` of the train config) stays as written."""
    try:
        return OmegaConf.to_container(cfg, resolve=True)
    except InterpolationResolutionError:
        return OmegaConf.to_container(cfg, resolve=False)


def provenance(cfg: Any) -> dict[str, Any]:
    """The package versions, the runtime settings and the resolved config, for a
    summary.json."""
    return {"versions": versions(), "runtime": runtime(), "config": resolved(cfg)}
