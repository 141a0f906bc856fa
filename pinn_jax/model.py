"""The trained predictor: ``PINNModel.predict`` / ``rollout``, and model directories on disk.

A model directory holds

    model.json      format version, system (name, and the spec that finds it again:
                    a registered name or ``module:function``), network shape, scaling, precision
    params.msgpack  network parameters (flax serialisation)
    config.yaml     the resolved configuration that produced it
    metrics.json    loss and NTK-weight histories, accuracy figures

Directories are written atomically: everything goes to a temporary sibling directory that is
renamed into place, so an interrupted save never leaves a model that half-loads.

Loading reads data only: the system comes from the caller (``system=``), or from a registered
or shipped name in ``model.json``; an import path recorded there is imported only with
``trust_system_spec=True``.  The trained models of the paper's cases ship inside the package
(``SHIPPED_DIR``, ``pinn_jax/models/``): a relative ``models/NAME`` that is not a directory
of the working directory names the shipped model ``NAME``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
from collections.abc import Mapping
from typing import Any

import flax.linen as nn
import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import certify, systems
from pinn_jax._types import Array
from pinn_jax.io import replace_dir, write_bytes, write_json
from pinn_jax.nets import Scaling, Windowed, apply_pinn, init_module, make_module
from pinn_jax.systems.base import System

FORMAT_VERSION = 1
_FILES = ("model.json", "params.msgpack")
_log = logging.getLogger(__name__)


class ModelFileError(ValueError):
    """A model directory is missing, partial, corrupt or does not match what was asked for."""


def _is_tracer(a: Any) -> bool:
    return isinstance(a, jax.core.Tracer)


@dataclasses.dataclass(frozen=True, eq=False)
class PINNModel:
    """A trained control-oriented PINN for ``system``.

    ``predict`` and ``rollout`` are pure functions of their array arguments (jit-, vmap- and
    grad-able); the parameters are held in ``dtype`` (float64 by default).
    """

    system: System
    net: nn.Module
    params: Any
    scaling: Scaling
    meta: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    path: str | None = None

    @property
    def dtype(self) -> Any:
        return jax.tree_util.tree_leaves(self.params)[0].dtype

    # ------------------------------------------------------------------ prediction

    def predict(self, x0: Array, u: Array, t: Array) -> Array:
        """PINN state X(t) (..., nx) from the state x0 (..., nx) at the start of a step under the
        input u (..., nu) held for a time t (...) in [0, t_max]; leading axes broadcast.

        For a DAE only the differential part of ``x0`` is used (the algebraic states follow
        from it and ``u``).
        """
        system = self.system
        x0, u, t = (a if isinstance(a, jax.Array) else jnp.asarray(a) for a in (x0, u, t))
        if x0.ndim < 1 or x0.shape[-1] != system.nx:
            raise ValueError(f"predict: x0 must have shape (..., {system.nx}), got {x0.shape}")
        if u.ndim < 1 or u.shape[-1] != system.nu:
            raise ValueError(f"predict: u must have shape (..., {system.nu}), got {u.shape}")
        for name, a in (("x0", x0), ("u", u), ("t", t)):
            if not jnp.issubdtype(a.dtype, jnp.number):
                raise ValueError(f"predict: {name} must be numeric, got dtype {a.dtype}")
        try:
            shape = jnp.broadcast_shapes(x0.shape[:-1], u.shape[:-1], t.shape)
        except ValueError as err:
            raise ValueError(
                f"predict: batch shapes of x0 {x0.shape[:-1]}, u {u.shape[:-1]} and t {t.shape} "
                "do not broadcast") from err
        if not _is_tracer(t):
            tv = np.asarray(t)
            if np.any(~np.isfinite(tv)) or np.any(tv < 0):
                raise ValueError(f"predict: t must be finite and >= 0, got {tv.tolist()}")
        dt = self.dtype
        x = jnp.broadcast_to(x0[..., : system.n_diff], shape + (system.n_diff,)).astype(dt)
        u = jnp.broadcast_to(u, shape + (system.nu,)).astype(dt)
        t = jnp.broadcast_to(t, shape).astype(dt)
        return apply_pinn(self.net, self.params, self.scaling, x, u, t, system)

    def step(self, x: Array, u: Array) -> Array:
        """One sampling step: ``predict(x, u, system.dt)``."""
        return self.predict(x, u, jnp.asarray(self.system.dt, self.dtype))

    def rollout(self, x0: Array, us: Array) -> Array:
        """Recursive (self-loop) prediction (..., N, nx) over N steps of ``system.dt`` from x0
        (..., nx) under the inputs us (..., N, nu), each held for one step."""
        system = self.system
        x0 = x0 if isinstance(x0, jax.Array) else jnp.asarray(x0)
        us = us if isinstance(us, jax.Array) else jnp.asarray(us)
        if x0.ndim < 1 or x0.shape[-1] != system.nx:
            raise ValueError(f"rollout: x0 must have shape (..., {system.nx}), got {x0.shape}")
        if us.ndim < 2 or us.shape[-1] != system.nu or us.shape[-2] < 1:
            raise ValueError(f"rollout: us must have shape (..., N, {system.nu}), got {us.shape}")
        dt = jnp.asarray(system.dt, self.dtype)

        def body(x, u):
            x_next = apply_pinn(self.net, self.params, self.scaling, x[..., : system.n_diff], u,
                                jnp.broadcast_to(dt, u.shape[:-1]), system)
            return x_next, x_next

        shape = jnp.broadcast_shapes(x0.shape[:-1], us.shape[:-2])
        x0 = jnp.broadcast_to(x0, shape + (system.nx,)).astype(self.dtype)
        us = jnp.broadcast_to(us, shape + us.shape[-2:]).astype(self.dtype)
        _, xs = jax.lax.scan(body, x0, jnp.moveaxis(us, -2, 0))
        return jnp.moveaxis(xs, 0, -2)

    # ------------------------------------------------------------------ error bounds

    @property
    def bound_settings(self) -> certify.BoundSettings:
        """The settings of ``error_bound`` and ``rollout_bound``: those ``model.json`` records
        under ``"bound"`` (its calibration factor), else the defaults (factor 1: uncalibrated)."""
        rec = self.meta.get("bound") if isinstance(self.meta, Mapping) else None
        return certify.DEFAULT if not rec else certify.settings_of(rec)

    def _bound_settings(self, calibrated: bool) -> certify.BoundSettings:
        s = self.bound_settings
        return s if calibrated else s._replace(factor=1.0)

    def error_bound(self, x0: Array, u: Array, t: Array, calibrated: bool = True) -> Array:
        """A bound (..., nx) on |predict(x0, u, t) - x(t)| per state, in state units, from the
        physics residual along the prediction (``pinn_jax.certify``); shapes as in
        ``predict``.  ``calibrated``: times the factor recorded in ``model.json`` (1 when
        none is recorded)."""
        system = self.system
        x0, u, t = (jnp.asarray(a, jnp.float64) for a in (x0, u, t))
        if not _is_tracer(t) and (np.any(~np.isfinite(np.asarray(t))) or np.any(np.asarray(t) < 0)):
            raise ValueError(f"error_bound: t must be finite and >= 0, got {np.asarray(t).tolist()}")
        if x0.ndim < 1 or x0.shape[-1] != system.nx or u.ndim < 1 or u.shape[-1] != system.nu:
            raise ValueError(f"error_bound: x0 must have shape (..., {system.nx}) and u (..., "
                             f"{system.nu}), got {x0.shape} and {u.shape}")
        shape = jnp.broadcast_shapes(x0.shape[:-1], u.shape[:-1], t.shape)
        flat = (jnp.broadcast_to(x0, shape + (system.nx,)).reshape(-1, system.nx),
                jnp.broadcast_to(u, shape + (system.nu,)).reshape(-1, system.nu),
                jnp.broadcast_to(t, shape).reshape(-1))
        s = self._bound_settings(calibrated)
        b = jax.vmap(lambda a, v, w: certify.local_bound(self, a, v, w, s))(*flat)
        return b.reshape(shape + (system.nx,))

    def rollout_bound(self, x0: Array, us: Array, calibrated: bool = True) -> Array:
        """A bound (..., N, nx) on the error of ``rollout(x0, us)`` per step and state: each
        step's residual bound carried to the later steps by the transitions of the
        linearisation along the prediction (``pinn_jax.certify.horizon_bound``); shapes as in
        ``rollout``."""
        system = self.system
        x0, us = jnp.asarray(x0, jnp.float64), jnp.asarray(us, jnp.float64)
        if x0.ndim < 1 or x0.shape[-1] != system.nx or us.ndim < 2 or us.shape[-1] != system.nu:
            raise ValueError(f"rollout_bound: x0 must have shape (..., {system.nx}) and us (..., "
                             f"N, {system.nu}), got {x0.shape} and {us.shape}")
        shape = jnp.broadcast_shapes(x0.shape[:-1], us.shape[:-2])
        fx = jnp.broadcast_to(x0, shape + (system.nx,)).reshape(-1, system.nx)
        fu = jnp.broadcast_to(us, shape + us.shape[-2:]).reshape((-1,) + us.shape[-2:])
        s = self._bound_settings(calibrated)
        b = jax.vmap(lambda a, v: certify.horizon_bound(self, a, v, s))(fx, fu)
        return b.reshape(shape + us.shape[-2:-1] + (system.nx,))

    # ------------------------------------------------------------------ trained domain

    def domain_excess(self, x0: Array, u: Array, t: Array | None = None) -> Array:
        """How far (x0, u, t) lies outside the trained box, as a fraction of each range
        (max over variables; 0 inside).  Shapes as in ``predict``; returns (...)."""
        system, sc = self.system, self.scaling
        x0, u = jnp.asarray(x0), jnp.asarray(u)
        t = jnp.asarray(system.dt if t is None else t)
        shape = jnp.broadcast_shapes(x0.shape[:-1], u.shape[:-1], t.shape)
        v = jnp.concatenate([
            jnp.broadcast_to(x0[..., : system.n_diff], shape + (system.n_diff,)),
            jnp.broadcast_to(u, shape + (system.nu,)),
            jnp.broadcast_to(t, shape)[..., None]], axis=-1)
        lo, hi = jnp.asarray(sc.in_lo), jnp.asarray(sc.in_hi)
        excess = jnp.maximum(lo - v, v - hi) / (hi - lo)
        return jnp.max(jnp.maximum(excess, 0.0), axis=-1)

    def in_domain(self, x0: Array, u: Array, t: Array | None = None, tol: float = 1e-9) -> Array:
        """True where (x0, u, t) lies inside the box the PINN was trained on."""
        return self.domain_excess(x0, u, t) <= tol

    def __repr__(self) -> str:
        w = self.net
        return (f"PINNModel({self.system.name!r}, {w.depth}x{w.width} {w.activation}, "
                f"dtype={self.dtype}, path={self.path!r})")


# ----------------------------------------------------------------------------- files


def _scaling_to_json(sc: Scaling) -> dict:
    return {"in_lo": sc.in_lo.tolist(), "in_hi": sc.in_hi.tolist(),
            "out_scale": sc.out_scale.tolist(), "out_center": sc.out_center.tolist(),
            "t_max": sc.t_max, "n_diff": sc.n_diff, "ansatz": sc.ansatz,
            "jac_pattern": None if sc.jac_pattern is None else np.argwhere(sc.jac_pattern).tolist()}


def _scaling_from_json(d: Mapping[str, Any]) -> Scaling:
    n, nz = int(d["n_diff"]), d.get("jac_pattern")
    pattern = None if nz is None else np.zeros((n, n), bool)
    if nz:
        pattern[tuple(np.asarray(nz, int).T)] = True
    return Scaling(np.asarray(d["in_lo"], np.float64), np.asarray(d["in_hi"], np.float64),
                   np.asarray(d["out_scale"], np.float64), np.asarray(d["out_center"], np.float64),
                   float(d["t_max"]), n, str(d.get("ansatz", "plain")), pattern)


def _net_meta(net: nn.Module) -> dict[str, Any]:
    meta = {"width": net.width, "depth": net.depth, "out": net.out, "activation": net.activation}
    if isinstance(net, Windowed):
        meta["local"] = {"width": net.local_width, "depth": net.local_depth,
                         "centres": net.centres, "n_window": net.n_window,
                         "radius": [float(r) for r in net.radius]}
    return meta


def save_model(path: str, system: System, net: nn.Module, params: Any, scaling: Scaling, *,
               config_yaml: str = "", metrics: Mapping[str, Any] | None = None,
               extra_files: Mapping[str, bytes] | None = None,
               calibration: Mapping[str, Any] | None = None) -> str:
    """Write a model directory at ``path`` atomically (replacing any previous one);
    ``calibration`` (``info["calibration"]`` of a run with learned parameters) goes into
    ``model.json``, and ``load_pinn`` then returns the calibrated system with the model."""
    leaves = jax.tree_util.tree_leaves(params)
    meta = {
        "format": FORMAT_VERSION,
        "system": system.name,
        "system_spec": system.source or system.name,
        "net": _net_meta(net),
        "dtype": str(leaves[0].dtype),
        "n_params": int(sum(np.prod(p.shape) for p in jax.tree_util.tree_leaves(
            params.get("params", params) if isinstance(params, Mapping) else params))),
        "scaling": _scaling_to_json(scaling),
    }
    if calibration is not None:
        meta["calibration"] = dict(calibration)

    def fill(tmp: str) -> None:
        write_bytes(os.path.join(tmp, "params.msgpack"), flax.serialization.to_bytes(params))
        write_bytes(os.path.join(tmp, "config.yaml"), config_yaml.encode())
        for name, data in (extra_files or {}).items():
            write_bytes(os.path.join(tmp, name), data)
        write_json(os.path.join(tmp, "metrics.json"), dict(metrics or {}))
        # model.json last: a directory without it is recognisably incomplete
        write_json(os.path.join(tmp, "model.json"), meta)

    return replace_dir(path, fill)


SHIPPED_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "models")
"""The directory of the models shipped with the package (``make train`` writes them there)."""


def shipped_models() -> tuple[str, ...]:
    """The names of the shipped model directories (``cstr``, ``electrochem``, ...)."""
    if not os.path.isdir(SHIPPED_DIR):
        return ()
    return tuple(sorted(n for n in os.listdir(SHIPPED_DIR)
                        if os.path.isfile(os.path.join(SHIPPED_DIR, n, "model.json"))))


def find_model_dir(path: str) -> str:
    """The model directory that ``path`` names, as an absolute path.

    ``path`` itself when it is a directory; otherwise a relative ``models/NAME`` (the configs'
    ``model_dir``) names the shipped model ``NAME`` in ``SHIPPED_DIR``, so that an installed
    package finds its models from any working directory.  Raises ``ModelFileError`` naming
    ``path`` and the locations tried when neither exists.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise ModelFileError(f"model directory must be a path, got {path!r}")
    path = os.fspath(path)
    if os.path.isdir(path):
        return os.path.abspath(path)
    parts = os.path.normpath(path).split(os.sep)
    if not os.path.isabs(path) and len(parts) == 2 and parts[0] == "models":
        shipped = os.path.join(SHIPPED_DIR, parts[1])
        if os.path.isdir(shipped):
            return shipped
        raise ModelFileError(f"model directory {path!r} does not exist, and {parts[1]!r} is not "
                             f"a shipped model ({', '.join(shipped_models()) or 'none'}); tried "
                             f"{os.path.abspath(path)}, {shipped}")
    raise ModelFileError(f"model directory {path!r} does not exist; tried {os.path.abspath(path)}")


