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

import functools
import math
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend.core import ClosedJaxpr, DropVar, Jaxpr, JaxprEqn, Literal

INSTALL_HINT = "pip install -e .[peers]  (CasADi 3.8)"
MAX_WHILE_ITERATIONS = 10_000


class UnsupportedOperation(ValueError):
    """A jaxpr primitive (or a parameter of one) the CasADi shim cannot express."""

    def __init__(self, message: str, primitive: str | None = None):
        super().__init__(message)
        self.primitive = primitive


def _import_casadi():
    try:
        import casadi
    except ImportError as e:
        raise ImportError(f"pinn_jax.symbolic needs CasADi: {INSTALL_HINT}") from e
    return casadi


class _Ctx:
    """Conversion state: the CasADi module, a label for messages and the nesting path."""

    def __init__(self, ca: Any, label: str):
        self.ca = ca
        self.label = label
        self.path: list[str] = []

    def unsupported(self, prim: str, detail: str = "") -> UnsupportedOperation:
        where = f" inside {' > '.join(self.path)}" if self.path else ""
        return UnsupportedOperation(
            f"the JAX primitive {prim!r}{detail} has no CasADi counterpart in pinn_jax.symbolic "
            f"(converting {self.label}{where})", prim)


# ----------------------------------------------------------------------------- values

Value = np.ndarray  # numeric (constant) or dtype=object holding casadi.SX scalars


def _is_sym(v: Value) -> bool:
    return v.dtype == object


def _sym(ctx: _Ctx, v: Value) -> Value:
    """The object array (same shape) of SX scalars for a numeric or symbolic value."""
    if _is_sym(v):
        return v
    out = np.empty(v.shape, dtype=object)
    for idx in np.ndindex(v.shape):
        out[idx] = ctx.ca.SX(float(v[idx]))
    return out


def _new(shape: Sequence[int], elems: Any) -> Value:
    """Object array of ``shape`` from an iterable of SX scalars in C order."""
    out = np.empty(tuple(shape), dtype=object)
    for idx, e in zip(np.ndindex(out.shape), elems, strict=True):
        out[idx] = e
    return out


def _const_value(ctx: _Ctx, e: Any) -> float | None:
    """The float of an element that is a number or a constant SX, else None."""
    if isinstance(e, ctx.ca.SX):
        return float(e) if e.is_constant() else None
    return float(e)


def _literal(v: Literal) -> Value:
    return np.asarray(v.val, dtype=v.aval.dtype)


# ----------------------------------------------------------------------------- interpreter


def _eval_jaxpr(ctx: _Ctx, jaxpr: Jaxpr, consts: Sequence[Any], args: Sequence[Value]) -> list[Value]:
    """Interpret ``jaxpr`` on values; returns the list of output values."""
    env: dict[Any, Value] = {}

    def read(v: Any) -> Value:
        return _literal(v) if isinstance(v, Literal) else env[v]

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


def _eval_closed(ctx: _Ctx, closed: ClosedJaxpr | Jaxpr, args: Sequence[Value], label: str) -> list[Value]:
    ctx.path.append(label)
    try:
        if isinstance(closed, ClosedJaxpr):
            return _eval_jaxpr(ctx, closed.jaxpr, closed.consts, args)
        return _eval_jaxpr(ctx, closed, [], args)
    finally:
        ctx.path.pop()


def _bind_params(eqn: JaxprEqn) -> tuple[list[Any], dict[str, Any]]:
    """(subfuns, params) for ``primitive.bind``, as ``jax.core.eval_jaxpr`` computes them."""
    r = eqn.primitive.get_bind_params(eqn.params)
    return (list(r[0]), r[1]) if isinstance(r, tuple) else ([], r)  # older JAX returned a pair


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
    dtypes = [np.dtype(v.aval.dtype) for v in eqn.invars] + [_out_dtype(eqn)]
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
            out = _RULES[name](None, eqn, list(ins))  # type: ignore[arg-type]  (these rules ignore ctx)
        else:
            return None
        return np.array(out, dtype=dtypes[-1])


