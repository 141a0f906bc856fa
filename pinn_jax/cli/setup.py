"""The experiment-setup helper: config -> typed experiment (``config.experiment``), its PINN and
its controllers, for the CLIs, the demo, the seed sweep and the benchmark alike."""

from __future__ import annotations

import os
from typing import Any

import jax.numpy as jnp

from pinn_jax import closed_loop, mpc
from pinn_jax.cli import config
from pinn_jax.cli.config import Experiment, experiment, mpc_settings
from pinn_jax.cli.provenance import provenance, versions
from pinn_jax.model import PINNModel, load_pinn


def pinn_dtype(name: str) -> Any:
    """The JAX dtype of a PINN dtype name (``mpc.pinn_dtype``: float32 | float64)."""
    return jnp.float32 if name == "float32" else jnp.float64


def load_model(exp: Experiment, path: str | None = None, dtype: Any = None) -> PINNModel:
    """The PINN of ``model_dir`` (or ``path``) for the experiment's system, in ``mpc.pinn_dtype``
    unless ``dtype`` is given."""
    return load_pinn(str(path or exp.model_dir), system=exp.system,
                     dtype=pinn_dtype(exp.pinn_dtype) if dtype is None else dtype)


def guarded(exp: Experiment, ctrl: closed_loop.Controller, model: PINNModel
            ) -> closed_loop.Controller:
    """``ctrl`` with the guard of ``mpc.guard`` (its error bound on ``model``) when enabled."""
    g = exp.guard
    if g is None or not g.enabled:
        return ctrl
    return ctrl._replace(guard=closed_loop.make_guard(model, exp.settings, g))


def casadi_controller(exp: Experiment) -> closed_loop.Controller:
    """The CasADi + IPOPT peer with the collocation of ``mpc.peer_elements`` / ``peer_degree``."""
    return closed_loop.casadi_controller(exp.model_system or exp.system, exp.peer_elements,
                                         exp.peer_degree)


def controller(exp: Experiment, kind: str | None = None, model: PINNModel | None = None
               ) -> closed_loop.Controller:
    """The controller ``kind`` (default: the config's ``model``): ``pinn`` (``model`` or the one
    in ``model_dir``), ``true`` (``mpc.true_integrator``), ``casadi`` (IPOPT on the physics) or
    ``casadi_pinn`` (IPOPT on the PINN)."""
    kind = exp.model if kind is None else kind
    if kind == "pinn":
        m = model if model is not None else load_model(exp)
        return guarded(exp, closed_loop.pinn_controller(m), m)
    if kind == "true":
        return closed_loop.true_controller(exp.model_system or exp.system, exp.true_integrator,
                                           exp.rk4_substeps)
    if kind == "casadi":
        return casadi_controller(exp)
    if kind == "casadi_pinn":
        return closed_loop.casadi_pinn_controller(model if model is not None
                                                  else load_model(exp))
    raise ValueError(f"config model={kind!r}: must be one of {config.MODELS}")


def peer_unavailable(exp: Experiment) -> str | None:
    """Why the CasADi peer cannot run on this experiment (one line), or None when it can."""
    from pinn_jax import casadi_nmpc

    return casadi_nmpc.unavailable_reason(exp.system)


def comparison_runs(exp: Experiment, model: PINNModel
                    ) -> list[tuple[str, closed_loop.Controller, mpc.MPCSettings]]:
    """The labelled runs that the demo and the seed sweep compare on one plant: MPC on the PINN
    ``model`` and on the nonlinear model (``mpc.true_integrator``), each with the shipped
    settings and with offset-free correction switched (``"pinn-<mode>"``, ``"true-<mode>"``),
    and the CasADi + IPOPT peer on the physics (``"casadi-ipopt"``) and on the PINN
    (``"casadi-ipopt-pinn"``) with the shipped settings when it can run (see
    ``peer_unavailable``)."""
    alt, alt_settings = closed_loop.other_offset_mode(exp.settings)
    pinn_ctrl = controller(exp, "pinn", model)
    true_ctrl = controller(exp, "true")
    runs = [("pinn", pinn_ctrl, exp.settings), (f"pinn-{alt}", pinn_ctrl, alt_settings),
            ("true", true_ctrl, exp.settings), (f"true-{alt}", true_ctrl, alt_settings)]
    if peer_unavailable(exp) is None:
        runs.append(("casadi-ipopt", casadi_controller(exp), exp.settings))
        runs.append(("casadi-ipopt-pinn", closed_loop.casadi_pinn_controller(model),
                     exp.settings))
    return runs


def has_limits(case: str, config_dir: str | None = None) -> bool:
    """True when ``limits/<case>.yaml`` exists in the packaged configs or in ``config_dir``
    (``limits=<case>`` then sets the case's state limits)."""
    dirs = [config.CONF_DIR] + ([config_dir] if config_dir else [])
    return any(os.path.isfile(os.path.join(d, "limits", f"{case}.yaml")) for d in dirs)


def compose_case(case: str, overrides: list[str] | None = None, config_name: str = "mpc",
                 config_dir: str | None = None) -> Any:
    """The composed config of ``case`` (``case/<case>.yaml`` from the packaged configs or from
    a user's ``config_dir``) with Hydra ``overrides``."""
    return config.compose(config_name, [f"case={case}", *(overrides or [])], config_dir=config_dir)


__all__ = ["Experiment", "casadi_controller", "guarded", "comparison_runs", "compose_case", "controller",
           "experiment", "has_limits", "load_model", "mpc_settings", "peer_unavailable",
           "pinn_dtype", "provenance", "versions"]
