"""The jaxpr interpreter: equations on constant operands are folded to numbers, the others
mapped by the table of primitives; nested jaxprs (calls, cond, scan, while) interpreted
recursively."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax.numpy as jnp
import numpy as np
from jax.extend.core import ClosedJaxpr, DropVar, Jaxpr, JaxprEqn, Literal

from pinn_jax.symbolic._elementwise import map_elements
from pinn_jax.symbolic._primitives import RULES
from pinn_jax.symbolic._values import Ctx, Value, bind_params, is_sym, literal, out_dtype, out_shape, to_sym

MAX_WHILE_ITERATIONS = 10_000


def eval_jaxpr(ctx: Ctx, jaxpr: Jaxpr, consts: Sequence[Any], args: Sequence[Value]) -> list[Value]:
    """Interpret ``jaxpr`` on values; returns the list of output values."""
    env: dict[Any, Value] = {}

    def read(v: Any) -> Value:
        return literal(v) if isinstance(v, Literal) else env[v]

    for v, c in zip(jaxpr.constvars, consts, strict=True):
        env[v] = c if isinstance(c, np.ndarray) else np.asarray(c)
    for v, a in zip(jaxpr.invars, args, strict=True):
        env[v] = a
    for eqn in jaxpr.eqns:
        outs = _eval_eqn(ctx, eqn, [read(v) for v in eqn.invars])
        for v, o in zip(eqn.outvars, outs, strict=True):
            if not isinstance(v, DropVar):
                env[v] = o
    return [read(v) for v in jaxpr.outvars]


def _eval_closed(ctx: Ctx, closed: ClosedJaxpr | Jaxpr, args: Sequence[Value], label: str) -> list[Value]:
    ctx.path.append(label)
    try:
        if isinstance(closed, ClosedJaxpr):
            return eval_jaxpr(ctx, closed.jaxpr, closed.consts, args)
        return eval_jaxpr(ctx, closed, [], args)
    finally:
        ctx.path.pop()


_NUMPY_IEEE_OPS: dict[str, Callable[..., Any]] = {  # correctly rounded in IEEE arithmetic, as in XLA
    "add": np.add, "sub": np.subtract, "mul": np.multiply, "neg": np.negative, "max": np.maximum,
    "min": np.minimum, "lt": np.less, "le": np.less_equal, "gt": np.greater, "ge": np.greater_equal,
    "eq": np.equal, "ne": np.not_equal,
}
_NUMPY_INT_OPS: dict[str, Callable[..., Any]] = {"and": np.bitwise_and, "or": np.bitwise_or, "not": np.invert}
_NUMPY_STRUCTURAL = ("broadcast_in_dim", "reshape", "squeeze", "expand_dims", "slice", "transpose", "rev",
                     "copy", "copy_p")


def _numpy_fold(eqn: JaxprEqn, ins: Sequence[Value]) -> Value | None:
    """Constant folding in NumPy where it gives XLA's result (arithmetic that IEEE rounds exactly,
    integer/boolean index arithmetic, data movement); None where JAX must evaluate."""
    name = eqn.primitive.name
    dtypes = [np.dtype(v.aval.dtype) for v in eqn.invars] + [out_dtype(eqn)]
    ints = all(d == np.bool_ or np.issubdtype(d, np.integer) for d in dtypes)
    reals = all(d == np.bool_ or np.issubdtype(d, np.integer) or d == np.float64 for d in dtypes)
    floats = all(d == np.float64 for d in dtypes)
    with np.errstate(all="ignore"):
        if name in _NUMPY_IEEE_OPS and reals and not (name in ("add", "sub", "mul", "neg")
                                                       and dtypes[-1] == np.bool_):
            out = _NUMPY_IEEE_OPS[name](*ins)
        elif (name in _NUMPY_INT_OPS and ints) or (name == "div" and floats):
            out = _NUMPY_INT_OPS[name](*ins) if name != "div" else np.true_divide(*ins)
        elif name == "convert_element_type" and reals and (not np.issubdtype(dtypes[0], np.floating)
                                                           or np.issubdtype(dtypes[-1], np.floating)):
            out = ins[0]  # NumPy's cast below: exact, or round to nearest like XLA
        elif name == "select_n":
            out = np.choose(np.asarray(ins[0]).astype(np.int64), np.broadcast_arrays(*ins[1:]))
        elif name == "concatenate":
            out = np.concatenate(ins, axis=eqn.params["dimension"])
        elif name == "stack":
            out = np.stack(ins, axis=eqn.params["axis"])
        elif name == "iota" and not eqn.params.get("sharding"):
            shape, dim = tuple(eqn.params["shape"]), eqn.params["dimension"]
            ramp = np.arange(shape[dim]).reshape([-1 if d == dim else 1 for d in range(len(shape))])
            out = np.broadcast_to(ramp, shape)
        elif name in _NUMPY_STRUCTURAL:
            out = RULES[name](None, eqn, list(ins))  # type: ignore[arg-type]  (these rules ignore ctx)
        else:
            return None
        return np.array(out, dtype=dtypes[-1])


def _fold(eqn: JaxprEqn, ins: Sequence[Value]) -> list[Value]:
    """Evaluate an equation on constant inputs (NumPy where exact, else JAX itself)."""
    if not eqn.primitive.multiple_results:
        out = _numpy_fold(eqn, ins)
        if out is not None:
            return [out]
    subfuns, params = bind_params(eqn)
    out = eqn.primitive.bind(*subfuns, *[jnp.asarray(v) for v in ins], **params)
    outs = out if eqn.primitive.multiple_results else [out]
    return [np.asarray(o) for o in outs]


def _eval_eqn(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> list[Value]:
    name = eqn.primitive.name
    if name in HIGHER_ORDER:
        return HIGHER_ORDER[name](ctx, eqn, ins)
    if not any(is_sym(v) for v in ins):
        return _fold(eqn, ins)
    rule = RULES.get(name)
    if rule is None:
        raise ctx.unsupported(name)
    out = rule(ctx, eqn, ins)
    return out if eqn.primitive.multiple_results else [out]


def _call_rule(param: str) -> Callable[[Ctx, JaxprEqn, list[Value]], list[Value]]:
    """jit / closed_call / remat / custom_jvp_call / custom_vjp_call: interpret the primal jaxpr."""

    def rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> list[Value]:
        sub = eqn.params.get(param)
        if sub is None and eqn.primitive.name.startswith("custom_vjp"):
            sub = eqn.params.get("fun_jaxpr")
        if sub is None:
            raise ctx.unsupported(eqn.primitive.name, f" without a {param!r} parameter")
        label = f"{eqn.primitive.name}[{eqn.params['name']}]" if "name" in eqn.params else eqn.primitive.name
        return _eval_closed(ctx, sub, ins, label)

    return rule


def _cond_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> list[Value]:
    """cond: a constant index picks its branch; a traced one evaluates all and picks with if_else."""
    if not any(is_sym(v) for v in ins):
        return _fold(eqn, ins)
    branches = eqn.params["branches"]
    index, ops = ins[0], ins[1:]
    if not is_sym(index):
        i = int(np.clip(int(index), 0, len(branches) - 1))
        return _eval_closed(ctx, branches[i], ops, f"cond[branch {i}]")
    outs = [_eval_closed(ctx, b, ops, f"cond[branch {i}]") for i, b in enumerate(branches)]
    ca = ctx.ca
    result = []
    for o in range(len(eqn.outvars)):
        cases = [to_sym(ctx, outs[b][o]) for b in range(len(branches))]

        def pick(p: Any, *cs: Any) -> Any:
            r = cs[-1]
            for i in range(len(cs) - 2, -1, -1):
                r = ca.if_else(p <= i, cs[i], r)
            return r

        result.append(map_elements(ctx, out_shape(eqn, o), [index, *cases], pick))
    return result


def _scan_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> list[Value]:
    """scan: unrolled ``length`` times; ys stacked along axis 0 (in forward order, as JAX does)."""
    if not any(is_sym(v) for v in ins):
        return _fold(eqn, ins)
    p = eqn.params
    nc, ncar, length = p["num_consts"], p["num_carry"], int(p["length"])
    consts, carry, xs = ins[:nc], list(ins[nc:nc + ncar]), ins[nc + ncar:]
    ys_steps: list[list[Value]] = []
    steps = range(length - 1, -1, -1) if p["reverse"] else range(length)
    for t in steps:
        outs = _eval_closed(ctx, p["jaxpr"], [*consts, *carry, *[x[t, ...] for x in xs]], f"scan[step {t}]")
        carry, ys = outs[:ncar], outs[ncar:]
        ys_steps.append(ys)
    if p["reverse"]:
        ys_steps.reverse()
    ys_out = []
    for k, var in enumerate(eqn.outvars[ncar:]):
        if length == 0:
            ys_out.append(np.empty(tuple(var.aval.shape), dtype=object))
        else:
            ys_out.append(np.stack([to_sym(ctx, s[k]) for s in ys_steps]))
    return [*carry, *ys_out]


def _while_rule(ctx: Ctx, eqn: JaxprEqn, ins: list[Value]) -> list[Value]:
    """while: unrolled, as long as the loop condition is a constant at every iteration."""
    if not any(is_sym(v) for v in ins):
        return _fold(eqn, ins)
    p = eqn.params
    cn, bn = p["cond_nconsts"], p["body_nconsts"]
    cconsts, bconsts, carry = ins[:cn], ins[cn:cn + bn], list(ins[cn + bn:])
    for _ in range(MAX_WHILE_ITERATIONS):
        (pred,) = _eval_closed(ctx, p["cond_jaxpr"], [*cconsts, *carry], "while[cond]")
        if is_sym(pred):
            raise ctx.unsupported("while", " with a loop condition that depends on the function's inputs")
        if not bool(pred):
            return carry
        carry = _eval_closed(ctx, p["body_jaxpr"], [*bconsts, *carry], "while[body]")
    raise ctx.unsupported("while", f" running more than {MAX_WHILE_ITERATIONS} iterations")


HIGHER_ORDER: dict[str, Callable[[Ctx, JaxprEqn, list[Value]], list[Value]]] = {
    "jit": _call_rule("jaxpr"),
    "pjit": _call_rule("jaxpr"),
    "closed_call": _call_rule("call_jaxpr"),
    "core_call": _call_rule("call_jaxpr"),
    "remat": _call_rule("jaxpr"),
    "remat2": _call_rule("jaxpr"),
    "checkpoint": _call_rule("jaxpr"),
    "custom_jvp_call": _call_rule("call_jaxpr"),
    "custom_vjp_call": _call_rule("call_jaxpr"),
    "custom_vjp_call_jaxpr": _call_rule("fun_jaxpr"),
    "cond": _cond_rule,
    "scan": _scan_rule,
    "while": _while_rule,
    "debug_callback": lambda ctx, eqn, ins: [],  # jax.debug.print / callback: no values, dropped
    "debug_print": lambda ctx, eqn, ins: [],
}

