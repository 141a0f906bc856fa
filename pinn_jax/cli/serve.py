"""Hydra entry points of the plant network: ``python -m pinn_jax.plant_server`` (a simulated
plant as an OPC UA server) and ``python -m pinn_jax.serve`` (the controller as an OPC UA
client service), both on the closed-loop config (``case=``, ``plant.params``, ``mpc.*``)
plus ``opcua.*``.

    python -m pinn_jax.plant_server case=cstr opcua.allow_insecure=true opcua.time_factor=60
    python -m pinn_jax.serve case=cstr model=pinn opcua.endpoint=opc.tcp://HOST:PORT/pinn_jax/

A bad config (an unknown tag, a staleness limit <= 0, an endpoint that is not opc.tcp)
exits 2 naming the key, before anything is written to the plant.
"""

from __future__ import annotations

import asyncio
import json
import logging
import sys
import time
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf

from pinn_jax.cli import config, setup
from pinn_jax.cli.runs import or_exit

config.register()
log = logging.getLogger("pinn_jax.serve")


def _opcua(cfg: Any) -> Any:
    """The checked ``opcua`` section (``ValueError`` naming the key)."""
    o = cfg.opcua
    if not str(o.endpoint).startswith("opc.tcp://"):
        raise ValueError(f"config opcua.endpoint={o.endpoint!r}: must be opc.tcp://HOST:PORT/PATH")
    if o.staleness_s is not None and not o.staleness_s > 0:
        raise ValueError(f"config opcua.staleness_s={o.staleness_s!r}: must be > 0 (plant s)")
    if not o.time_factor > 0:
        raise ValueError(f"config opcua.time_factor={o.time_factor!r}: must be > 0")
    if o.deadline_s is not None and not o.deadline_s >= 0:
        raise ValueError(f"config opcua.deadline_s={o.deadline_s!r}: must be >= 0 (0: none)")
    if not o.publishing_ms >= 0:
        raise ValueError(f"config opcua.publishing_ms={o.publishing_ms!r}: must be >= 0 "
                         "(wall ms; 0: the server's fastest)")
    if o.loops < 1:
        raise ValueError(f"config opcua.loops={o.loops!r}: must be >= 1")
    if o.loops > 1 and o.tags:
        raise ValueError("config opcua.tags: a tag map is for one loop (opcua.loops=1)")
    if o.reject_limit < 1 or o.cycles < 0:
        raise ValueError(f"config opcua.reject_limit={o.reject_limit} / cycles={o.cycles}: "
                         "need reject_limit >= 1 and cycles >= 0")
    if o.security.mode not in ("SignAndEncrypt", "Sign"):
        raise ValueError(f"config opcua.security.mode={o.security.mode!r}: must be "
                         "SignAndEncrypt or Sign")
    if o.security.certificate is None:
        if not o.allow_insecure:
            raise ValueError("config opcua.allow_insecure=false: this connection would be "
                             "unsecured (no opcua.security.certificate); set "
                             "opcua.allow_insecure=true to accept that")
        log.warning("unsecured OPC UA connection to %s (opcua.allow_insecure=true)", o.endpoint)
    return o


def security(o: Any, end: str) -> Any:
    """The ``Security`` of ``end`` ("server" or "client") from ``opcua.security``, or None;
    the client's password from its file or environment variable."""
    from pinn_jax.opcua import Security, password_of

    s = o.security
    if s.certificate is None:
        return None
    if end == "server":
        if s.users_file is None:
            raise ValueError("config opcua.security.users_file=None: a secured plant server "
                             "needs its users (user:hash lines, pinn_jax.opcua.hash_password)")
        return Security(s.mode, s.certificate, s.private_key, users_file=s.users_file)
    return Security(s.mode, s.certificate, s.private_key, s.server_certificate, user=s.user,
                    password=password_of(s.password_file, s.password_env))


def _tags(exp: Any, o: Any) -> Any:
    from pinn_jax import opcua

    return opcua.tag_map(exp.system, exp.tracked, OmegaConf.to_container(o.tags) or None)


def plant_server(cfg: Any) -> dict[str, Any]:
    """Serve the plant of ``cfg`` until ``opcua.duration_s`` (real time) or forever."""
    from pinn_jax import opcua

    exp = setup.experiment(cfg)
    o = _opcua(cfg)
    srv = opcua.PlantServer(exp.system, _tags(exp, o), exp.x0, exp.u_prev, exp.setpoint,
                            endpoint=o.endpoint, seed=exp.seed,
                            deterministic=bool(o.deterministic),
                            time_factor=float(o.time_factor), plant_system=exp.plant_system,
                            security=security(o, "server"), plants=int(o.loops),
                            tracked=exp.tracked)

    async def main() -> None:
        await srv.start()
        try:
            if o.deterministic:  # the controller's advance calls step the plant
                await (asyncio.Event().wait() if o.duration_s <= 0
                       else asyncio.sleep(float(o.duration_s)))
            else:
                await srv.run(float(o.duration_s) if o.duration_s > 0 else float("inf"))
        finally:
            await srv.stop()

    asyncio.run(main())
    return {"samples": srv.state.k}


