"""Closed-loop MPC on a noisy plant, on any controller (``python -m pinn_jax.mpc`` runs it from
a config: ``pinn_jax.cli.mpc``).

The plant is the reference integration (``pj.reference.simulate``, accurate settings).  The
controller sees ``x_measured[k] = x_plant[k] + noise[k]`` with the noise drawn once, up front,
from ``np.random.default_rng(seed).normal(0, system.noise_std, (N, nx))``.  Writes
``summary.json`` and ``closed_loop.npz`` (``save``).  Several states may be tracked at once:
``setpoint`` holds one column per tracked state, and the ISE / IAE are summed over them
(``ise_per_output`` / ``iae_per_output`` give each).

The control policy is written once, for NumPy and JAX alike, and the sequential loop
(``run``), the batched loop (``pinn_jax.scenarios.run_batch``) and the differentiable loop
(``pinn_jax.scenarios.make_closed_loop_cost``) all call it: ``filter_offset`` (the
offset-free disturbance estimate), ``accept`` (whether a solve is used), ``fallback_input``
and ``next_move`` (the move applied and the warm start carried on), ``step_record``.  A step
whose measurement is not finite, whose solve returns a non-finite or infeasible move, whose
predictions diverge, or whose solve hit its iteration cap with a worse objective than the
previous plan shifted by one step falls back to that shifted plan (or, at the first step,
holds the last input); it is flagged in the records and counted in ``fallbacks``
(``solver_failures`` counts those of them with a finite measurement).  Steps stopped by the
iteration cap are counted in ``not_converged`` either way.

With a ``guard`` on the controller (``make_guard``: the PINN-MPC's error bound checked each
sample, ``pinn_jax.certify``) a sample whose planned horizon's bound exceeds the tolerance
is solved on an error-controlled true model, warm-started from the PINN's plan; the records
hold ``guard_bound`` (bound over tolerance) and ``guard_active``, the summary
``guard_steps`` and ``guard_bound_max``.  A predictor that fails with an error (an
integrator's linear solver raising) or returns non-finite states is counted in
``predictor_failures`` and its step falls back as above; it never stops the loop.

One sample of the policy is ``cycle`` (on a ``Loop`` from ``build_loop``, from the state
``start`` gives): the sequential loop and the plant-network service (``pinn_jax.opcua``) call it.

One summary builder (``summarise``; ``single`` for one scenario) gives ``summary.json`` and
``scenarios.json`` the same figures under the same names (``SUMMARY_KEYS``).

With state limits in the settings (``MPCSettings.x_min`` / ``x_max``) the summary reports how
far the plant's true state went beyond them (``state_violation_max``, in state units, and
``state_violation_steps``) and the same for the predicted plans of the solves
(``predicted_state_violation_*``, with the disturbance estimate); the limits are enforced by
the MPC's exact penalty when ``state_penalty > 0`` and only reported otherwise.

With ``measured`` (the indices of the measured states) and an ``estimator``
(``pinn_jax.estimation.EstimatorSettings``), the controller sees only the measured states; an
EKF or MHE on the controller's own predictor estimates the full state (and, with
``settings.offset_free``, an output disturbance on each measured state, which the MPC carries
as its offset), and the MPC starts from the estimate.  A non-finite measurement is then skipped
by the estimator (predict only, flagged in ``estimator_skipped``) and the MPC still solves from
the prediction.  The summary reports ``estimation_rmse`` (per state, the RMS of the estimate
minus the plant's true state; without an estimator the estimate is the measurement).
"""

from pinn_jax.closed_loop._controllers import (
    TRUE_INTEGRATORS,
    Controller,
    casadi_controller,
    casadi_pinn_controller,
    pinn_controller,
    true_controller,
    true_controller_on,
    true_integrator,
)
from pinn_jax.closed_loop._cycle import (
    Loop,
    LoopState,
    build_loop,
    compile_loop,
    cycle,
    new_records,
    plant_step,
    start,
)
from pinn_jax.closed_loop._guard import (
    FALLBACKS,
    Guard,
    GuardSettings,
    bound_ratio,
    guard_decision,
    lower_objective,
    make_guard,
)
from pinn_jax.closed_loop._guard import tolerance as guard_tolerance
from pinn_jax.closed_loop._guard import validate as validate_guard
from pinn_jax.closed_loop._policy import (
    FEASIBILITY_TOL,
    InputLimits,
    Move,
    accept,
    fallback_input,
    feasible,
    filter_offset,
    input_limits,
    namespace,
    next_move,
    no_solve,
    step_record,
    warm_start,
)
from pinn_jax.closed_loop._run import (
    check_tracking,
    initial_state,
    other_offset_mode,
    run,
    save,
    setpoint_schedule,
)
from pinn_jax.closed_loop._summary import (
    AGGREGATED,
    DESCRIPTION,
    PER_RUN,
    SUMMARY_KEYS,
    move_cost,
    single,
    state_limits,
    summarise,
)

__all__ = [
    "Loop",
    "LoopState",
    "build_loop",
    "compile_loop",
    "cycle",
    "new_records",
    "plant_step",
    "start",
    "AGGREGATED",
    "FALLBACKS",
    "Guard",
    "GuardSettings",
    "bound_ratio",
    "guard_decision",
    "guard_tolerance",
    "lower_objective",
    "make_guard",
    "true_controller_on",
    "validate_guard",
    "DESCRIPTION",
    "FEASIBILITY_TOL",
    "PER_RUN",
    "SUMMARY_KEYS",
    "TRUE_INTEGRATORS",
    "Controller",
    "InputLimits",
    "Move",
    "accept",
    "casadi_controller",
    "casadi_pinn_controller",
    "check_tracking",
    "fallback_input",
    "feasible",
    "filter_offset",
    "initial_state",
    "input_limits",
    "move_cost",
    "namespace",
    "next_move",
    "no_solve",
    "other_offset_mode",
    "pinn_controller",
    "run",
    "save",
    "setpoint_schedule",
    "single",
    "state_limits",
    "step_record",
    "summarise",
    "true_controller",
    "true_integrator",
    "warm_start",
]
