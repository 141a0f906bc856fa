"""What the pieces of an MPC step share (``StepParts``: the predictor, the settings, the domain
function) and the solve of one problem from one start with the configured solver."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from pinn_jax._types import Array
from pinn_jax.mpc._input_map import plan_decisions, plan_inputs
from pinn_jax.mpc._linearise import linearise, residual_jacobian
from pinn_jax.mpc._objective import Problem, penalty_offset, plan_horizon, plan_residual, step_starts
from pinn_jax.mpc._settings import DomainFn, MPCSettings, Predictor
from pinn_jax.mpc._solvers import (
    Iteration,
    SolveInfo,
    compacted_while,
    gn_iteration,
    gn_settings,
    rti_iteration,
    solve_jaxopt,
)


class StepParts(NamedTuple):
    """The fixed pieces of an MPC step: ``predictor`` (x, u) -> x_next, the settings, the
    trained domain's ``domain_fn`` (or None) and ``batched`` (built to run under ``vmap``: the
    linearisation's chain and the Gauss-Newton loop take their batched forms)."""

    predictor: Predictor
    settings: MPCSettings
    domain_fn: DomainFn | None = None
    batched: bool = False

    @property
    def shape(self) -> tuple[int, int]:
        """The decisions' shape (M, nu)."""
        return (self.settings.M, len(self.settings.u_lo))

    @property
    def iterative(self) -> bool:
        """The solve runs as ``Iteration`` pieces (``rti`` mode or the ``gn`` solver)."""
        return self.settings.mode == "rti" or self.settings.solver == "gn"

    @property
    def on_bounds(self) -> bool:
        return self.settings.multistart == "on_bounds"

    @property
    def warm_first(self) -> bool:
        """The warm start is solved alone first (with ``on_bounds`` the other starts only
        when it triggers them; in ``rti`` mode always)."""
        s = self.settings
        return (self.on_bounds and s.polish > 1) or s.mode == "rti"

    @property
    def n_fixed(self) -> int:
        """The starts always polished: the warm start, hold and the centre ramp."""
        s = self.settings
        return min(s.polish, 3, s.starts)

    @property
    def offset(self) -> float:
        """The constant of J's least-squares form (``penalty_offset``)."""
        return penalty_offset(self.settings, len(self.settings.alpha))


def residual_fn(parts: StepParts, d: Array, problem: Problem) -> Array:
    """J's residual for decisions d (M, nu) of ``problem``: one rollout of the predictor."""
    s = parts.settings
    U, _, xs = plan_horizon(d, problem.x, problem.u_prev, parts.predictor, s)
    return plan_residual(s, parts.domain_fn, problem)(U, xs)


def start_value(parts: StepParts, d0: Array, problem: Problem) -> Array:
    """J (plus the least-squares constant) at decisions d0."""
    return jnp.sum(residual_fn(parts, d0, problem) ** 2)


def rollout_nodes(parts: StepParts, problem: Problem, d: Array) -> Array:
    """The linearisation nodes of decisions d: the states at the start of each step of their
    rollout (P, nx)."""
    xs = plan_horizon(d.reshape(parts.shape), problem.x, problem.u_prev, parts.predictor,
                      parts.settings)[2]
    return step_starts(problem.x, xs)


def warm_decisions(parts: StepParts, u_prev: Array, U_warm: Array) -> Array:
    """The decisions (M, nu) of the warm plan U_warm (M, nu) after u_prev (nu,)."""
    return plan_decisions(U_warm, u_prev, parts.settings)


def problem_iteration(parts: StepParts, problem: Problem) -> Iteration:
    """The iterative solve of ``problem`` (``rti`` mode or the ``gn`` solver) as pieces."""
    s, predictor = parts.settings, parts.predictor
    x0, u_prev = problem.x, problem.u_prev
    res_plan = plan_residual(s, parts.domain_fn, problem)

    def lin_fn(d, nodes):
        return linearise(predictor, d, x0, u_prev, nodes, s, parts.batched)

    if s.mode == "rti":
        return rti_iteration(lin_fn, res_plan, lambda d: plan_inputs(d, u_prev, s),
                             lambda d0: rollout_nodes(parts, problem, d0), parts.shape, s)

    def evaluate(d):
        U, _, xs = plan_horizon(d, x0, u_prev, predictor, s)
        return res_plan(U, xs), xs

    def jacobian(d, xs):
        return residual_jacobian(res_plan, lin_fn(d, step_starts(x0, xs)))[1]

    return gn_iteration(evaluate, jacobian, parts.shape, gn_settings(s), parts.batched)


def solve_one(parts: StepParts, d0: Array, problem: Problem, nodes: Array | None = None
              ) -> tuple[Array, SolveInfo]:
    """The solve of ``problem`` from decisions d0 (M, nu) (in ``rti`` mode linearised around
    ``nodes`` (P, nx), None: a rollout of d0): the decisions and their ``SolveInfo``."""
    s = parts.settings
    if parts.iterative:
        it = problem_iteration(parts, problem)
        return it.out(jax.lax.while_loop(it.cond, it.body, it.init(d0, nodes)))
    d, (val, it, conv, start) = solve_jaxopt(lambda d: start_value(parts, d, problem), d0, s)
    return d, SolveInfo(val, it, conv, start,
                        plan_horizon(d, problem.x, problem.u_prev, parts.predictor, s)[2])


def solve_batch(parts: StepParts, d0s: Array, problems: Problem, nodes: Array | None,
                capacity: int) -> tuple[Array, SolveInfo]:
    """``solve_one`` for N problems (leading axis N on ``d0s``, ``problems`` and ``nodes``),
    the iterations compacted (``compacted_while``) for the iterative solvers."""
    if not parts.iterative:
        return jax.vmap(lambda d0, p, nd: solve_one(parts, d0, p, nd))(d0s, problems, nodes)
    st = jax.vmap(lambda p, d0, nd: problem_iteration(parts, p).init(d0, nd))(
        problems, d0s, nodes)
    st = compacted_while(lambda p: problem_iteration(parts, p), problems, st, capacity)
    return jax.vmap(lambda p, st: problem_iteration(parts, p).out(st))(problems, st)