def record_bound(path: str, bound: Mapping[str, Any]) -> str:
    """Write the bound calibration ``bound`` (``pinn_jax.certify.record``) into the
    ``model.json`` of the model directory ``path`` (atomically; the parameters are not
    touched); returns the directory."""
    path = find_model_dir(path)
    meta, _ = _read_meta(path)
    try:
        certify.settings_of(bound)
    except ValueError as err:
        raise ModelFileError(f"bound calibration for {path!r}: {err}") from err
    meta["bound"] = dict(bound)
    write_json(os.path.join(path, "model.json"), meta)
    return path


def _read_meta(path: str) -> tuple[dict[str, Any], Scaling]:
    missing = [f for f in _FILES if not os.path.isfile(os.path.join(path, f))]
    if missing:
        raise ModelFileError(f"model directory {path!r} is incomplete: missing {missing}")
    try:
        with open(os.path.join(path, "model.json")) as fh:
            meta = json.load(fh)
        for key in ("system", "net", "scaling"):
            if key not in meta:
                raise KeyError(key)
        scaling = _scaling_from_json(meta["scaling"])
        fmt = meta["format"]
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise ModelFileError(f"model.json in {path!r} is corrupt: {err}") from err
    if fmt != FORMAT_VERSION:
        raise ModelFileError(f"model in {path!r} has format {fmt}, expected {FORMAT_VERSION}")
    return meta, scaling


