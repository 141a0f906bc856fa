"""Many closed loops in one jitted program: ``run_batch`` (``python -m pinn_jax.scenarios``
runs it from a config: ``pinn_jax.cli.scenarios``).

A batch of N scenarios (``ScenarioSet``: start states, previous inputs, setpoint schedules,
measurement noise and, optionally, plant parameters per scenario) runs as ``vmap`` over the
scenarios and ``lax.scan`` over the steps, the MPC step (``mpc.make_batch_step``: the other
starts of the multi-start only for the scenarios whose warm solution triggers them) and the
plant step both inside.  Scenario i follows exactly the closed loop of
``closed_loop.run`` with the same noise: the same control policy (``closed_loop``'s
``filter_offset``, ``accept``, ``next_move``: the offset-free filter and the fallback rules,
a non-finite measurement or solve, an infeasible move, a solve stopped by its iteration cap
with a worse objective than the shifted plan), decided per scenario.  Scenarios run in
chunks of ``chunk`` (memory is bounded by the chunk; the last chunk is padded and the padding
dropped).  The summary (``summarise``) has the figures and names of ``summary.json``; the old
names of ``scenarios.json`` stay readable for one release (``DEPRECATED``).

The plant: ``run_batch`` takes any integrator (default the accurate one, the sequential
loop's); the CLI's default is the ``checked`` plant (``plant_integrator``: explicit RK4,
``check_plant`` against the accurate integrator on the visited states, ``CHECK_TOL``).
``make_closed_loop_cost`` is the differentiable closed loop of ``pinn_jax.tune``.
"""

from pinn_jax.closed_loop import move_cost
from pinn_jax.scenarios._cost import make_closed_loop_cost
from pinn_jax.scenarios._loop import (
    DEPRECATED,
    make_batch_loop,
    run_batch,
    summarise,
    with_deprecated_names,
)
from pinn_jax.scenarios._plant import (
    CHECK_TOL,
    CHECKED_SUBSTEPS,
    PLANTS,
    PlantCheckWarning,
    check_plant,
    describe,
    plant_integrator,
    warn_if_failed,
)
from pinn_jax.scenarios._sets import (
    ScenarioSet,
    from_seeds,
    noise_of_seed,
    randomized,
    steady_state_map,
)

__all__ = [
    "CHECKED_SUBSTEPS",
    "CHECK_TOL",
    "DEPRECATED",
    "PLANTS",
    "PlantCheckWarning",
    "ScenarioSet",
    "check_plant",
    "describe",
    "from_seeds",
    "make_batch_loop",
    "make_closed_loop_cost",
    "move_cost",
    "noise_of_seed",
    "plant_integrator",
    "randomized",
    "run_batch",
    "steady_state_map",
    "summarise",
    "warn_if_failed",
    "with_deprecated_names",
]
