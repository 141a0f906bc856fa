"""Process systems: ``get(spec)`` returns a ``System``.

A system is found by a registered name (``"cstr"``, ``"electrochem"``, or one added with
``register``) or by an import path ``"package.module:function"``, where the function takes no
arguments and returns a ``System``: a user's plant lives in the user's own module, found on
``PYTHONPATH`` or in an installed package, and nothing inside ``pinn_jax`` changes.  The system
returned carries its spec in ``System.source``, so a model directory can find it again.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable

from pinn_jax.systems.base import System

_SHIPPED: dict[str, str] = {
    "cstr": "pinn_jax.systems.cstr:make",
    "electrochem": "pinn_jax.systems.electrochem:make",
}
_REGISTERED: dict[str, Callable[[], System]] = {}
_CACHE: dict[str, System] = {}


def names() -> tuple[str, ...]:
    """The registered system names (shipped ones first)."""
    return tuple(_SHIPPED) + tuple(n for n in _REGISTERED if n not in _SHIPPED)


def is_shipped(spec: str) -> bool:
    """Whether ``spec`` names a system shipped with pinn_jax, by name (``"cstr"``) or by its
    module path (``"pinn_jax.systems.cstr:make"``); resolving it imports nothing else."""
    return spec in _SHIPPED or spec in _SHIPPED.values()


def register(name: str, make: Callable[[], System], *, replace: bool = False) -> None:
    """Register ``make`` (no arguments, returns a ``System``) under ``name``.

    Raises ``ValueError`` for a name that is not a plain identifier, contains ``:``, or is
    taken (unless ``replace``; a shipped name cannot be replaced).
    """
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"register: system name {name!r} must be a Python identifier")
    if not callable(make):
        raise ValueError(f"register: make for system {name!r} must be callable, got {make!r}")
    if name in _SHIPPED or (name in _REGISTERED and not replace):
        raise ValueError(f"register: system name {name!r} is already registered")
    _REGISTERED[name] = make
    _CACHE.pop(name, None)


def _resolve(spec: str) -> Callable[[], System]:
    if spec in _REGISTERED:
        return _REGISTERED[spec]
    path = _SHIPPED.get(spec, spec)
    if ":" not in path:
        raise ValueError(f"unknown system {spec!r}; valid names: {', '.join(names())}, or an import "
                         "path 'package.module:function'")
    module_name, _, attr = path.partition(":")
    if not module_name or not attr:
        raise ValueError(f"system {spec!r}: an import path needs the form 'package.module:function'")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise ValueError(f"system {spec!r}: cannot import module {module_name!r} ({err}); put it "
                         "on PYTHONPATH or install its package") from err
    try:
        make = getattr(module, attr)
    except AttributeError as err:
        raise ValueError(f"system {spec!r}: module {module_name!r} has no function {attr!r}"
                         ) from err
    if not callable(make):
        raise ValueError(f"system {spec!r}: {module_name}.{attr} is not callable")
    return make


def get(spec: str) -> System:
    """The system named by ``spec`` (the same object on every call for the same spec).

    ``spec`` is a registered name or ``"package.module:function"``.  Raises ``ValueError``
    naming the spec when it is unknown, cannot be imported, lacks the function, or the
    function does not return a ``System``.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"unknown system {spec!r}; valid names: {', '.join(names())}, or an import "
                         "path 'package.module:function'")
    if spec in _CACHE:
        return _CACHE[spec]
    make = _resolve(spec)
    system = make()
    if not isinstance(system, System):
        raise ValueError(f"system {spec!r}: the function returned {type(system).__name__}, not a "
                         "pinn_jax System")
    system = dataclasses.replace(system, source=spec)
    _CACHE[spec] = system
    return system


__all__ = ["System", "get", "is_shipped", "names", "register"]
