"""The controllers a closed loop can run: the PINN, the nonlinear model on a chosen integrator,
and the CasADi + IPOPT peer."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

from pinn_jax import mpc, reference
from pinn_jax._types import Array
from pinn_jax.systems.base import System

# inside the MPC a failed integration gives NaN states (a plan the solver rejects), not an error
TRUE_INTEGRATORS = {
    "accurate": reference.ACCURATE._replace(throw=False),
    "fast": reference.Integrator(solver="kvaerno5", fixed_steps=5, rtol=1e-10, atol=1e-10,
                                 throw=False),
    "stiff": reference.Integrator(solver="kvaerno5", rtol=1e-8, atol=1e-10, throw=False),
}


class Controller(NamedTuple):
    """A model to control with: its one-step predictor, its trained-domain measure (or None),
    and its name; ``make_step(settings)`` builds its MPC step when it is not
    ``mpc.make_step`` on the predictor (the CasADi peer); ``guard`` (a ``closed_loop.Guard``
    or None) checks each plan's error bound and names the fallback."""

    predictor: Callable[[Array, Array], Array]
    domain_fn: Callable[[Array, Array], Array] | None
    name: str
    make_step: Callable[[mpc.MPCSettings], Callable] | None = None
    guard: Any = None


def pinn_controller(model) -> Controller:
    """The PINN as the MPC's predictor (``model.step``: t = dt, recursive)."""
    return Controller(model.step, model.domain_excess, "pinn")


def true_integrator(integrator: str = "fast", rk4_substeps: int = 0) -> reference.Integrator:
    """The true-model MPC's integrator ``"accurate"``, ``"fast"`` (Kvaerno5, 5 fixed steps),
    ``"stiff"`` (adaptive Kvaerno5, rtol 1e-8: error-controlled and implicit) or ``"rk4"``
    (explicit RK4 with ``rk4_substeps`` equal steps per sampling step); failures give NaN
    states, not errors."""
    if integrator == "rk4":
        if int(rk4_substeps) < 1:
            raise ValueError(f"mpc.rk4_substeps={rk4_substeps!r}: must be >= 1")
        return reference.Integrator(solver="rk4", fixed_steps=int(rk4_substeps), throw=False)
    if integrator not in TRUE_INTEGRATORS:
        raise ValueError(f"mpc.true_integrator={integrator!r}: must be one of "
                         f"{sorted([*TRUE_INTEGRATORS, 'rk4'])}")
    return TRUE_INTEGRATORS[integrator]


def true_controller(system: System, integrator: str = "fast", rk4_substeps: int = 0
                    ) -> Controller:
    """The nonlinear model (reference integration with ``true_integrator(integrator,
    rk4_substeps)``) as the MPC's predictor."""
    integ = true_integrator(integrator, rk4_substeps)
    name = f"true[rk4x{int(rk4_substeps)}]" if integrator == "rk4" else f"true[{integrator}]"
    return true_controller_on(system, integ, name)


def true_controller_on(system: System, integ: reference.Integrator, name: str) -> Controller:
    """The nonlinear model on the integrator ``integ`` as the MPC's predictor, named ``name``."""
    return Controller(_true_predictor(system, integ), None, name)


@functools.lru_cache(maxsize=16)
def _true_predictor(system: System, integ: reference.Integrator) -> Callable:
    """One predictor object per (system, integrator), so that runs share compiled steps."""
    return lambda x, u: reference.simulate(system, x, u, system.dt, integrator=integ)


def casadi_controller(system: System, elements: int = 2, degree: int = 3) -> Controller:
    """The peer NMPC: CasADi + IPOPT on the nonlinear model by Radau collocation
    (``pinn_jax.casadi_nmpc``); its one-step predictor (for offset-free estimates) is the fast
    reference integration.  Raises ``ImportError`` without CasADi and ``UnsupportedOperation``
    (a ``ValueError``) when the system's physics cannot be traced to CasADi, before any work."""
    from pinn_jax import casadi_nmpc

    if not casadi_nmpc.available():
        raise ImportError(f"model=casadi needs CasADi with IPOPT: {casadi_nmpc.INSTALL_HINT}")
    casadi_nmpc.model_functions(system)  # fails here, naming the operation, if it cannot be traced
    return Controller(true_controller(system, "fast").predictor, None,
                      f"casadi[radau{degree}x{elements}]",
                      lambda s: casadi_nmpc.make_step(system, s, elements=elements,
                                                      degree=degree))


def casadi_pinn_controller(model) -> Controller:
    """The peer NMPC on the PINN: CasADi + IPOPT with the PINN's step as the model, by multiple
    shooting (``pinn_jax.casadi_nmpc.make_step(model=...)``); its one-step predictor is the
    PINN's.  Raises ``ImportError`` without CasADi."""
    from pinn_jax import casadi_nmpc

    if not casadi_nmpc.available():
        raise ImportError(f"model=casadi_pinn needs CasADi with IPOPT: {casadi_nmpc.INSTALL_HINT}")
    return Controller(model.step, model.domain_excess, "casadi[pinn]",
                      lambda s: casadi_nmpc.make_step(model.system, s, model=model))
