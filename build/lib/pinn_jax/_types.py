"""Type aliases shared by the modules (shapes are stated in each docstring)."""

from __future__ import annotations

from typing import Any

Array = Any
"""A JAX or NumPy array (or anything ``jnp.asarray`` accepts)."""

__all__ = ["Array"]
