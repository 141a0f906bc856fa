"""The plant network under load: ``python -m pinn_jax.plant_server`` serving N plants and one
``python -m pinn_jax.serve`` process running N control loops against it on localhost, in
real time at one cycle per ``--cycle-s`` wall seconds (the plant time scaled to match), for
``--minutes``.  Writes ``OUT/load.json``: per loop the cycle-start lag (scheduled against
actual, ms), the overruns and late cycles, the solve and whole-cycle times, and per
historian its committed rows and ``PRAGMA integrity_check``.

    python scripts/opcua_load.py --loops 20 --minutes 10 --out results/opcua
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sqlite3
import subprocess
import sys
import time

import numpy as np


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, timeout_s: float) -> None:
    t0 = time.time()
    while time.time() - t0 < timeout_s:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.5)
    raise RuntimeError(f"plant server did not open port {port} within {timeout_s} s")


def _last_json(text: str) -> dict:
    start = text.index("\n{") + 1 if not text.startswith("{") else 0
    return json.loads(text[start:])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default="cstr")
    ap.add_argument("--loops", type=int, default=20)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--cycle-s", type=float, default=1.0)
    ap.add_argument("--out", default="results/opcua")
    ap.add_argument("--serve", nargs="*", default=[], help="more overrides for the service")
    args = ap.parse_args(argv)
    from pinn_jax.cli import setup

    exp = setup.experiment(setup.compose_case(args.case))
    factor = exp.system.dt * exp.system.seconds_per_time_unit / args.cycle_s
    cycles = int(args.minutes * 60 / args.cycle_s)
    os.makedirs(args.out, exist_ok=True)
    db = os.path.join(args.out, "load_historian.db")
    dbs = [db] if args.loops == 1 else [db.replace(".db", f"_{i}.db") for i in range(args.loops)]
    for path in dbs:
        for ext in ("", "-wal", "-shm"):
            p = path + ext
            if os.path.exists(p):
                os.remove(p)
    port = _free_port()
    common = [f"case={args.case}", "opcua.allow_insecure=true", f"opcua.loops={args.loops}",
              f"opcua.time_factor={factor}", f"opcua.endpoint=opc.tcp://127.0.0.1:{port}/pinn_jax/",
              "hydra.run.dir=" + os.path.join(args.out, "hydra")]
    server = subprocess.Popen([sys.executable, "-m", "pinn_jax.plant_server", *common,
                               f"opcua.duration_s={args.minutes * 60 + 120}"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_port(port, 120)
        t0 = time.time()
        svc = subprocess.run([sys.executable, "-m", "pinn_jax.serve", *common,
                              f"opcua.cycles={cycles}", f"opcua.historian={db}", *args.serve],
                             capture_output=True, text=True, check=False)
        wall = time.time() - t0
    finally:
        server.kill()
    if svc.returncode != 0:
        print(svc.stderr[-4000:], file=sys.stderr)
        return 1
    res = _last_json(svc.stdout)
    loops = res["loops"] if "loops" in res else [res]
    hist = []
    for path in dbs:
        con = sqlite3.connect(path)
        hist.append({"rows": con.execute("SELECT COUNT(*) FROM cycles").fetchone()[0],
                     "integrity": con.execute("PRAGMA integrity_check").fetchone()[0]})
        con.close()
    lag_p99 = [lp["start_lag_ms"]["p99"] for lp in loops]
    out = {"case": args.case, "loops": args.loops, "cycle_s": args.cycle_s,
           "cycles_per_loop": cycles, "time_factor": factor, "wall_s": wall,
           "start_lag_p99_ms_max_over_loops": float(np.max(lag_p99)),
           "overruns": int(sum(lp["overruns"] for lp in loops)),
           "late_cycles": int(sum(lp["late_cycles"] for lp in loops)),
           "historian_rows_missing": int(sum(cycles - h["rows"] for h in hist)),
           "historian_integrity": sorted({h["integrity"] for h in hist}),
           "per_loop": loops, "historians": hist}
    with open(os.path.join(args.out, "load.json"), "w") as f:
        json.dump(out, f, indent=1)
    print(json.dumps({k: v for k, v in out.items() if k not in ("per_loop", "historians")},
                     indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
