"""Process systems: ``get(name)`` returns a ``System``.

A new system is one module with a ``make() -> System`` function plus one line in ``_REGISTRY``.
"""

from __future__ import annotations

import functools
import importlib

from pinn_jax.systems.base import System

_REGISTRY: dict[str, str] = {
    "cstr": "pinn_jax.systems.cstr",
    "electrochem": "pinn_jax.systems.electrochem",
}


def names() -> tuple[str, ...]:
    """The registered system names."""
    return tuple(_REGISTRY)


@functools.cache
def _make(name: str) -> System:
    return importlib.import_module(_REGISTRY[name]).make()


def get(name: str) -> System:
    """The system registered as ``name`` (the same object on every call).

    Raises ``ValueError`` listing the valid names when ``name`` is unknown.
    """
    if not isinstance(name, str) or name not in _REGISTRY:
        raise ValueError(f"unknown system {name!r}; valid names: {', '.join(names())}")
    return _make(name)


__all__ = ["System", "get", "names"]
