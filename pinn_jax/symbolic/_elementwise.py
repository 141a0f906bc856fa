"""Rules of the elementwise primitives: arithmetic, transcendental functions, comparisons,
logic, selection and dtype conversion."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from jax.extend.core import JaxprEqn

from pinn_jax.symbolic._values import Ctx, Value, const_value, is_sym, out_dtype, out_shape, to_sym


def map_elements(ctx: Ctx, shape: tuple[int, ...], ins: Sequence[Value], fn: Callable[..., Any]) -> Value:
    """Apply ``fn`` on SX scalars element by element (output ``shape``), broadcasting rank-0 operands."""
    arrs = np.broadcast_arrays(*[to_sym(ctx, v) for v in ins])
    out = np.empty(shape, dtype=object)
    for idx in np.ndindex(shape):
        r = fn(*(a[idx] for a in arrs))
        out[idx] = r if isinstance(r, ctx.ca.SX) else ctx.ca.SX(r)
    return out


def elementwise(make: Callable[[Any], Callable[..., Any]], *, floats_only: bool = False,
                 bools_only: bool = False) -> Callable[[Ctx, JaxprEqn, list[Value]], Value]:
    """Rule from ``make(casadi) -> scalar function``; optionally restricted by operand dtype."""

    def rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
        dtypes = [np.dtype(v.aval.dtype) for v in eqn.invars]
        if floats_only and any(np.issubdtype(d, np.integer) for d in dtypes + [out_dtype(eqn)]):
            raise ctx.unsupported(eqn.primitive.name, " on integers")
        if bools_only and any(d != np.bool_ for d in dtypes):
            raise ctx.unsupported(eqn.primitive.name, " on non-boolean (bitwise) operands")
        if any(np.issubdtype(d, np.complexfloating) for d in dtypes):
            raise ctx.unsupported(eqn.primitive.name, " on complex numbers")
        return map_elements(ctx, out_shape(eqn), ins, make(ctx.ca))

    return rule


def pow_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    ca = ctx.ca

    def pw(a: Any, b: Any) -> Any:
        c = const_value(ctx, b)  # constant exponent: constpow, whose derivative is defined for a < 0
        return ca.constpow(a, c) if c is not None else ca.power(a, b)

    return map_elements(ctx, out_shape(eqn), ins, pw)


def integer_pow_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    y = int(eqn.params["y"])
    return map_elements(ctx, out_shape(eqn), ins, lambda a: ctx.ca.constpow(a, y))


def cbrt(ca: Any) -> Callable[[Any], Any]:
    return lambda a: ca.sign(a) * ca.constpow(ca.fabs(a), 1.0 / 3.0)


def select_n_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    """select_n(pred, *cases) = cases[pred] elementwise (bool pred: if_else(pred, cases[1], cases[0]))."""
    pred, cases = ins[0], [to_sym(ctx, c) for c in ins[1:]]
    shape = out_shape(eqn)
    pred_b, *cases_b = np.broadcast_arrays(pred, *cases)
    if not is_sym(pred):
        out = np.empty(shape, dtype=object)
        for idx in np.ndindex(shape):
            out[idx] = cases_b[int(pred_b[idx])][idx]
        return out
    ca = ctx.ca

    def pick(p: Any, *cs: Any) -> Any:
        r = cs[-1]
        for i in range(len(cs) - 2, -1, -1):  # cases[i] where p == i (p <= i for the clamped last)
            r = ca.if_else(p <= i, cs[i], r) if len(cs) > 2 else ca.if_else(p, r, cs[i])
        return r

    return map_elements(ctx, out_shape(eqn), [pred, *cases], pick)


def clamp_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    ca = ctx.ca
    return map_elements(ctx, out_shape(eqn), ins, lambda lo, x, hi: ca.fmin(ca.fmax(x, lo), hi))


def convert_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    ca = ctx.ca
    new = np.dtype(eqn.params["new_dtype"])
    old = np.dtype(eqn.invars[0].aval.dtype)
    if np.issubdtype(new, np.complexfloating) or np.issubdtype(old, np.complexfloating):
        raise ctx.unsupported("convert_element_type", f" to or from {new if new.kind == 'c' else old}")
    if new == np.bool_:
        return map_elements(ctx, out_shape(eqn), ins, lambda a: ca.ne(a, 0))
    if np.issubdtype(new, np.integer) and np.issubdtype(old, np.floating):
        trunc = lambda a: ca.if_else(a < 0, ca.ceil(a), ca.floor(a))  # noqa: E731  (XLA truncates)
        return map_elements(ctx, out_shape(eqn), ins, trunc)
    return ins[0]  # float <- float/int/bool and int <- int/bool: the same number


def unary(fname: str) -> Callable[[Any], Callable[[Any], Any]]:
    return lambda ca: getattr(ca, fname)
