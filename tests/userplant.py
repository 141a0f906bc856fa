"""A small user plant for the tests, outside pinn_jax: two coupled first-order lags (linear),
two inputs, seconds."""

from __future__ import annotations

import jax.numpy as jnp

import pinn_jax as pj

A = ((-0.10, 0.02), (0.03, -0.08))  # 1/s
B = ((0.05, 0.01), (0.00, 0.04))  # state units per (input unit s)


def rhs(x, z, u, p):
    del z
    a = jnp.asarray(A) * p["speed"]
    return a @ x + jnp.asarray(B) @ u


def make() -> pj.System:
    return pj.System(
        name="lags", description="two coupled lags", state_names=("y1", "y2"),
        state_units=("m", "m"), input_names=("q1", "q2"), input_units=("l/s", "l/s"), n_diff=2,
        f=rhs, g=None, params={"speed": 1.0}, x_lo=(0.0, 0.0), x_hi=(2.0, 2.0), u_lo=(0.0, 0.0),
        u_hi=(4.0, 4.0), du_max=(0.5, 0.5), dt=2.0, t_max=2.0, x_nominal=(0.5, 0.5),
        u_nominal=(0.9, 0.6), noise_std=(0.002, 0.002), time_unit="s")


def make_nan_above() -> pj.System:
    """The plant with a model that is not finite for q1 > 3 (a broken user model)."""
    def bad(x, z, u, p):
        return jnp.where(u[0] > 3.0, jnp.nan, rhs(x, z, u, p))

    import dataclasses

    return dataclasses.replace(make(), name="lags_nan", f=bad)


def not_a_system():
    return {"name": "lags"}


def make_spare() -> pj.System:
    """The plant with a parameter its equations do not use (``spare``)."""
    import dataclasses

    return dataclasses.replace(make(), name="lags_spare", params={"speed": 1.0, "spare": 2.0})
