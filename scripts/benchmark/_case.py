"""One case of the benchmark: its name, experiment and options, and what its sections share
(the shipped model in float64, the RK4 sub-step count, the shipped PINN dtype)."""

from __future__ import annotations

import argparse
import functools

import jax.numpy as jnp

from pinn_jax.cli import setup
from pinn_jax.model import PINNModel


class Case:
    """A case as the sections see it: ``name`` (``cstr``), ``exp`` (the composed
    ``setup.Experiment``) and ``args`` (the command line)."""

    def __init__(self, name: str, args: argparse.Namespace) -> None:
        self.name = name
        self.args = args
        self.exp = setup.experiment(setup.compose_case(name, list(getattr(args, "set", [])),
                                                       config_dir=args.config_dir))

    @functools.cached_property
    def model(self) -> PINNModel:
        """The case's model (its config's ``model_dir``) in float64, loaded once."""
        return setup.load_model(self.exp, dtype=jnp.float64)

    @property
    def rk4_substeps(self) -> int:
        """``mpc.rk4_substeps``: the RK4 sub-steps per sampling step of the true-model MPC."""
        return rk4_substeps(self.exp)


def rk4_substeps(exp: setup.Experiment) -> int:
    """``mpc.rk4_substeps`` of an experiment."""
    return int(exp.rk4_substeps)


def pinn_dtype(exp: setup.Experiment) -> str:
    """``mpc.pinn_dtype`` of an experiment: the PINN-MPC's shipped predictor dtype."""
    return str(exp.pinn_dtype)
