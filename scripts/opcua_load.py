"""The plant network under load: ``python -m pinn_jax.plant_server`` serving N plants and one
``python -m pinn_jax.serve`` process running N control loops against it on localhost, in
real time at one cycle per ``--cycle-s`` wall seconds (the plant time scaled to match), for
``--minutes``.  Writes ``OUT/load.json``: per loop the cycle-start lag (scheduled against
actual, ms), the overruns and late cycles, the solve and whole-cycle times, and per
historian its committed rows and ``PRAGMA integrity_check``; the service process's CPU time
per cycle.  ``--baseline-minutes M`` then runs the same load for M minutes with a read request
every cycle in place of the measurement subscription, recorded beside it
(``read_each_cycle``).

    python scripts/opcua_load.py --loops 20 --minutes 10 --baseline-minutes 3 --out results/opcua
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


def _load(case: str, loops: int, minutes: float, cycle_s: float, out: str, serve: list[str],
          db_name: str) -> dict | None:
    """One load run: the plant server and the service, then the service's summary and the
    historians' rows and integrity (None: the service failed)."""
    from pinn_jax.cli import setup

    exp = setup.experiment(setup.compose_case(case))
    factor = exp.system.dt * exp.system.seconds_per_time_unit / cycle_s
    cycles = int(minutes * 60 / cycle_s)
    db = os.path.join(out, db_name)
    dbs = [db] if loops == 1 else [db.replace(".db", f"_{i}.db") for i in range(loops)]
    for path in dbs:
        for ext in ("", "-wal", "-shm"):
            if os.path.exists(path + ext):
                os.remove(path + ext)
    port = _free_port()
    common = [f"case={case}", "opcua.allow_insecure=true", f"opcua.loops={loops}",
              f"opcua.time_factor={factor}", f"opcua.endpoint=opc.tcp://127.0.0.1:{port}/pinn_jax/",
              "hydra.run.dir=" + os.path.join(out, "hydra")]
    server = subprocess.Popen([sys.executable, "-m", "pinn_jax.plant_server", *common,
                               f"opcua.duration_s={minutes * 60 + 120}"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_port(port, 120)
        t0 = time.time()
        svc = subprocess.run([sys.executable, "-m", "pinn_jax.serve", *common,
                              f"opcua.cycles={cycles}", f"opcua.historian={db}", *serve],
                             capture_output=True, text=True, check=False)
        wall = time.time() - t0
    finally:
        server.kill()
    if svc.returncode != 0:
        print(svc.stderr[-4000:], file=sys.stderr)
        return None
    res = _last_json(svc.stdout)
    per = res["loops"] if "loops" in res else [res]
    hist = []
    for path in dbs:
        con = sqlite3.connect(path)
        hist.append({"rows": con.execute("SELECT COUNT(*) FROM cycles").fetchone()[0],
                     "integrity": con.execute("PRAGMA integrity_check").fetchone()[0]})
        con.close()
    return {"case": case, "loops": loops, "cycle_s": cycle_s, "cycles_per_loop": cycles,
            "time_factor": factor, "wall_s": wall, "serve": serve,
            "start_lag_p99_ms_max_over_loops": float(np.max(
                [lp["start_lag_ms"]["p99"] for lp in per])),
            "overruns": int(sum(lp["overruns"] for lp in per)),
            "late_cycles": int(sum(lp["late_cycles"] for lp in per)),
            "polled_reads": int(sum(lp["polled_reads"] for lp in per)),
            "service_overhead_ms_median_over_loops": float(np.median(
                [lp["service_overhead_ms"]["median"] for lp in per])),
            "process_cpu_ms_per_cycle": res["process_cpu_ms_per_cycle"],
            "historian_rows_missing": int(sum(cycles - h["rows"] for h in hist)),
            "historian_integrity": sorted({h["integrity"] for h in hist}),
            "per_loop": per, "historians": hist}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default="cstr")
    ap.add_argument("--loops", type=int, default=20)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--cycle-s", type=float, default=1.0)
    ap.add_argument("--out", default="results/opcua")
    ap.add_argument("--serve", nargs="*", default=[], help="more overrides for the service")
    ap.add_argument("--baseline-minutes", type=float, default=0.0,
                    help="then the same load for this long with a read request every cycle "
                         "(opcua.subscribe=false), recorded as read_each_cycle")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    out = _load(args.case, args.loops, args.minutes, args.cycle_s, args.out, args.serve,
                "load_historian.db")
    if out is None:
        return 1
    if args.baseline_minutes > 0:
        base = _load(args.case, args.loops, args.baseline_minutes, args.cycle_s, args.out,
                     [*args.serve, "opcua.subscribe=false"], "load_reads_historian.db")
        if base is None:
            return 1
        out["read_each_cycle"] = base
    path = os.path.join(args.out, "load.json")
    with open(path + ".tmp", "w") as f:
        json.dump(out, f, indent=1)
    os.replace(path + ".tmp", path)
    short = lambda r: {k: v for k, v in r.items()  # noqa: E731
                       if k not in ("per_loop", "historians", "read_each_cycle")}
    print(json.dumps({**short(out), "read_each_cycle": short(out.get("read_each_cycle", {}))},
                     indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
