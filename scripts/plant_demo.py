"""The controller on the plant network, end to end on localhost (``make plant-demo``): the
plant server (``python -m pinn_jax.plant_server``) in accelerated real time, secured by a
fresh self-signed certificate pair and a user, and the guarded PINN-MPC as a service
(``python -m pinn_jax.serve``) over the case's schedule; mid-run a NaN, a frozen and a bad
measurement and a dropped connection are injected through the server's ``fault`` method.
Writes ``OUT/historian.db``, its export ``OUT/run.csv`` (the plant data of
``train.data``), ``OUT/summary.json`` and ``OUT/fig_plant.png``.

    python scripts/plant_demo.py --case cstr --cycle-s 0.25 --out results/plant_demo
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import time

import numpy as np

FAULTS = ((30, "nan", 1, 2, 0.0), (55, "freeze", 0, 4, 0.0), (80, "bad", 0, 2, 0.0),
          (100, "drop", 0, 1, 0.0))
"""(cycle, kind, state index, samples, value) injected during the run."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _inject(endpoint: str, sec, tags, names, hist_path: str, stop: asyncio.Event) -> None:
    """Call the server's ``fault`` method as each fault's cycle is reached in the historian."""
    import sqlite3

    from asyncua import Client, ua

    pending = list(FAULTS)
    while pending and not stop.is_set():
        await asyncio.sleep(0.05)
        try:
            with sqlite3.connect(hist_path) as con:
                k = con.execute("SELECT MAX(k) FROM cycles").fetchone()[0]
        except sqlite3.Error:
            continue
        if k is None or k + 1 < pending[0][0]:
            continue
        cyc, kind, i, samples, value = pending.pop(0)
        c = Client(endpoint, timeout=4)
        await sec.apply_client(c)
        await c.connect()
        try:
            await c.get_node(ua.NodeId.from_string(tags.plant)).call_method(
                ua.NodeId.from_string(tags.fault), kind, names[i], ua.Variant(samples, ua.VariantType.Int64),
                float(value))
        finally:
            await c.disconnect()


def _figure(system, rows, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([r["t"] for r in rows])
    x = np.stack([r["x_raw"] for r in rows])
    why = np.stack([r["rejected"] for r in rows])
    u = np.stack([r["u"] for r in rows])
    sp = np.stack([r["setpoint"] for r in rows])
    fig, ax = plt.subplots(system.nx + system.nu, 1, figsize=(8, 2.0 * (system.nx + system.nu)),
                           sharex=True)
    for i, name in enumerate(system.state_names):
        ok = why[:, i] == 0
        ax[i].plot(t[ok], x[ok, i], ".", ms=3, label="measured")
        ax[i].plot(t[~ok], np.where(np.isfinite(x[~ok, i]), x[~ok, i], np.nan), "rx",
                   label="rejected")
        ax[i].set_ylabel(f"{name} [{system.state_units[i]}]")
    ax[0].plot(t, sp[:, 0], "k--", lw=1, label="setpoint")
    ax[0].legend(fontsize=7)
    for j, name in enumerate(system.input_names):
        ax[system.nx + j].step(t, u[:, j], where="post")
        ax[system.nx + j].set_ylabel(f"{name} [{system.input_units[j]}]")
    ax[-1].set_xlabel(f"t [{system.time_unit}]")
    fig.suptitle(f"{system.name} on the plant network (OPC UA, guarded PINN-MPC)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default="cstr")
    ap.add_argument("--cycle-s", type=float, default=0.25)
    ap.add_argument("--out", default="results/plant_demo")
    args = ap.parse_args(argv)
    from pinn_jax import historian, opcua
    from pinn_jax.cli import setup
    from pinn_jax.io import write_json, write_text

    exp = setup.experiment(setup.compose_case(args.case))
    os.makedirs(args.out, exist_ok=True)
    certs = opcua.make_certificates(os.path.join(args.out, "certs"))
    users = os.path.join(args.out, "certs", "users")
    with open(users, "w") as f:
        f.write("operator:" + opcua.hash_password("demo-password") + "\n")
    db = os.path.join(args.out, "historian.db")
    for ext in ("", "-wal", "-shm"):
        if os.path.exists(db + ext):
            os.remove(db + ext)
    port = _free_port()
    ep = f"opc.tcp://127.0.0.1:{port}/pinn_jax/"
    factor = exp.system.dt * exp.system.seconds_per_time_unit / args.cycle_s
    common = [f"case={args.case}", f"opcua.time_factor={factor}", f"opcua.endpoint={ep}",
              f"opcua.security.certificate={certs['server_cert']}",
              f"opcua.security.private_key={certs['server_key']}",
              "hydra.run.dir=" + os.path.join(args.out, "hydra")]
    env = {**os.environ, "PLANT_DEMO_PASSWORD": "demo-password"}
    server = subprocess.Popen([sys.executable, "-m", "pinn_jax.plant_server", *common,
                               f"opcua.security.users_file={users}",
                               f"opcua.duration_s={exp.steps * args.cycle_s + 600}"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    client_sec = opcua.Security("SignAndEncrypt", certs["client_cert"], certs["client_key"],
                                certs["server_cert"], user="operator", password="demo-password")
    tags = opcua.default_tags(exp.system, exp.tracked)
    try:
        time.sleep(8)
        svc = subprocess.Popen(
            [sys.executable, "-m", "pinn_jax.serve", *common[:2], f"opcua.endpoint={ep}",
             f"opcua.security.certificate={certs['client_cert']}",
             f"opcua.security.private_key={certs['client_key']}",
             f"opcua.security.server_certificate={certs['server_cert']}",
             "opcua.security.user=operator", "opcua.security.password_env=PLANT_DEMO_PASSWORD",
             f"opcua.cycles={exp.steps}", f"opcua.historian={db}", common[-1]],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)

        async def watch() -> None:
            stop = asyncio.Event()
            task = asyncio.create_task(_inject(ep, client_sec, tags, exp.system.state_names,
                                               db, stop))
            while svc.poll() is None:
                await asyncio.sleep(0.2)
            stop.set()
            await asyncio.gather(task, return_exceptions=True)

        asyncio.run(watch())
        out, err = svc.communicate()
    finally:
        server.kill()
    if svc.returncode != 0:
        print(err[-4000:], file=sys.stderr)
        return 1
    summary = json.loads(out[out.index("{"):])
    h = historian.Historian(db, historian.meta_of(exp.system))
    rows = h.rows()
    h.close()
    write_text(os.path.join(args.out, "run.csv"), historian.export_csv(db, exp.system))
    _figure(exp.system, rows, os.path.join(args.out, "fig_plant.png"))
    alarms = sorted({a for r in rows for a in r["alarms"]})
    gaps = np.diff([r["wall_time"] for r in rows]) / args.cycle_s  # in cycles; 1 on time
    write_json(os.path.join(args.out, "summary.json"),
               {"case": args.case, "cycle_s": args.cycle_s, "time_factor": factor,
                "faults": [list(f) for f in FAULTS], "service": summary,
                "historian_rows": len(rows), "alarms": alarms,
                "largest_gap_cycles": float(np.max(gaps))})
    print(json.dumps({"service": summary, "historian_rows": len(rows), "alarms": alarms,
                      "largest_gap_cycles": float(np.max(gaps))}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