def _recorded_system(path: str, name: str, spec: str, trust: bool) -> System:
    """The system that model.json records: a registered or shipped name (or a shipped module's
    path) always; an import path only when ``trust``, since it would run the code it names."""
    known = systems.names()
    if not (trust or spec in known or systems.is_shipped(spec)):
        if name in known:
            return systems.get(name)
        raise ModelFileError(
            f"model in {path!r} names its system by the import path {spec!r}; load_pinn does "
            "not import code named in a model file: pass system=<System or spec> (for example "
            f"system={spec!r}) or trust_system_spec=True if you trust this model directory")
    try:
        return systems.get(spec)
    except ValueError as err:
        raise ModelFileError(f"model in {path!r} (system {spec!r}): {err} (pass "
                             "system=<System or spec>, or make its module importable)") from err


def _check_network(path: str, meta: Mapping[str, Any], scaling: Scaling, system: System,
                   net: Mapping[str, Any] | None) -> None:
    name, net_meta = meta["system"], meta["net"]
    if system.name != name:
        raise ModelFileError(f"model in {path!r} was trained for system {name!r}, not "
                             f"{system.name!r}")
    if net is not None:
        for k in ("width", "depth", "activation"):
            if k in net and net[k] != net_meta[k]:
                raise ModelFileError(
                    f"model in {path!r} has network {k}={net_meta[k]!r}, expected {net[k]!r}")
    if system.n_diff != scaling.n_diff:
        raise ModelFileError(f"model in {path!r} has {scaling.n_diff} differential states, system "
                             f"{name!r} has {system.n_diff}")
    if int(net_meta["out"]) != system.nx:
        raise ModelFileError(f"model in {path!r} has {net_meta['out']} outputs, system {name!r} "
                             f"has {system.nx} states")


