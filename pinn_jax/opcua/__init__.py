"""pinn_jax on the plant network: a simulated plant as an OPC UA server (``PlantServer``,
``python -m pinn_jax.plant_server``) and the controller as an OPC UA client service
(``Service``, ``python -m pinn_jax.serve``), with the tag map (``tag_map``), the measurement
subscription (``Feed``), the measurement checks (``check``) and the historian
(``pinn_jax.historian``).  Needs the extra ``opcua`` (asyncua)."""

from pinn_jax.opcua._checks import REASONS, Reading, alarms, check
from pinn_jax.opcua._errors import refused
from pinn_jax.opcua._feed import Feed
from pinn_jax.opcua._plant import EPOCH, FAULTS, PlantServer
from pinn_jax.opcua._security import (
    Security,
    hash_password,
    make_certificates,
    password_of,
    read_users,
)
from pinn_jax.opcua._service import (
    Plan,
    Service,
    ServiceSettings,
)
from pinn_jax.opcua._state import state_from_json, state_json
from pinn_jax.opcua._tags import MODES, STATUS_TAGS, TagMap, default_tags, tag_map

__all__ = ["EPOCH", "FAULTS", "MODES", "REASONS", "STATUS_TAGS", "Feed", "Plan", "PlantServer",
           "Reading", "Security", "Service", "ServiceSettings", "TagMap", "alarms", "check",
           "default_tags", "hash_password", "make_certificates", "password_of", "read_users",
           "refused", "state_from_json", "state_json", "tag_map"]
