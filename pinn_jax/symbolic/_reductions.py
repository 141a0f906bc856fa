"""Rules of the reductions and of ``dot_general``: sums (products, maxima ...) of SX scalars."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import numpy as np
from jax.extend.core import JaxprEqn

from pinn_jax.symbolic._values import Ctx, Value, new_array, out_shape, to_sym


def reduction(make: Callable[[Any], tuple[Callable[[Any, Any], Any], float]]
               ) -> Callable[[Ctx, JaxprEqn, list[Value]], Value]:
    """Rule from ``make(casadi) -> (binary op, identity)`` reducing over ``axes``."""

    def rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
        op, ident = make(ctx.ca)
        a = to_sym(ctx, ins[0])
        axes = tuple(eqn.params["axes"])
        keep = [d for d in range(a.ndim) if d not in axes]
        n_out, n_red = math.prod(out_shape(eqn)), math.prod(a.shape[d] for d in axes)
        rows = np.transpose(a, keep + list(axes)).reshape(n_out, n_red)
        elems = [functools.reduce(op, row, ctx.ca.SX(ident)) if row.size == 0 else functools.reduce(op, row)
                 for row in rows]
        return new_array(out_shape(eqn), elems)

    return rule


def dot_general_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    """Sums of products; constant zeros are skipped, constant ones not multiplied."""
    ca = ctx.ca
    (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
    lhs, rhs = ins
    if any(np.issubdtype(np.dtype(v.aval.dtype), np.complexfloating) for v in eqn.invars):
        raise ctx.unsupported("dot_general", " on complex numbers")
    lf = [d for d in range(lhs.ndim) if d not in lc and d not in lb]
    rf = [d for d in range(rhs.ndim) if d not in rc and d not in rb]
    nb = math.prod(lhs.shape[d] for d in lb)
    nk = math.prod(lhs.shape[d] for d in lc)
    L = np.transpose(lhs, list(lb) + lf + list(lc)).reshape(nb, -1, nk)
    R = np.transpose(rhs, list(rb) + rf + list(rc)).reshape(nb, -1, nk)

    def as_elem(v: Any) -> Any:
        return v if isinstance(v, ca.SX) else float(v)

    def _is_number(v: Any, c: float) -> bool:
        return isinstance(v, float) and v == c

    elems = []
    for b in range(nb):
        for i in range(L.shape[1]):
            for j in range(R.shape[1]):
                acc = None
                for k in range(nk):
                    x, y = as_elem(L[b, i, k]), as_elem(R[b, j, k])
                    if _is_number(x, 0.0) or _is_number(y, 0.0):
                        continue
                    t = y if _is_number(x, 1.0) else x if _is_number(y, 1.0) else ca.times(x, y)
                    acc = t if acc is None else ca.plus(acc, t)
                elems.append(ca.SX(0.0) if acc is None else ca.SX(acc))
    return new_array(out_shape(eqn), elems)