def _read_params(path: str, template: Any, net_meta: Mapping[str, Any]) -> Any:
    try:
        with open(os.path.join(path, "params.msgpack"), "rb") as fh:
            raw = flax.serialization.msgpack_restore(fh.read())
    except Exception as err:  # noqa: BLE001 - any decoding failure means a corrupt file
        raise ModelFileError(f"params.msgpack in {path!r} is corrupt: {err}") from err
    t_flat = flax.traverse_util.flatten_dict(flax.serialization.to_state_dict(template))
    try:
        r_flat = flax.traverse_util.flatten_dict(raw)
    except Exception as err:  # noqa: BLE001
        raise ModelFileError(f"params.msgpack in {path!r} is corrupt: {err}") from err
    if set(t_flat) != set(r_flat):
        raise ModelFileError(
            f"params.msgpack in {path!r} does not match the network in model.json "
            f"({net_meta['depth']}x{net_meta['width']}): layers differ")
    for k, v in t_flat.items():
        if np.shape(r_flat[k]) != v.shape:
            raise ModelFileError(
                f"params.msgpack in {path!r}: parameter {'/'.join(k)} has shape "
                f"{np.shape(r_flat[k])}, the network in model.json needs {v.shape}")
        if not np.all(np.isfinite(r_flat[k])):
            raise ModelFileError(f"params.msgpack in {path!r}: parameter {'/'.join(k)} is not finite")
    return flax.serialization.from_state_dict(template, raw)


