"""The experiment-setup helper: config -> system, MPC settings, setpoint schedule, initial state
and controllers, for the CLIs, the demo, the seed sweep and the benchmark alike."""

from __future__ import annotations

import platform
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np
from omegaconf import OmegaConf

from pinn_jax import closed_loop as CL
from pinn_jax import mpc
from pinn_jax.cli import config as C
from pinn_jax.cli.config import mpc_settings
from pinn_jax.model import PINNModel, load_pinn
from pinn_jax.systems.base import System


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


def pinn_dtype(cfg: Any) -> Any:
    """The dtype of the PINN predictor inside the MPC (``mpc.pinn_dtype``)."""
    return jnp.float32 if cfg.mpc.pinn_dtype == "float32" else jnp.float64


class Experiment(NamedTuple):
    """One closed-loop experiment as the config defines it.

    ``setpoint`` is (steps, n_tracked); ``tracked`` the tracked state indices."""

    cfg: Any
    system: System
    settings: mpc.MPCSettings
    steps: int
    setpoint: np.ndarray
    tracked: tuple[int, ...]
    x0: np.ndarray
    u_prev: np.ndarray
    seed: int
    measured: tuple[int, ...] | None = None
    estimator: Any = None

    def run(self, controller: CL.Controller, settings: mpc.MPCSettings | None = None, *,
            seed: int | None = None, steps: int | None = None, progress: bool = True,
            **kwargs: Any) -> dict[str, Any]:
        """``closed_loop.run`` of this experiment on ``controller`` (the first ``steps`` steps
        when given, another noise ``seed`` when given)."""
        n = self.steps if steps is None else min(int(steps), self.steps)
        return CL.run(self.system, controller, settings or self.settings, steps=n,
                      setpoint=self.setpoint[:n], tracked=self.tracked,
                      seed=self.seed if seed is None else int(seed), x0=self.x0,
                      u_prev=self.u_prev, progress=progress,
                      **{"measured": self.measured, "estimator": self.estimator, **kwargs})


def experiment(cfg: Any, steps: int | None = None) -> Experiment:
    """Validate ``cfg`` (an AppConfig) and build its experiment; ``steps`` overrides
    ``closed_loop.steps`` (the setpoint schedule is cut or extended with its last value)."""
    C.validate_closed_loop(cfg)
    sys = C.system(cfg)
    cl = cfg.closed_loop
    n = int(steps or cl.steps)
    if n < 1:
        raise ValueError(f"steps={n}: must be >= 1")
    sp = CL.setpoint_schedule(list(cl.setpoint_steps), C.setpoint_table(cfg, sys), n)
    x0, u_prev = CL.initial_state(sys, OmegaConf.to_container(cl.x0) if cl.x0 is not None
                                  else None,
                                  OmegaConf.to_container(cl.u_prev) if cl.u_prev is not None
                                  else None)
    settings = mpc_settings(sys, cfg.mpc)
    est = C.estimator_settings(cfg, sys)
    if est is not None:  # checked on the nonlinear model, before any model is loaded
        from pinn_jax import estimation, reference

        estimation.check_observable(
            lambda x, u: reference.simulate(sys, x, u, sys.dt,
                                            integrator=CL.true_integrator("fast")),
            sys, est, x0, u_prev)
    return Experiment(cfg, sys, settings, n, sp, C.tracked(cfg, sys), x0, u_prev,
                      int(cfg.seed), C.measured(cfg, sys), est)


def load_model(exp: Experiment, path: str | None = None, dtype: Any = None) -> PINNModel:
    """The PINN of ``model_dir`` (or ``path``) for the experiment's system, in ``mpc.pinn_dtype``
    unless ``dtype`` is given."""
    return load_pinn(str(path or exp.cfg.model_dir), system=exp.system,
                     dtype=pinn_dtype(exp.cfg) if dtype is None else dtype)


def casadi_controller(exp: Experiment) -> CL.Controller:
    """The CasADi + IPOPT peer with the collocation of ``mpc.peer_elements`` / ``peer_degree``."""
    m = exp.cfg.mpc
    return CL.casadi_controller(exp.system, int(m.peer_elements), int(m.peer_degree))


def controller(exp: Experiment, kind: str | None = None, model: PINNModel | None = None
               ) -> CL.Controller:
    """The controller ``kind`` (default: the config's ``model``): ``pinn`` (``model`` or the one
    in ``model_dir``), ``true`` (``mpc.true_integrator``) or ``casadi``."""
    kind = C.model_name(exp.cfg) if kind is None else kind
    if kind == "pinn":
        return CL.pinn_controller(model if model is not None else load_model(exp))
    if kind == "true":
        return CL.true_controller(exp.system, str(exp.cfg.mpc.true_integrator),
                                  int(exp.cfg.mpc.rk4_substeps))
    if kind == "casadi":
        return casadi_controller(exp)
    raise ValueError(f"config model={kind!r}: must be 'pinn', 'true' or 'casadi'")


def peer_unavailable(exp: Experiment) -> str | None:
    """Why the CasADi peer cannot run on this experiment (one line), or None when it can."""
    from pinn_jax import casadi_nmpc

    return casadi_nmpc.unavailable_reason(exp.system)


def comparison_runs(exp: Experiment, model: PINNModel
                    ) -> list[tuple[str, CL.Controller, mpc.MPCSettings]]:
    """The labelled runs that the demo and the seed sweep compare on one plant: MPC on the PINN
    ``model`` and on the nonlinear model (``mpc.true_integrator``), each with the shipped
    settings and with offset-free correction switched (``"pinn-<mode>"``, ``"true-<mode>"``),
    and the CasADi + IPOPT peer with the shipped settings when it can run (see
    ``peer_unavailable``)."""
    alt, alt_settings = CL.other_offset_mode(exp.settings)
    pinn_ctrl = controller(exp, "pinn", model)
    true_ctrl = controller(exp, "true")
    runs = [("pinn", pinn_ctrl, exp.settings), (f"pinn-{alt}", pinn_ctrl, alt_settings),
            ("true", true_ctrl, exp.settings), (f"true-{alt}", true_ctrl, alt_settings)]
    if peer_unavailable(exp) is None:
        runs.append(("casadi-ipopt", casadi_controller(exp), exp.settings))
    return runs


def has_limits(case: str, config_dir: str | None = None) -> bool:
    """True when ``limits/<case>.yaml`` exists in the packaged configs or in ``config_dir``
    (``limits=<case>`` then sets the case's state limits)."""
    import os

    dirs = [C.CONF_DIR] + ([config_dir] if config_dir else [])
    return any(os.path.isfile(os.path.join(d, "limits", f"{case}.yaml")) for d in dirs)


def provenance(cfg: Any) -> dict[str, Any]:
    """The package versions and the resolved config, for a summary.json."""
    from pinn_jax.runtime import runtime

    return {"versions": versions(), "runtime": runtime(),
            "config": OmegaConf.to_container(cfg, resolve=True)}


def compose_case(case: str, overrides: list[str] | None = None, config_name: str = "mpc",
                 config_dir: str | None = None) -> Any:
    """The composed config of ``case`` (``case/<case>.yaml`` from the packaged configs or from
    a user's ``config_dir``) with Hydra ``overrides``."""
    return C.compose(config_name, [f"case={case}", *(overrides or [])], config_dir=config_dir)


__all__ = ["Experiment", "casadi_controller", "comparison_runs", "compose_case", "controller",
           "experiment", "has_limits", "load_model", "mpc_settings", "peer_unavailable", "pinn_dtype",
           "provenance", "versions"]