def serve(cfg: Any) -> dict[str, Any]:
    """Run the controller service of ``cfg`` (``opcua.loops`` loops, each on its own cycle,
    spread over the cycle, with its own historian ``NAME_{i}.db``); its summary (one per
    loop under ``loops`` when there are several) and ``process_cpu_ms_per_cycle``, the
    process's CPU time (every thread, once every loop has connected) per cycle of all loops
    after that."""
    from pinn_jax import historian, opcua

    exp = setup.experiment(cfg)
    o = _opcua(cfg)
    n = int(o.loops)
    ctrl = setup.controller(exp)
    plan = opcua.Plan(exp.system, ctrl, exp.settings, exp.tracked, exp.measured, exp.estimator,
                      exp.x0, exp.u_prev)
    period = exp.system.dt * exp.system.seconds_per_time_unit / float(o.time_factor)
    sec = security(o, "client")
    services, dbs = [], []
    for i in range(n):
        tags = _tags(exp, o) if n == 1 else opcua.default_tags(
            exp.system, exp.tracked, prefix=f"{exp.system.name}_{i}")
        s = opcua.ServiceSettings(str(o.endpoint), bool(o.deterministic), float(o.time_factor),
                                  o.staleness_s, int(o.reject_limit), int(o.cycles),
                                  deadline_s=o.deadline_s, phase_s=i * period / n,
                                  subscribe=bool(o.subscribe),
                                  publishing_ms=float(o.publishing_ms))
        path = None if o.historian is None else (
            str(o.historian) if n == 1 else str(o.historian).replace(".db", "") + f"_{i}.db")
        h = None if path is None else historian.Historian(path, historian.meta_of(exp.system))
        dbs.append(h)
        services.append(opcua.Service(plan, tags, s, h, sec))

    async def main() -> tuple[list[dict[str, Any]], float, int]:
        runs = asyncio.gather(*(svc.run() for svc in services))
        while not runs.done() and not all(svc.connections for svc in services):
            await asyncio.sleep(0.01)  # the CPU from when every loop has connected
        cpu0, done0 = time.process_time(), sum(svc.counts["cycles"] for svc in services)
        return list(await runs), cpu0, done0

    try:
        out, cpu0, done0 = asyncio.run(main())
    finally:
        for h in dbs:
            if h is not None:
                h.close()
    cpu = {"process_cpu_ms_per_cycle": 1e3 * (time.process_time() - cpu0)
           / max(1, sum(o["cycles"] for o in out) - done0)}
    return {**out[0], **cpu} if n == 1 else {"loops": out, **cpu}


def _main(fn: Any, cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    logging.getLogger("asyncua").setLevel(logging.WARNING)
    # the solve runs in a worker thread (its deadline); a short GIL switch interval hands
    # its result back to the event loop in 0.1 ms rather than the default 5 ms
    sys.setswitchinterval(1e-4)
    out_dir = HydraConfig.get().runtime.output_dir
    out = or_exit(fn, cfg, run_dir=out_dir)
    print(json.dumps(out, indent=1, default=str))


def main_certs(argv: list[str]) -> int:
    """``python -m pinn_jax.serve certs --out DIR [--host HOST]``: self-signed certificate and
    key pairs for the plant server and the service."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m pinn_jax.serve certs")
    ap.add_argument("--out", required=True)
    ap.add_argument("--host", default="127.0.0.1")
    args = ap.parse_args(argv)
    from pinn_jax.opcua import make_certificates

    for name, path in make_certificates(args.out, args.host).items():
        print(f"{name}: {path}")
    return 0


@config.guard_config_dir
@hydra.main(version_base="1.3", config_path=config.CONF_DIR, config_name="mpc")
def main_plant_server(cfg: DictConfig) -> None:
    _main(plant_server, cfg)


@config.guard_config_dir
@hydra.main(version_base="1.3", config_path=config.CONF_DIR, config_name="mpc")
def main_serve(cfg: DictConfig) -> None:
    _main(serve, cfg)


__all__ = ["main_certs", "main_plant_server", "main_serve", "plant_server", "security", "serve"]