def calibration_of(path: str) -> dict[str, Any] | None:
    """The calibration that the model directory ``path`` records in ``model.json`` (estimates
    ``params``, ``std_errors``, ...), or None."""
    meta, _ = _read_meta(find_model_dir(path))
    return _recorded_calibration(path, meta)


def _recorded_calibration(path: str, meta: Mapping[str, Any]) -> dict[str, Any] | None:
    """The calibration in the model.json contents ``meta`` of ``path``, checked, or None."""
    calib = meta.get("calibration")
    if calib is None:
        return None
    params = calib.get("params") if isinstance(calib, Mapping) else None
    if not isinstance(params, Mapping) or not all(
            isinstance(v, (int, float)) and math.isfinite(v) for v in params.values()):
        raise ModelFileError(f"model.json in {path!r} is corrupt: calibration without finite "
                             "params")
    return dict(calib)


def _calibrated(path: str, system: System, calib: Mapping[str, Any] | None) -> System:
    if calib is None:
        return system
    from pinn_jax.training import calibrated

    try:
        return calibrated(system, calib["params"])
    except ValueError as err:
        raise ModelFileError(f"model in {path!r}: {err}") from err


def load_pinn(path: str, *, system: str | System | None = None,
              net: Mapping[str, Any] | None = None, dtype: Any = jnp.float64,
              trust_system_spec: bool = False) -> PINNModel:
    """Load a model directory written by the train CLI.

    Args:
        path: the directory; a relative ``models/NAME`` that does not exist in the working
            directory is the shipped model ``NAME`` (``find_model_dir``).
        system: the system to load it for: a ``System``, or a spec for
            ``pinn_jax.systems.get`` (registered name or ``module:function``); its name must be
            the one the model was trained for.  ``None``: the system that ``model.json``
            records, when that is a registered or shipped name.
        net: when given, the network shape ({width, depth, activation}) it must have.
        dtype: dtype of the predictor's parameters (float64 by default).
        trust_system_spec: with ``system=None``, also import the ``module:function`` that
            ``model.json`` records.  Off by default: a model directory is data, and importing
            the module it names would run that module's code.

    A model trained with learned parameters (``train.learn_params``) comes with the calibrated
    system: ``model.system.params`` holds the estimates that ``model.json`` records.

    Raises ``ModelFileError`` (a ``ValueError``) saying what is missing, corrupt or mismatched,
    or that the recorded system is an import path that needs ``system=`` or
    ``trust_system_spec=True``.
    """
    path = find_model_dir(path)
    meta, scaling = _read_meta(path)
    if system is not None and not isinstance(system, (str, System)):
        raise ModelFileError(f"load_pinn: system must be a System or a system spec (str), got "
                             f"{type(system).__name__}")
    if system is None:
        system = _recorded_system(path, meta["system"], meta.get("system_spec", meta["system"]),
                                  bool(trust_system_spec))
    elif isinstance(system, str):
        try:
            system = systems.get(system)
        except ValueError as err:
            raise ModelFileError(f"model in {path!r} (system {system!r}): {err}") from err
    _check_network(path, meta, scaling, system, net)
    if meta.get("bound") is not None:
        try:
            certify.settings_of(meta["bound"])
        except ValueError as err:
            raise ModelFileError(f"model.json in {path!r} is corrupt: {err}") from err
    system = _calibrated(path, system, _recorded_calibration(path, meta))
    net_meta = meta["net"]
    stored = jnp.float32 if meta.get("dtype") == "float32" else jnp.float64
    module = make_module(system.n_diff, system.n_alg, scaling.ansatz, int(net_meta["width"]),
                         int(net_meta["depth"]), str(net_meta["activation"]), stored,
                         net_meta.get("local"))
    params = _read_params(path, init_module(module, scaling, jax.random.PRNGKey(0)), net_meta)
    params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), params)
    _log.info("model for %r loaded from %s", system.name, path)
    return PINNModel(system=system, net=module.clone(dtype=dtype), params=params,
                     scaling=scaling, meta=meta, path=path)


def from_training(result: Any, system: System, dtype: Any = jnp.float64) -> PINNModel:
    """A predictor straight from a ``TrainResult`` (no files)."""
    params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), result.params)
    module = result.net.clone(dtype=dtype)
    return PINNModel(system=system, net=module, params=params, scaling=result.scaling)
