"""Values of the interpreter (numeric NumPy arrays or object arrays of CasADi SX scalars),
the conversion context and the error it raises."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from jax.extend.core import JaxprEqn, Literal

INSTALL_HINT = "pip install -e .[peers]  (CasADi 3.8)"


class UnsupportedOperation(ValueError):
    """A jaxpr primitive (or a parameter of one) the CasADi shim cannot express."""

    def __init__(self, message: str, primitive: str | None = None):
        super().__init__(message)
        self.primitive = primitive


def import_casadi():
    try:
        import casadi
    except ImportError as e:
        raise ImportError(f"pinn_jax.symbolic needs CasADi: {INSTALL_HINT}") from e
    return casadi


class Ctx:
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


Value = np.ndarray  # numeric (constant) or dtype=object holding casadi.SX scalars


def is_sym(v: Value) -> bool:
    return v.dtype == object


def to_sym(ctx: Ctx, v: Value) -> Value:
    """The object array (same shape) of SX scalars for a numeric or symbolic value."""
    if is_sym(v):
        return v
    out = np.empty(v.shape, dtype=object)
    for idx in np.ndindex(v.shape):
        out[idx] = ctx.ca.SX(float(v[idx]))
    return out


def new_array(shape: Sequence[int], elems: Any) -> Value:
    """Object array of ``shape`` from an iterable of SX scalars in C order."""
    out = np.empty(tuple(shape), dtype=object)
    for idx, e in zip(np.ndindex(out.shape), elems, strict=True):
        out[idx] = e
    return out


def const_value(ctx: Ctx, e: Any) -> float | None:
    """The float of an element that is a number or a constant SX, else None."""
    if isinstance(e, ctx.ca.SX):
        return float(e) if e.is_constant() else None
    return float(e)


def literal(v: Literal) -> Value:
    return np.asarray(v.val, dtype=v.aval.dtype)


def bind_params(eqn: JaxprEqn) -> tuple[list[Any], dict[str, Any]]:
    """(subfuns, params) for ``primitive.bind``, as ``jax.core.eval_jaxpr`` computes them."""
    r = eqn.primitive.get_bind_params(eqn.params)
    return (list(r[0]), r[1]) if isinstance(r, tuple) else ([], r)  # older JAX returned a pair


def out_shape(eqn: JaxprEqn, i: int = 0) -> tuple[int, ...]:
    return tuple(eqn.outvars[i].aval.shape)


def out_dtype(eqn: JaxprEqn, i: int = 0) -> np.dtype:
    return np.dtype(eqn.outvars[i].aval.dtype)

