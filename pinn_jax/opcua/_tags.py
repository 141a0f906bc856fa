"""The tag map: the OPC UA node id of each measured state, input, setpoint and status tag.

The defaults are the plant server's (``pinn_jax.opcua.PlantServer``): namespace index 2, string
ids ``{case}.x.{state}``, ``{case}.u.{input}``, ``{case}.sp.{state}`` and
``{case}.ctrl.{tag}``; a ``tags`` mapping in config replaces any of them, so the service
connects to a server with its own namespace."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

from pinn_jax.systems.base import System

STATUS_TAGS = ("mode", "heartbeat", "solve_ms", "alarms", "guard", "overruns")
"""The controller's status tags: ``mode`` (operator writable: auto, manual or hold), the
``heartbeat`` counter, the last ``solve_ms``, the ``alarms`` (text), whether the ``guard``
ran the sample on its fallback, and the count of cycle ``overruns``."""

MODES = ("auto", "manual", "hold")
"""Controller modes: ``auto`` moves the inputs; ``manual`` leaves them to the operator;
``hold`` keeps the last move; in manual and hold the controller tracks the applied inputs."""


class TagMap(NamedTuple):
    """Node ids (OPC UA strings, ``ns=2;s=cstr.x.CA``): ``states`` (nx,), ``inputs`` (nu,),
    ``setpoints`` per tracked state, ``status`` per ``STATUS_TAGS`` name, and the plant
    server's deterministic handshake method (``advance``, on the object ``plant``)."""

    states: tuple[str, ...]
    inputs: tuple[str, ...]
    setpoints: tuple[str, ...]
    status: dict[str, str]
    plant: str
    advance: str
    fault: str


def default_tags(system: System, tracked: tuple[int, ...], ns: int = 2,
                 prefix: str | None = None) -> TagMap:
    """The plant server's node ids for ``system`` with the tracked states ``tracked``, under
    ``prefix`` (default: the system's name; ``cstr_3`` for the fourth of several plants)."""
    c = system.name if prefix is None else prefix
    sid = lambda s: f"ns={ns};s={c}.{s}"  # noqa: E731
    return TagMap(tuple(sid(f"x.{n}") for n in system.state_names),
                  tuple(sid(f"u.{n}") for n in system.input_names),
                  tuple(sid(f"sp.{system.state_names[i]}") for i in tracked),
                  {t: sid(f"ctrl.{t}") for t in STATUS_TAGS},
                  sid("plant"), sid("plant.advance"), sid("plant.fault"))


def _check_id(key: str, value: Any) -> str:
    from asyncua import ua

    if not isinstance(value, str):
        raise ValueError(f"config opcua.tags.{key}={value!r}: must be a node id string "
                         "(ns=2;s=NAME or ns=2;i=NUMBER)")
    try:
        ua.NodeId.from_string(value)
    except Exception as err:  # asyncua raises several kinds on a malformed id
        raise ValueError(f"config opcua.tags.{key}={value!r}: not a node id ({err})") from err
    return value


def tag_map(system: System, tracked: tuple[int, ...], overrides: Mapping[str, Any] | None
            ) -> TagMap:
    """The default tags with ``overrides`` ({"states": {name: id}, "inputs": {...},
    "setpoints": {...}, "status": {...}, "plant"/"advance"/"fault": id}) applied;
    ``ValueError`` naming the key of an unknown name or a malformed node id."""
    base = default_tags(system, tracked)
    if not overrides:
        return base
    names = {"states": system.state_names, "inputs": system.input_names,
             "setpoints": tuple(system.state_names[i] for i in tracked), "status": STATUS_TAGS}
    out = base._asdict()
    for key, val in dict(overrides).items():
        if key in ("plant", "advance", "fault"):
            out[key] = _check_id(key, val)
            continue
        if key not in names:
            raise ValueError(f"config opcua.tags.{key}: unknown group (states, inputs, "
                             "setpoints, status, plant, advance, fault)")
        if not isinstance(val, Mapping):
            raise ValueError(f"config opcua.tags.{key}={val!r}: must map names to node ids")
        ids = dict(zip(names[key], base._asdict()[key] if key != "status"
                       else [base.status[t] for t in STATUS_TAGS], strict=True))
        for name, node in dict(val).items():
            if name not in ids:
                raise ValueError(f"config opcua.tags.{key}.{name}: unknown; the {key} are "
                                 f"{list(names[key])}")
            ids[name] = _check_id(f"{key}.{name}", node)
        out[key] = dict(ids) if key == "status" else tuple(ids[n] for n in names[key])
    return TagMap(**out)
