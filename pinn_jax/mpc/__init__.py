"""MPC for setpoint tracking, paper eq. (7), solved by gradient-based optimisation.

    J = sum_{j=1..P} sum_i alpha_i (x_ref_i - xhat_{k+j,i})^2 + sum_{i=0..M-1} sum_m beta_m dU_{k+i,m}^2
        [+ rho sum_j sum_i (e_ji + e_ji^2 / (2 w))]

over the next M inputs (held after the M-th move), with hard bounds u_lo <= U <= u_hi and hard
move limits |U_{k+i} - U_{k+i-1}| <= du_max from the applied input U_{k-1}.  The bracketed
term is the exact (L1 plus quadratic) penalty of soft state limits x_min <= xhat + d <= x_max:
e_ji is the excess of predicted state i at step j over its limits in units of the state's
range, rho = ``state_penalty``, w = ``state_penalty_width``; with rho above the constraint's
multiplier the limit holds exactly wherever it can be met, and an unsatisfiable limit still
gives finite, feasible inputs.  With ``state_penalty=0`` the limits are reported only.

Bounds plus move limits are not a box.  The decision variables are d in [-1, 1]^(M x nu) and
the inputs follow from them step by step,

    lo_i = max(u_lo, U_{i-1} - du_max),  hi_i = min(u_hi, U_{i-1} + du_max),
    U_i  = lo_i + (hi_i - lo_i) (d_i + 1) / 2,

so every d in the box gives a feasible sequence and every feasible sequence has such a d: any
iterate of a box-constrained solver is feasible, exactly.

Any predictor ``(x, u) -> x_next`` plugs in (the PINN's ``model.step`` or the reference
integration).  Gradients are exact.  The Gauss-Newton Jacobian comes from one batched
evaluation of the predictor's Jacobians at the P states of the rollout (``node_jacobians``,
reverse mode, nx cotangents) chained over the horizon by one triangular solve
(``linearise``): the same numbers as ``jax.jacfwd`` through the rollout, at a fraction of
its cost (no sequential pass with M nu tangents).
Solvers: jaxopt's L-BFGS-B (``"lbfgsb"``), jaxopt's projected gradient (``"pgd"``), and a
projected Gauss-Newton / Levenberg-Marquardt method on the least-squares form of J (``"gn"``).
Several starts (the shifted previous plan, hold, a ramp toward the centre of the input box,
ramps to the limits) are screened by their objective in parallel with ``vmap``; the first
``min(polish, 3)`` and the best of the others, ``polish`` in all, are then optimised in parallel
and the best result is kept: the CSTR problem has local optima at input corners, where a
warm-started local solver stays once it has arrived.  With ``multistart="on_bounds"`` the warm
start is solved alone first, and the other starts only when its solution touches an input
bound or its solve fails (``"always"``: every step).

``mode="rti"`` (real-time iteration) takes one damped Gauss-Newton step per sample, and up
to ``rti_iterations`` while a step still moves a decision by more than ``rti_tol``, instead of
solving to convergence: from the previous plan shifted by one step,
linearised around the previous prediction shifted the same way (multiple-shooting nodes, the
gaps closed over the following samples), with the same multi-start safeguard.

The parts live in private submodules (settings, input map, objective, linearisation, solvers,
multi-start, step, batch, solution map) and their public names are re-exported here.
``Problem`` is one problem's data (x, u_prev, x_ref, dist) as a pytree; ``solve_gn`` is the
projected Gauss-Newton solve on its own, which ``pinn_jax.estimation``'s MHE uses too.
"""

from pinn_jax.mpc._batch import make_batch_step, masked_blocks
from pinn_jax.mpc._input_map import (
    decision_to_inputs,
    feasibility,
    horizon_inputs,
    input_violations,
    inputs_and_jacobian,
    inputs_to_decision,
    shift_plan,
)
from pinn_jax.mpc._linearise import (
    Linearisation,
    chain_linearisation,
    forward_linearisation,
    jacobian_mode,
    linearise,
    node_jacobians,
    residual_jacobian,
)
from pinn_jax.mpc._multistart import at_box_bound, start_guesses
from pinn_jax.mpc._objective import (
    Problem,
    objective,
    penalty_offset,
    plan_horizon,
    plan_residual,
    predict_horizon,
    residual_vector,
    step_starts,
    tracking_residual,
)
from pinn_jax.mpc._settings import (
    MODES,
    MULTISTART,
    SOLVERS,
    DomainFn,
    MPCSettings,
    Predictor,
    has_state_bounds,
    state_bounds,
    state_excess,
    validate,
)
from pinn_jax.mpc._solution import TUNABLES, make_batch_solution, make_solution
from pinn_jax.mpc._solvers import GNSettings, SolveInfo, gn_step, solve_gn
from pinn_jax.mpc._step import StepOutput, make_step

__all__ = [
    "MODES",
    "MULTISTART",
    "SOLVERS",
    "TUNABLES",
    "DomainFn",
    "GNSettings",
    "Linearisation",
    "MPCSettings",
    "Predictor",
    "Problem",
    "SolveInfo",
    "StepOutput",
    "at_box_bound",
    "chain_linearisation",
    "decision_to_inputs",
    "feasibility",
    "gn_step",
    "has_state_bounds",
    "horizon_inputs",
    "input_violations",
    "inputs_and_jacobian",
    "inputs_to_decision",
    "forward_linearisation",
    "jacobian_mode",
    "linearise",
    "make_batch_solution",
    "make_batch_step",
    "masked_blocks",
    "make_solution",
    "make_step",
    "node_jacobians",
    "objective",
    "penalty_offset",
    "plan_horizon",
    "plan_residual",
    "predict_horizon",
    "residual_jacobian",
    "residual_vector",
    "shift_plan",
    "solve_gn",
    "start_guesses",
    "state_bounds",
    "state_excess",
    "step_starts",
    "tracking_residual",
    "validate",
]
