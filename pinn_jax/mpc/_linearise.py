"""The horizon linearised at a plan: the predictor's Jacobians at the P nodes in one batched
call, chained over the horizon (``linearise``), and the residual's Jacobian along them."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from pinn_jax._types import Array
from pinn_jax.mpc._input_map import horizon_inputs, inputs_and_jacobian
from pinn_jax.mpc._settings import MPCSettings, Predictor


class Linearisation(NamedTuple):
    """The horizon linearised at decisions d around the nodes (the states at the start of each
    step at which the predictor is linearised): inputs U (M, nu), the predicted states xs
    (P, nx) at d, and their sensitivities dU/dd (M, nu, n) and dxs/dd (P, nx, n), n = M nu."""

    U: Array
    xs: Array
    dU: Array
    dxs: Array


def node_jacobians(predictor: Predictor, nodes: Array, Up: Array
                   ) -> tuple[Array, Array, Array]:
    """The predictor and its Jacobians at the P nodes (P, nx) under Up (P, nu), in one batched
    call: values (P, nx), d x_next / d x (P, nx, nx) and d x_next / d u (P, nx, nu).  Reverse
    mode, one cotangent per state."""

    def one(x, u):
        xn, vjp = jax.vjp(predictor, x, u)
        A, B = jax.vmap(vjp)(jnp.eye(xn.shape[-1], dtype=xn.dtype))
        return xn, A, B

    F, A, B = jax.vmap(one)(nodes, Up)
    dt = nodes.dtype
    return F.astype(dt), A.astype(dt), B.astype(dt)


def linearise(predictor: Predictor, d: Array, x0: Array, u_prev: Array, nodes: Array,
              s: MPCSettings, batched: bool = False) -> Linearisation:
    """Linearise the horizon at decisions d (M, nu) around ``nodes`` (P, nx), ``nodes[0]`` =
    x0 (multiple-shooting linearisation, condensed):

        x_{j+1} = F_j + A_j (x_j - s_j) + B_j (Up_j(d') - Up_j(d)),   x_0 = x0,

    so the states at d are exact when the nodes are the predicted trajectory (single
    shooting) and close the gaps F_j - s_{j+1} otherwise.  The network is evaluated once, at
    the P nodes in one batch; the chain over the horizon is (nx x nx) products only.
    ``batched``: built to run under ``vmap`` (see ``_chain``)."""
    U, dU = inputs_and_jacobian(d, u_prev, jnp.asarray(s.u_lo), jnp.asarray(s.u_hi),
                                jnp.asarray(s.du_max))
    Up = horizon_inputs(U, s.P).astype(nodes.dtype)
    if jacobian_mode(s, nodes.shape[-1], predictor) == "forward":
        return forward_linearisation(predictor, nodes, Up, x0, U, dU, s.P)
    F, A, B = node_jacobians(predictor, nodes, Up)
    return chain_linearisation(F, A, B, nodes, x0, U, dU, s.P, batched)


def jacobian_mode(s: MPCSettings, nx: int, predictor: Predictor | None = None) -> str:
    """How ``linearise`` differentiates the predictor: ``s.jacobian`` (``"reverse"``: the full
    Jacobians at every node, one cotangent per state, batched over the nodes; ``"forward"``:
    the M nu decision tangents and the node gap carried along the horizon, a scan over the
    steps), or for ``"auto"`` forward when its M nu + 1 tangents are fewer than the nx
    cotangents of reverse mode and the ``predictor`` (when given) has a forward derivative
    (an adaptive integrator's solve has a reverse one only).  At 20 states and 13 tangents
    forward mode took 0.73x the reverse step on the PINN and 0.86x on RK4."""
    if s.jacobian != "auto":
        return str(s.jacobian)
    if not s.M * len(s.u_lo) + 1 < nx:
        return "reverse"
    return "forward" if predictor is None or _has_jvp(predictor, nx, len(s.u_lo)) else "reverse"


def _has_jvp(predictor: Predictor, nx: int, nu: int) -> bool:
    """Whether ``predictor(x, u)`` traces as ``forward_linearisation`` uses it: linearised,
    its tangent map vmapped (a ``custom_vjp``, such as an adaptive solve's, does not)."""
    x, u = jnp.ones((nx,)), jnp.ones((nu,))

    def tangents(x, u):
        jvp = jax.linearize(predictor, x, u)[1]
        return jax.vmap(jvp, in_axes=(1, 1), out_axes=1)(jnp.stack([x, x], 1),
                                                          jnp.stack([u, u], 1))

    try:
        jax.eval_shape(tangents, x, u)
    except TypeError:
        return False
    return True


def forward_linearisation(predictor: Predictor, nodes: Array, Up: Array, x0: Array, U: Array,
                          dU: Array, P: int) -> Linearisation:
    """The ``Linearisation`` of ``linearise`` by forward mode: at node j the predictor is
    linearised once and pushes the n decision tangents S_j (nx, n) and the gap x_j - s_j
    together, x_{j+1} = F_j + A_j (x_j - s_j) + B_j G_j dd, S_{j+1} = A_j S_j + B_j G_j;
    the same chain as the reverse-mode one, without forming A_j (nx, nx)."""
    dt = nodes.dtype
    G = horizon_inputs(dU, P).astype(dt)
    n, nu = G.shape[-1], Up.shape[-1]

    def body(carry, inp):
        x, S = carry
        s_j, u_j, G_j = inp
        F_j, jvp = jax.linearize(predictor, s_j, u_j)
        tx = jnp.concatenate([(x - s_j)[:, None], S], axis=1)
        tu = jnp.concatenate([jnp.zeros((nu, 1), dt), G_j], axis=1)
        T = jax.vmap(jvp, in_axes=(1, 1), out_axes=1)(tx, tu).astype(dt)
        xn = F_j.astype(dt) + T[:, 0]
        return (xn, T[:, 1:]), (xn, T[:, 1:])

    init = (x0.astype(dt), jnp.zeros((nodes.shape[-1], n), dt))
    _, (xs, dxs) = jax.lax.scan(body, init, (nodes, Up, G))
    return Linearisation(U, xs, dU, dxs)


def chain_linearisation(F: Array, A: Array, B: Array, nodes: Array, x0: Array, U: Array,
                        dU: Array, P: int, batched: bool = False) -> Linearisation:
    """The ``Linearisation`` from the predictor's values F (P, nx) and Jacobians A (P, nx, nx),
    B (P, nx, nu) at the nodes (P, nx) (``node_jacobians``), the inputs U (M, nu) and dU/dd
    (M, nu, n) (``inputs_and_jacobian``): the chain of ``linearise`` over the P steps from
    x0.  ``batched=True`` chains by (nx x nx) products only (no triangular solve)."""
    dUp = horizon_inputs(dU, P)
    xs, dxs = _chain(F, A, B, nodes, x0.astype(nodes.dtype), dUp.astype(nodes.dtype), batched)
    return Linearisation(U, xs, dU, dxs)


_TRIANGULAR_MAX = 256  # P * nx up to which the chain of one problem is a triangular solve


def _chain(F: Array, A: Array, B: Array, nodes: Array, x0: Array, G: Array,
           batched: bool = False) -> tuple[Array, Array]:
    """States (P, nx) and sensitivities (P, nx, n) of x_{j+1} = F_j + A_j (x_j - s_j) +
    B_j G_j dd from x_0 = x0.

    One problem (``batched=False``): one unit lower-triangular solve with the (P nx)^2 matrix
    I - subdiag(A_1..A_{P-1}) for small problems (fastest alone), else a scan.  For a batch of
    problems (``batched=True``, under ``vmap``) the (nx x nx) products along the horizon,
    unrolled up to P = 64 (batched, they cost a third of the triangular solves), else a scan."""
    P, nx = F.shape
    BG = jnp.einsum("pij,pjk->pik", B, G)
    if not batched and P * nx <= _TRIANGULAR_MAX:
        c = (F - jnp.einsum("pij,pj->pi", A, nodes)).at[0].add(A[0] @ x0)
        shift = jnp.eye(P, k=-1, dtype=A.dtype)
        T = jnp.eye(P * nx, dtype=A.dtype) - jnp.einsum(
            "pij,pq->piqj", A.at[0].set(0.0), shift).reshape(P * nx, P * nx)
        rhs = jnp.concatenate([c.reshape(-1, 1), BG.reshape(P * nx, -1)], axis=1)
        sol = jax.scipy.linalg.solve_triangular(T, rhs, lower=True, unit_diagonal=True)
        return sol[:, 0].reshape(P, nx), sol[:, 1:].reshape(P, nx, -1)

    def body(carry, inp):
        x, S = carry
        Fj, Aj, sj, BGj = inp
        xn = Fj + Aj @ (x - sj)
        Sn = Aj @ S + BGj
        return (xn, Sn), (xn, Sn)

    init = (x0, jnp.zeros((nx, G.shape[-1]), F.dtype))
    if not batched or P > 64:
        _, (xs, dxs) = jax.lax.scan(body, init, (F, A, nodes, BG))
        return xs, dxs
    carry, xs, dxs = init, [], []
    for j in range(P):
        carry, (xn, Sn) = body(carry, (F[j], A[j], nodes[j], BG[j]))
        xs.append(xn)
        dxs.append(Sn)
    return jnp.stack(xs), jnp.stack(dxs)


def residual_jacobian(res_plan: Callable[[Array, Array], Array], lin: Linearisation
                      ) -> tuple[Array, Array]:
    """r (m,) and dr/dd (m, n) of the network-free residual ``res_plan(U, xs)`` (for example
    ``plan_residual``'s) along the linearisation's sensitivities."""
    r, jvp = jax.linearize(res_plan, lin.U, lin.xs)
    jac = jax.vmap(jvp, in_axes=(-1, -1), out_axes=-1)(lin.dU, lin.dxs)
    return r, jac