def _fold(eqn: JaxprEqn, ins: Sequence[Value]) -> list[Value]:
    """Evaluate an equation on constant inputs (NumPy where exact, else JAX itself)."""
    if not eqn.primitive.multiple_results:
        out = _numpy_fold(eqn, ins)
        if out is not None:
            return [out]
    subfuns, params = _bind_params(eqn)
    out = eqn.primitive.bind(*subfuns, *[jnp.asarray(v) for v in ins], **params)
    outs = out if eqn.primitive.multiple_results else [out]
    return [np.asarray(o) for o in outs]


def _eval_eqn(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> list[Value]:
    name = eqn.primitive.name
    if name in _HIGHER_ORDER:
        return _HIGHER_ORDER[name](ctx, eqn, ins)
    if not any(_is_sym(v) for v in ins):
        return _fold(eqn, ins)
    rule = _RULES.get(name)
    if rule is None:
        raise ctx.unsupported(name)
    out = rule(ctx, eqn, ins)
    return out if eqn.primitive.multiple_results else [out]


def _out_shape(eqn: JaxprEqn, i: int = 0) -> tuple[int, ...]:
    return tuple(eqn.outvars[i].aval.shape)


def _out_dtype(eqn: JaxprEqn, i: int = 0) -> np.dtype:
    return np.dtype(eqn.outvars[i].aval.dtype)


# ----------------------------------------------------------------------------- elementwise


def _map(ctx: _Ctx, shape: tuple[int, ...], ins: Sequence[Value], fn: Callable[..., Any]) -> Value:
    """Apply ``fn`` on SX scalars element by element (output ``shape``), broadcasting rank-0 operands."""
    arrs = np.broadcast_arrays(*[_sym(ctx, v) for v in ins])
    out = np.empty(shape, dtype=object)
    for idx in np.ndindex(shape):
        r = fn(*(a[idx] for a in arrs))
        out[idx] = r if isinstance(r, ctx.ca.SX) else ctx.ca.SX(r)
    return out


def _elementwise(make: Callable[[Any], Callable[..., Any]], *, floats_only: bool = False,
                 bools_only: bool = False) -> Callable[[_Ctx, JaxprEqn, list[Value]], Value]:
    """Rule from ``make(casadi) -> scalar function``; optionally restricted by operand dtype."""

    def rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
        dtypes = [np.dtype(v.aval.dtype) for v in eqn.invars]
        if floats_only and any(np.issubdtype(d, np.integer) for d in dtypes + [_out_dtype(eqn)]):
            raise ctx.unsupported(eqn.primitive.name, " on integers")
        if bools_only and any(d != np.bool_ for d in dtypes):
            raise ctx.unsupported(eqn.primitive.name, " on non-boolean (bitwise) operands")
        if any(np.issubdtype(d, np.complexfloating) for d in dtypes):
            raise ctx.unsupported(eqn.primitive.name, " on complex numbers")
        return _map(ctx, _out_shape(eqn), ins, make(ctx.ca))

    return rule


def _pow_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    ca = ctx.ca

    def pw(a: Any, b: Any) -> Any:
        c = _const_value(ctx, b)  # constant exponent: constpow, whose derivative is defined for a < 0
        return ca.constpow(a, c) if c is not None else ca.power(a, b)

    return _map(ctx, _out_shape(eqn), ins, pw)


def _integer_pow_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    y = int(eqn.params["y"])
    return _map(ctx, _out_shape(eqn), ins, lambda a: ctx.ca.constpow(a, y))


def _cbrt(ca: Any) -> Callable[[Any], Any]:
    return lambda a: ca.sign(a) * ca.constpow(ca.fabs(a), 1.0 / 3.0)


def _select_n_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    """select_n(pred, *cases) = cases[pred] elementwise (bool pred: if_else(pred, cases[1], cases[0]))."""
    pred, cases = ins[0], [_sym(ctx, c) for c in ins[1:]]
    shape = _out_shape(eqn)
    pred_b, *cases_b = np.broadcast_arrays(pred, *cases)
    if not _is_sym(pred):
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

    return _map(ctx, _out_shape(eqn), [pred, *cases], pick)


def _clamp_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    ca = ctx.ca
    return _map(ctx, _out_shape(eqn), ins, lambda lo, x, hi: ca.fmin(ca.fmax(x, lo), hi))


def _convert_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    ca = ctx.ca
    new = np.dtype(eqn.params["new_dtype"])
    old = np.dtype(eqn.invars[0].aval.dtype)
    if np.issubdtype(new, np.complexfloating) or np.issubdtype(old, np.complexfloating):
        raise ctx.unsupported("convert_element_type", f" to or from {new if new.kind == 'c' else old}")
    if new == np.bool_:
        return _map(ctx, _out_shape(eqn), ins, lambda a: ca.ne(a, 0))
    if np.issubdtype(new, np.integer) and np.issubdtype(old, np.floating):
        trunc = lambda a: ca.if_else(a < 0, ca.ceil(a), ca.floor(a))  # noqa: E731  (XLA truncates)
        return _map(ctx, _out_shape(eqn), ins, trunc)
    return ins[0]  # float <- float/int/bool and int <- int/bool: the same number


# ----------------------------------------------------------------------------- structural


def _broadcast_in_dim_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    a = ins[0]
    shape = tuple(eqn.params["shape"])
    tmp = [1] * len(shape)
    for i, d in enumerate(eqn.params["broadcast_dimensions"]):
        tmp[d] = a.shape[i]
    return np.broadcast_to(a.reshape(tmp), shape).copy()


def _reshape_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    a = ins[0]
    dims = eqn.params.get("dimensions")
    if dims is not None:
        a = np.transpose(a, dims)
    return a.reshape(_out_shape(eqn))


def _same_elements_reshaped(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    return ins[0].reshape(_out_shape(eqn))  # squeeze / expand_dims


def _concatenate_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    return np.concatenate([_sym(ctx, v) for v in ins], axis=eqn.params["dimension"])


def _stack_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    return np.stack([_sym(ctx, v) for v in ins], axis=eqn.params["axis"])


def _slice_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    p = eqn.params
    strides = p["strides"] or (1,) * len(p["start_indices"])
    idx = tuple(slice(s, e, st) for s, e, st in zip(p["start_indices"], p["limit_indices"], strides,
                                                      strict=True))
    return ins[0][idx].copy()


def _transpose_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    return np.transpose(ins[0], eqn.params["permutation"]).copy()


def _rev_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    return np.flip(ins[0], axis=tuple(eqn.params["dimensions"])).copy()


def _identity_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value | list[Value]:
    return list(ins) if eqn.primitive.multiple_results else ins[0]


# data operands of the primitives that are linear maps once their index operands are constant
_LINEAR_DATA_ARGS: dict[str, tuple[int, ...]] = {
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


def _linear_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
    """An indexing primitive with constant indices, as the selection (or sum) of input elements it is.

    The primitive is run by JAX on element ids in place of the data (id 0: gather's fill value), so
    each output element is known to be input element id - 1; scatter-add sums, so there the 0/1
    matrix of the map comes from ``jax.jacfwd``.
    """
    ca, name = ctx.ca, eqn.primitive.name
    data = _LINEAR_DATA_ARGS[name]
    for i, v in enumerate(ins):
        if i not in data and _is_sym(v):
            raise ctx.unsupported(name, " with indices that depend on the function's inputs")
    dtypes = [np.dtype(eqn.invars[i].aval.dtype) for i in data]
    subfuns, params = _bind_params(eqn)
    elems_in = np.concatenate([_sym(ctx, ins[i]).reshape(-1) for i in data])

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
        jac = np.concatenate([np.asarray(j).reshape(math.prod(_out_shape(eqn)), -1) for j in jacs], axis=1)
        elems = []
        for row in jac:
            cols = np.flatnonzero(row)
            elems.append(functools.reduce(ca.plus, [row[c] * elems_in[c] if row[c] != 1.0 else elems_in[c]
                                                    for c in cols]) if cols.size else ca.SX(0.0))
        return _new(_out_shape(eqn), elems)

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
    return _new(_out_shape(eqn), elems)


# ----------------------------------------------------------------------------- reductions, products


def _reduction(make: Callable[[Any], tuple[Callable[[Any, Any], Any], float]]
               ) -> Callable[[_Ctx, JaxprEqn, list[Value]], Value]:
    """Rule from ``make(casadi) -> (binary op, identity)`` reducing over ``axes``."""

    def rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
        op, ident = make(ctx.ca)
        a = _sym(ctx, ins[0])
        axes = tuple(eqn.params["axes"])
        keep = [d for d in range(a.ndim) if d not in axes]
        n_out, n_red = math.prod(_out_shape(eqn)), math.prod(a.shape[d] for d in axes)
        rows = np.transpose(a, keep + list(axes)).reshape(n_out, n_red)
        elems = [functools.reduce(op, row, ctx.ca.SX(ident)) if row.size == 0 else functools.reduce(op, row)
                 for row in rows]
        return _new(_out_shape(eqn), elems)

    return rule


def _dot_general_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> Value:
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
    return _new(_out_shape(eqn), elems)


# ----------------------------------------------------------------------------- higher order


def _call_rule(param: str) -> Callable[[_Ctx, JaxprEqn, list[Value]], list[Value]]:
    """jit / closed_call / remat / custom_jvp_call / custom_vjp_call: interpret the primal jaxpr."""

    def rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> list[Value]:
        sub = eqn.params.get(param)
        if sub is None and eqn.primitive.name.startswith("custom_vjp"):
            sub = eqn.params.get("fun_jaxpr")
        if sub is None:
            raise ctx.unsupported(eqn.primitive.name, f" without a {param!r} parameter")
        label = f"{eqn.primitive.name}[{eqn.params['name']}]" if "name" in eqn.params else eqn.primitive.name
        return _eval_closed(ctx, sub, ins, label)

    return rule


def _cond_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> list[Value]:
    """cond: a constant index picks its branch; a traced one evaluates all and picks with if_else."""
    if not any(_is_sym(v) for v in ins):
        return _fold(eqn, ins)
    branches = eqn.params["branches"]
    index, ops = ins[0], ins[1:]
    if not _is_sym(index):
        i = int(np.clip(int(index), 0, len(branches) - 1))
        return _eval_closed(ctx, branches[i], ops, f"cond[branch {i}]")
    outs = [_eval_closed(ctx, b, ops, f"cond[branch {i}]") for i, b in enumerate(branches)]
    ca = ctx.ca
    result = []
    for o in range(len(eqn.outvars)):
        cases = [_sym(ctx, outs[b][o]) for b in range(len(branches))]

        def pick(p: Any, *cs: Any) -> Any:
            r = cs[-1]
            for i in range(len(cs) - 2, -1, -1):
                r = ca.if_else(p <= i, cs[i], r)
            return r

        result.append(_map(ctx, _out_shape(eqn, o), [index, *cases], pick))
    return result


def _scan_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> list[Value]:
    """scan: unrolled ``length`` times; ys stacked along axis 0 (in forward order, as JAX does)."""
    if not any(_is_sym(v) for v in ins):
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
            ys_out.append(np.stack([_sym(ctx, s[k]) for s in ys_steps]))
    return [*carry, *ys_out]


def _while_rule(ctx: _Ctx, eqn: JaxprEqn, ins: list[Value]) -> list[Value]:
    """while: unrolled, as long as the loop condition is a constant at every iteration."""
    if not any(_is_sym(v) for v in ins):
        return _fold(eqn, ins)
    p = eqn.params
    cn, bn = p["cond_nconsts"], p["body_nconsts"]
    cconsts, bconsts, carry = ins[:cn], ins[cn:cn + bn], list(ins[cn + bn:])
    for _ in range(MAX_WHILE_ITERATIONS):
        (pred,) = _eval_closed(ctx, p["cond_jaxpr"], [*cconsts, *carry], "while[cond]")
        if _is_sym(pred):
            raise ctx.unsupported("while", " with a loop condition that depends on the function's inputs")
        if not bool(pred):
            return carry
        carry = _eval_closed(ctx, p["body_jaxpr"], [*bconsts, *carry], "while[body]")
    raise ctx.unsupported("while", f" running more than {MAX_WHILE_ITERATIONS} iterations")


_HIGHER_ORDER: dict[str, Callable[[_Ctx, JaxprEqn, list[Value]], list[Value]]] = {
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


# ----------------------------------------------------------------------------- rule table


def _unary(fname: str) -> Callable[[Any], Callable[[Any], Any]]:
    return lambda ca: getattr(ca, fname)


_RULES: dict[str, Callable[[_Ctx, JaxprEqn, list[Value]], Any]] = {
    # arithmetic
    "add": _elementwise(lambda ca: ca.plus),
    "sub": _elementwise(lambda ca: ca.minus),
    "mul": _elementwise(lambda ca: ca.times),
    "div": _elementwise(lambda ca: ca.rdivide, floats_only=True),
    "rem": _elementwise(lambda ca: ca.fmod, floats_only=True),
    "neg": _elementwise(lambda ca: lambda a: -a),
    "max": _elementwise(lambda ca: ca.fmax),
    "min": _elementwise(lambda ca: ca.fmin),
    "pow": _pow_rule,
    "integer_pow": _integer_pow_rule,
    "square": _elementwise(lambda ca: lambda a: ca.constpow(a, 2)),
    "abs": _elementwise(lambda ca: ca.fabs),
    "sign": _elementwise(lambda ca: ca.sign),
    "floor": _elementwise(lambda ca: ca.floor),
    "ceil": _elementwise(lambda ca: ca.ceil),
    # transcendental
    "sqrt": _elementwise(_unary("sqrt")),
    "rsqrt": _elementwise(lambda ca: lambda a: 1.0 / ca.sqrt(a)),
    "cbrt": _elementwise(_cbrt),
    "exp": _elementwise(_unary("exp")),
    "exp2": _elementwise(lambda ca: lambda a: ca.power(ca.SX(2.0), a)),
    "log": _elementwise(_unary("log")),
    "log1p": _elementwise(_unary("log1p")),
    "expm1": _elementwise(_unary("expm1")),
    "logistic": _elementwise(lambda ca: lambda a: 1.0 / (1.0 + ca.exp(-a))),
    "tanh": _elementwise(_unary("tanh")),
    "sinh": _elementwise(_unary("sinh")),
    "cosh": _elementwise(_unary("cosh")),
    "asinh": _elementwise(_unary("asinh")),
    "acosh": _elementwise(_unary("acosh")),
    "atanh": _elementwise(_unary("atanh")),
    "sin": _elementwise(_unary("sin")),
    "cos": _elementwise(_unary("cos")),
    "tan": _elementwise(_unary("tan")),
    "asin": _elementwise(_unary("asin")),
    "acos": _elementwise(_unary("acos")),
    "atan": _elementwise(_unary("atan")),
    "atan2": _elementwise(lambda ca: ca.atan2),
    "erf": _elementwise(_unary("erf")),
    "erf_inv": _elementwise(_unary("erfinv")),
    # comparisons and logic
    "lt": _elementwise(lambda ca: ca.lt),
    "le": _elementwise(lambda ca: ca.le),
    "gt": _elementwise(lambda ca: ca.gt),
    "ge": _elementwise(lambda ca: ca.ge),
    "eq": _elementwise(lambda ca: ca.eq),
    "ne": _elementwise(lambda ca: ca.ne),
    "and": _elementwise(lambda ca: ca.logic_and, bools_only=True),
    "or": _elementwise(lambda ca: ca.logic_or, bools_only=True),
    "not": _elementwise(lambda ca: ca.logic_not, bools_only=True),
    "select_n": _select_n_rule,
    "clamp": _clamp_rule,
    "convert_element_type": _convert_rule,
    # structure
    "broadcast_in_dim": _broadcast_in_dim_rule,
    "reshape": _reshape_rule,
    "squeeze": _same_elements_reshaped,
    "expand_dims": _same_elements_reshaped,
    "concatenate": _concatenate_rule,
    "stack": _stack_rule,
    "slice": _slice_rule,
    "transpose": _transpose_rule,
    "rev": _rev_rule,
    **{name: _linear_rule for name in _LINEAR_DATA_ARGS},
    # reductions and products
    "reduce_sum": _reduction(lambda ca: (ca.plus, 0.0)),
    "reduce_prod": _reduction(lambda ca: (ca.times, 1.0)),
    "reduce_max": _reduction(lambda ca: (ca.fmax, -math.inf)),
    "reduce_min": _reduction(lambda ca: (ca.fmin, math.inf)),
    "reduce_and": _reduction(lambda ca: (ca.logic_and, 1.0)),
    "reduce_or": _reduction(lambda ca: (ca.logic_or, 0.0)),
    "dot_general": _dot_general_rule,
    # no-ops for values
    "copy": _identity_rule,
    "copy_p": _identity_rule,
    "stop_gradient": _identity_rule,
    "optimization_barrier": _identity_rule,
}


def supported_primitives() -> tuple[str, ...]:
    """Names of the JAX primitives the shim converts when an operand is symbolic (sorted)."""
    return tuple(sorted({*_RULES, *_HIGHER_ORDER}))


# ----------------------------------------------------------------------------- public entry point


def to_casadi(fn: Callable[..., Any], arg_shapes: Sequence[int], name: str = "f", *,
              casadi_module: Any = None) -> Any:
    """``casadi.Function(name, [SX.sym (n_i,) ...], [(m, 1) output])`` computing ``fn``.

    ``fn`` takes ``len(arg_shapes)`` 1-D float64 arrays of lengths ``arg_shapes`` (0 allowed) and
    returns a 1-D array of length m or a scalar (m = 1); parameters are closed over by the caller.
    Raises ``UnsupportedOperation`` for a primitive the shim cannot express, ``ValueError`` for
    bad shapes or outputs, ``ImportError`` when CasADi is missing.
    """
    ca = casadi_module if casadi_module is not None else _import_casadi()
    sizes = [int(n) for n in arg_shapes]
    if any(n < 0 for n in sizes) or len(sizes) != len(arg_shapes):
        raise ValueError(f"to_casadi: arg_shapes must be lengths >= 0, got {tuple(arg_shapes)}")
    label = f"{name!r} ({getattr(fn, '__qualname__', type(fn).__name__)})"
    ctx = _Ctx(ca, label)
    with jax.enable_x64(True):  # thread-local, for this conversion only
        specs = [jax.ShapeDtypeStruct((n,), jnp.float64) for n in sizes]
        closed = jax.make_jaxpr(fn)(*specs)
        if len(closed.jaxpr.outvars) != 1:
            raise ValueError(f"to_casadi: {label} must return one array, it returns "
                             f"{len(closed.jaxpr.outvars)} (a tuple or pytree?)")
        if np.dtype(closed.jaxpr.outvars[0].aval.dtype).kind == "c":
            raise ValueError(f"to_casadi: {label} returns complex numbers; CasADi SX is real")
        syms = [ca.SX.sym(f"i{k}", n) for k, n in enumerate(sizes)]
        args = [_new((n,), (s[j] for j in range(n))) for s, n in zip(syms, sizes, strict=True)]
        (out,) = _eval_jaxpr(ctx, closed.jaxpr, closed.consts, args)
    if out.ndim > 1:
        raise ValueError(f"to_casadi: {label} must return a 1-D array or a scalar, got shape {out.shape}")
    flat = _sym(ctx, out).reshape(-1)
    expr = ca.vertcat(*flat) if flat.size else ca.SX(0, 1)
    return ca.Function(name, syms, [expr])


__all__ = ["UnsupportedOperation", "supported_primitives", "to_casadi"]
