"""JAX functions as CasADi functions: a small symbolic shim over jaxprs.

A process model's physics is written once, as plain JAX functions such as ``f(x, z, u, p)``;
the CasADi peer NMPC needs the same functions as CasADi ``SX`` expressions.  ``to_casadi``
traces the function to a jaxpr (``jax.make_jaxpr`` on float64 inputs, under a thread-local
``jax.enable_x64(True)``; the global configuration is left alone) and interprets the jaxpr's
equations on CasADi symbols, so nobody writes CasADi code by hand.

How it works: every jaxpr value is a NumPy array of the jaxpr variable's shape, either numeric
(a constant: literals, captured arrays, anything computed from constants only) or of dtype
``object`` holding one CasADi ``SX`` scalar per element.  An equation whose inputs are all
constant is folded to numbers (in NumPy where that is exact: index arithmetic, data movement,
+ - * /; otherwise by JAX itself through ``primitive.bind``), whatever its primitive.  An
equation with a symbolic input is mapped to CasADi: elementwise primitives element by element
(``casadi.exp``, ``casadi.if_else`` ...), structural ones (reshape, slice, concatenate,
transpose, broadcast ...) as NumPy operations on the object arrays, ``gather``/``scatter``/
``pad``/``dynamic_slice`` with constant indices by running the primitive in JAX on element ids
(``scatter-add``: on its 0/1 Jacobian), reductions and ``dot_general`` as sums of products.
Nested jaxprs (``jit``, ``custom_jvp_call``, ``custom_vjp_call``, ``checkpoint``, ``cond``
branches, ``scan``/``while`` bodies) are interpreted recursively; for custom derivatives the
primal function is used and CasADi differentiates it.  Everything becomes scalar SX
expressions, which suits models with tens of states, not large arrays.

Supported with symbolic operands: add sub mul div neg max min pow integer_pow sqrt rsqrt cbrt
exp exp2 log log1p expm1 tanh sinh cosh asinh acosh atanh sin cos tan asin acos atan atan2 abs
sign square logistic erf erf_inv floor ceil rem; lt le gt ge eq ne, and or not (booleans),
select_n, clamp, convert_element_type; broadcast_in_dim reshape squeeze expand_dims concatenate
stack slice rev transpose dynamic_slice dynamic_update_slice gather scatter scatter-add pad
(constant indices); reduce_sum reduce_max reduce_min reduce_prod reduce_and reduce_or;
dot_general; copy copy_p stop_gradient optimization_barrier; jit pjit closed_call core_call
remat/checkpoint custom_jvp_call custom_vjp_call; cond (a traced predicate evaluates every branch
and picks with ``if_else``), scan (unrolled), while (unrolled, only when the loop condition is a
constant at every iteration, e.g. a counter); debug_print/debug_callback are dropped.

Not supported (``UnsupportedOperation`` naming the primitive): data-dependent structure, i.e.
indices or ``while`` conditions that depend on the inputs; sort, argmax/argmin, cumsum and the
other cumulative ops, round, integer division or bitwise ops on traced integers, complex numbers,
random numbers, callbacks that return values, linear algebra primitives (``jnp.linalg.solve``
lowers to ``lu``) and anything else not listed.  Known semantic differences: CasADi simplifies
``x != x`` to false (so NaN checks like ``jnp.isnan`` on a symbol are always false), ``max``/
``min`` follow ``fmax``/``fmin`` (NaN is ignored, not propagated), and ``stop_gradient`` is the
identity (CasADi differentiates through it).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax.symbolic._interpreter import HIGHER_ORDER, MAX_WHILE_ITERATIONS, eval_jaxpr
from pinn_jax.symbolic._primitives import RULES
from pinn_jax.symbolic._values import (
    INSTALL_HINT,
    Ctx,
    UnsupportedOperation,
    import_casadi,
    new_array,
    to_sym,
)


def supported_primitives() -> tuple[str, ...]:
    """Names of the JAX primitives the shim converts when an operand is symbolic (sorted)."""
    return tuple(sorted({*RULES, *HIGHER_ORDER}))


def to_casadi(fn: Callable[..., Any], arg_shapes: Sequence[int], name: str = "f", *,
              casadi_module: Any = None) -> Any:
    """``casadi.Function(name, [SX.sym (n_i,) ...], [(m, 1) output])`` computing ``fn``.

    ``fn`` takes ``len(arg_shapes)`` 1-D float64 arrays of lengths ``arg_shapes`` (0 allowed) and
    returns a 1-D array of length m or a scalar (m = 1); parameters are closed over by the caller.
    Raises ``UnsupportedOperation`` for a primitive the shim cannot express, ``ValueError`` for
    bad shapes or outputs, ``ImportError`` when CasADi is missing.
    """
    ca = casadi_module if casadi_module is not None else import_casadi()
    sizes = [int(n) for n in arg_shapes]
    if any(n < 0 for n in sizes) or len(sizes) != len(arg_shapes):
        raise ValueError(f"to_casadi: arg_shapes must be lengths >= 0, got {tuple(arg_shapes)}")
    label = f"{name!r} ({getattr(fn, '__qualname__', type(fn).__name__)})"
    ctx = Ctx(ca, label)
    with jax.enable_x64(True):  # thread-local, for this conversion only
        specs = [jax.ShapeDtypeStruct((n,), jnp.float64) for n in sizes]
        closed = jax.make_jaxpr(fn)(*specs)
        if len(closed.jaxpr.outvars) != 1:
            raise ValueError(f"to_casadi: {label} must return one array, it returns "
                             f"{len(closed.jaxpr.outvars)} (a tuple or pytree?)")
        if np.dtype(closed.jaxpr.outvars[0].aval.dtype).kind == "c":
            raise ValueError(f"to_casadi: {label} returns complex numbers; CasADi SX is real")
        syms = [ca.SX.sym(f"i{k}", n) for k, n in enumerate(sizes)]
        args = [new_array((n,), (s[j] for j in range(n))) for s, n in zip(syms, sizes, strict=True)]
        (out,) = eval_jaxpr(ctx, closed.jaxpr, closed.consts, args)
    if out.ndim > 1:
        raise ValueError(f"to_casadi: {label} must return a 1-D array or a scalar, got shape {out.shape}")
    flat = to_sym(ctx, out).reshape(-1)
    expr = ca.vertcat(*flat) if flat.size else ca.SX(0, 1)
    return ca.Function(name, syms, [expr])


__all__ = ["INSTALL_HINT", "MAX_WHILE_ITERATIONS", "UnsupportedOperation", "import_casadi",
           "supported_primitives",
           "to_casadi"]
