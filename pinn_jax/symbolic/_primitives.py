"""The table of primitives: the rule that maps each JAX primitive with a symbolic operand to
CasADi (higher-order primitives are interpreted in ``_interpreter``)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from jax.extend.core import JaxprEqn

from pinn_jax.symbolic._elementwise import (
    cbrt,
    clamp_rule,
    convert_rule,
    elementwise,
    integer_pow_rule,
    pow_rule,
    select_n_rule,
    unary,
)
from pinn_jax.symbolic._reductions import dot_general_rule, reduction
from pinn_jax.symbolic._structural import (
    LINEAR_DATA_ARGS,
    broadcast_in_dim_rule,
    concatenate_rule,
    identity_rule,
    linear_rule,
    reshape_rule,
    rev_rule,
    same_elements_reshaped,
    slice_rule,
    stack_rule,
    transpose_rule,
)
from pinn_jax.symbolic._values import Ctx, Value

RULES: dict[str, Callable[[Ctx, JaxprEqn, list[Value]], Any]] = {
    # arithmetic
    "add": elementwise(lambda ca: ca.plus),
    "sub": elementwise(lambda ca: ca.minus),
    "mul": elementwise(lambda ca: ca.times),
    "div": elementwise(lambda ca: ca.rdivide, floats_only=True),
    "rem": elementwise(lambda ca: ca.fmod, floats_only=True),
    "neg": elementwise(lambda ca: lambda a: -a),
    "max": elementwise(lambda ca: ca.fmax),
    "min": elementwise(lambda ca: ca.fmin),
    "pow": pow_rule,
    "integer_pow": integer_pow_rule,
    "square": elementwise(lambda ca: lambda a: ca.constpow(a, 2)),
    "abs": elementwise(lambda ca: ca.fabs),
    "sign": elementwise(lambda ca: ca.sign),
    "floor": elementwise(lambda ca: ca.floor),
    "ceil": elementwise(lambda ca: ca.ceil),
    # transcendental
    "sqrt": elementwise(unary("sqrt")),
    "rsqrt": elementwise(lambda ca: lambda a: 1.0 / ca.sqrt(a)),
    "cbrt": elementwise(cbrt),
    "exp": elementwise(unary("exp")),
    "exp2": elementwise(lambda ca: lambda a: ca.power(ca.SX(2.0), a)),
    "log": elementwise(unary("log")),
    "log1p": elementwise(unary("log1p")),
    "expm1": elementwise(unary("expm1")),
    "logistic": elementwise(lambda ca: lambda a: 1.0 / (1.0 + ca.exp(-a))),
    "tanh": elementwise(unary("tanh")),
    "sinh": elementwise(unary("sinh")),
    "cosh": elementwise(unary("cosh")),
    "asinh": elementwise(unary("asinh")),
    "acosh": elementwise(unary("acosh")),
    "atanh": elementwise(unary("atanh")),
    "sin": elementwise(unary("sin")),
    "cos": elementwise(unary("cos")),
    "tan": elementwise(unary("tan")),
    "asin": elementwise(unary("asin")),
    "acos": elementwise(unary("acos")),
    "atan": elementwise(unary("atan")),
    "atan2": elementwise(lambda ca: ca.atan2),
    "erf": elementwise(unary("erf")),
    "erf_inv": elementwise(unary("erfinv")),
    # comparisons and logic
    "lt": elementwise(lambda ca: ca.lt),
    "le": elementwise(lambda ca: ca.le),
    "gt": elementwise(lambda ca: ca.gt),
    "ge": elementwise(lambda ca: ca.ge),
    "eq": elementwise(lambda ca: ca.eq),
    "ne": elementwise(lambda ca: ca.ne),
    "and": elementwise(lambda ca: ca.logic_and, bools_only=True),
    "or": elementwise(lambda ca: ca.logic_or, bools_only=True),
    "not": elementwise(lambda ca: ca.logic_not, bools_only=True),
    "select_n": select_n_rule,
    "clamp": clamp_rule,
    "convert_element_type": convert_rule,
    # structure
    "broadcast_in_dim": broadcast_in_dim_rule,
    "reshape": reshape_rule,
    "squeeze": same_elements_reshaped,
    "expand_dims": same_elements_reshaped,
    "concatenate": concatenate_rule,
    "stack": stack_rule,
    "slice": slice_rule,
    "transpose": transpose_rule,
    "rev": rev_rule,
    **{name: linear_rule for name in LINEAR_DATA_ARGS},
    # reductions and products
    "reduce_sum": reduction(lambda ca: (ca.plus, 0.0)),
    "reduce_prod": reduction(lambda ca: (ca.times, 1.0)),
    "reduce_max": reduction(lambda ca: (ca.fmax, -math.inf)),
    "reduce_min": reduction(lambda ca: (ca.fmin, math.inf)),
    "reduce_and": reduction(lambda ca: (ca.logic_and, 1.0)),
    "reduce_or": reduction(lambda ca: (ca.logic_or, 0.0)),
    "dot_general": dot_general_rule,
    # no-ops for values
    "copy": identity_rule,
    "copy_p": identity_rule,
    "stop_gradient": identity_rule,
    "optimization_barrier": identity_rule,
}
