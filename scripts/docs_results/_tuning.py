"""The tuning page, from ``results/tune_<case>/tune.json`` and the ``closed_loop_gradient``
rows of ``results/benchmark.json``."""

from __future__ import annotations

from ._format import CASES, RESULTS, exists, load, machine, num, page, table


def _tune(case: str) -> str:
    return f"{RESULTS}/tune_{case}/tune.json"


def _value(v) -> str:
    return f"({', '.join(num(x, 3) for x in v if x != 0.0)})" if isinstance(v, list) else num(v, 3)


def _change(before: float, after: float) -> str:
    return f"{num(before, 4)} -> {num(after, 4)} ({100 * (after / before - 1):+.1f} %)"


def _row(case: str, t: dict) -> list[str]:
    moved = "; ".join(f"{k} {_value(t['initial'][k])} -> {_value(t['tuned'][k])}"
                      for k in t["params"])
    h = t["heldout"]
    return [case, ", ".join(t["params"]), moved,
            _change(t["train_cost"][0], min(t["train_cost"])),
            _change(h["pinn"]["before"]["cost_mean"], h["pinn"]["after"]["cost_mean"]),
            _change(h["true"]["before"]["cost_mean"], h["true"]["after"]["cost_mean"])]


def _detail_row(case: str, t: dict) -> list[str]:
    h = t["heldout"]
    runs = [h[m][w] for m in ("pinn", "true") for w in ("before", "after")]
    moves = "; ".join(f"{m}: {num(h[m]['before']['move_cost_mean'], 3)} -> "
                      f"{num(h[m]['after']['move_cost_mean'], 3)}" for m in ("pinn", "true"))
    return [case, str(t["best_iterate"]), str(len(t["train_cost"]) - 1),
            num(t["train_grad_norm"][-1], 2), moves,
            num(max(r["bound_violation_max"] for r in runs), 2),
            num(max(r["move_violation_max"] for r in runs), 2),
            str(sum(r["fallbacks_total"] for r in runs))]


def _gradient_rows(bench: dict) -> list[list[str]]:
    rows = []
    for case, r in bench["cases"].items():
        cg = r.get("closed_loop_gradient")
        if cg:
            rows.append([case, f"{cg['n']} x {cg['steps']}", num(cg["gradient_s"], 3),
                         num(cg["forward_s"], 3), f"{num(cg['gradient_over_forward'], 3)}x",
                         num(cg["run_batch_s"], 3), f"{num(cg['gradient_over_run_batch'], 3)}x"])
    return rows


def render() -> str:
    tunes = {c: load(_tune(c)) for c in CASES if exists(_tune(c))}
    bench = load(f"{RESULTS}/benchmark.json")
    first = next(iter(tunes.values()))
    return page(
        "Tuning by gradient",
        f"`make tune` (`python -m pinn_jax.tune`, `results/tune_<case>/`): "
        f"{len(first['train_cost']) - 1} Adam steps on the exact gradient of the mean "
        f"closed-loop cost ({first['cost']}) over {first['train']['n']} training scenarios "
        f"(seeds {first['train']['seeds'][0]}-{first['train']['seeds'][-1]}), checked on "
        f"{first['heldout']['n']} held-out scenarios (seeds {first['heldout']['seeds'][0]}-"
        f"{first['heldout']['seeds'][-1]}) of each case's schedule in the deployed batched "
        "loop, for the PINN-MPC and for the true-model MPC with the same values. The tuned "
        "values are the lowest training cost among the Adam iterates, the initial values "
        "included ([how it works](../numerics.md#tuning-by-gradient)).",
        table(["case", "tunables", "initial -> tuned", "training cost", "held-out PINN-MPC",
               "held-out true-model MPC"], [_row(c, t) for c, t in tunes.items()]),
        table(["case", "best iterate", "iterates", "last gradient norm",
               "held-out move cost sum((du / du_max)^2), before -> after",
               "largest bound violation", "largest move violation", "fallbacks"],
              [_detail_row(c, t) for c, t in tunes.items()]),
        "The training cost is piecewise smooth: active sets and start choices change between "
        "iterates, so Adam may reach its lowest cost early and then wander; the lowest iterate "
        "is the one kept. On the four-tank the ISE is set by the move-limited transients after "
        "each setpoint step, which no weight can speed up, so the shipped weights are close to "
        "optimal for this cost; lowering the filter gain makes the inputs chase less "
        "measurement noise, which shows in the move cost although the cost tuned for is the "
        "ISE alone.",
        "## The cost of one gradient\n\n`closed_loop_gradient` rows of "
        "`results/benchmark.json` ([speed](speed.md) for its machine): one gradient of the mean "
        "closed-loop cost against one forward pass of the same loop (the PINN in float64) and "
        "against `scenarios.run_batch` on the same scenarios and RK4 plant (the deployed loop, "
        "float32 PINN), seconds. The gradient's extra cost is the implicit-function step at "
        "each solution: the exact Hessian of J in the decisions and one linear solve per step "
        "and scenario.\n\n"
        + table(["case", "scenarios x steps", "one gradient", "forward pass",
                 "gradient / forward", "`run_batch`", "gradient / `run_batch`"],
                _gradient_rows(bench)),
        "\n\n".join(machine(t, f"`{_tune(c)}`") for c, t in tunes.items()),
    )
