"""Rules of the structural primitives (data movement on object arrays) and of the indexing
primitives with constant indices."""

from __future__ import annotations

import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend.core import JaxprEqn

from pinn_jax.symbolic._values import Ctx, Value, bind_params, is_sym, new_array, out_shape, to_sym


def broadcast_in_dim_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    a = ins[0]
    shape = tuple(eqn.params["shape"])
    tmp = [1] * len(shape)
    for i, d in enumerate(eqn.params["broadcast_dimensions"]):
        tmp[d] = a.shape[i]
    return np.broadcast_to(a.reshape(tmp), shape).copy()


def reshape_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    a = ins[0]
    dims = eqn.params.get("dimensions")
    if dims is not None:
        a = np.transpose(a, dims)
    return a.reshape(out_shape(eqn))


def same_elements_reshaped(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    return ins[0].reshape(out_shape(eqn))  # squeeze / expand_dims


def concatenate_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    return np.concatenate([to_sym(ctx, v) for v in ins], axis=eqn.params["dimension"])


def stack_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    return np.stack([to_sym(ctx, v) for v in ins], axis=eqn.params["axis"])


def slice_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    p = eqn.params
    strides = p["strides"] or (1,) * len(p["start_indices"])
    idx = tuple(slice(s, e, st) for s, e, st in zip(p["start_indices"], p["limit_indices"], strides,
                                                      strict=True))
    return ins[0][idx].copy()


def transpose_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    return np.transpose(ins[0], eqn.params["permutation"]).copy()


def rev_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    return np.flip(ins[0], axis=tuple(eqn.params["dimensions"])).copy()


def identity_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value | list[Value]:
    return list(ins) if eqn.primitive.multiple_results else ins[0]


# data operands of the primitives that are linear maps once their index operands are constant
LINEAR_DATA_ARGS: dict[str, tuple[int, ...]] = {
    "gather": (0,),
    "dynamic_slice": (0,),
    "dynamic_update_slice": (0, 1),
    "pad": (0, 1),
    "scatter": (0, 2),
    "scatter-add": (0, 2),
}


def _gather_fill(dtype: np.dtype, fill: Any) -> float:
    """What ``gather`` in FILL_OR_DROP mode puts at out-of-bounds positions (JAX's default)."""
    if fill is not None:
        return float(fill)
    if np.issubdtype(dtype, np.inexact):
        return math.nan
    if dtype == np.bool_:
        return 1.0
    info = np.iinfo(dtype)
    return float(info.min if np.issubdtype(dtype, np.signedinteger) else info.max)


def linear_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    """An indexing primitive with constant indices, as the selection (or sum) of input elements it is.

    The primitive is run by JAX on element ids in place of the data (id 0: gather's fill value), so
    each output element is known to be input element id - 1; scatter-add sums, so there the 0/1
    matrix of the map comes from ``jax.jacfwd``.
    """
    ca, name = ctx.ca, eqn.primitive.name
    data = LINEAR_DATA_ARGS[name]
    for i, v in enumerate(ins):
        if i not in data and is_sym(v):
            raise ctx.unsupported(name, " with indices that depend on the function's inputs")
    dtypes = [np.dtype(eqn.invars[i].aval.dtype) for i in data]
    subfuns, params = bind_params(eqn)
    elems_in = np.concatenate([to_sym(ctx, ins[i]).reshape(-1) for i in data])

    def g(*dvals: Any) -> jax.Array:
        args: list[Any] = list(ins)
        for k, i in enumerate(data):
            args[i] = dvals[k]
        return eqn.primitive.bind(*subfuns, *[jnp.asarray(a) for a in args], **params)

    if name == "scatter-add":
        if any(d != np.float64 for d in dtypes):
            raise ctx.unsupported(name, f" on {dtypes[0]} operands (only float64)")
        zeros = [jnp.zeros(ins[i].shape, jnp.float64) for i in data]
        jacs = jax.jit(jax.jacfwd(g, argnums=tuple(range(len(data)))))(*zeros)
        jac = np.concatenate([np.asarray(j).reshape(math.prod(out_shape(eqn)), -1) for j in jacs], axis=1)
        elems = []
        for row in jac:
            cols = np.flatnonzero(row)
            elems.append(functools.reduce(ca.plus, [row[c] * elems_in[c] if row[c] != 1.0 else elems_in[c]
                                                    for c in cols]) if cols.size else ca.SX(0.0))
        return new_array(out_shape(eqn), elems)

    if name == "gather":
        fill = _gather_fill(dtypes[0], params.get("fill_value"))
        params = {**params, "fill_value": 0.0}
    ids, offset = [], 1
    for i in data:
        n = math.prod(ins[i].shape)
        ids.append(np.arange(offset, offset + n, dtype=np.float64).reshape(ins[i].shape))
        offset += n
    out_ids = np.rint(np.asarray(g(*ids))).astype(np.int64).reshape(-1)
    elems = [elems_in[k - 1] if k > 0 else ca.SX(fill) for k in out_ids]
    return new_array(out_shape(eqn), elems)

