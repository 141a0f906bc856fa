"""The plant-model mismatch page, from ``results/mismatch/<case>/<case>.json``."""

from __future__ import annotations

from ._format import RESULTS, exists, load, machine, num, page, table

CASES = ("cstr", "fourtank")
MODES = ("offset_free_off", "offset_free_on")


def _rel(case: str) -> str:
    return f"{RESULTS}/mismatch/{case}/{case}.json"


def _estimates(r: dict) -> str:
    rows = []
    for name, cal in r["estimates"].items():
        for k, truth in r["truth"].items():
            est, se = cal["params"][k], cal["std_errors"][k]
            joint = cal.get("params_joint", cal["params"])[k]
            rows.append([f"{k} ({name})", num(r["nominal_params"][k], 4), num(truth, 4),
                         f"{num(joint, 5)} ({100 * (joint / truth - 1):+.2f} %)",
                         num(est, 5), num(se, 2), f"{100 * (est / truth - 1):+.2f}",
                         f"{abs(est - truth) / se:.2f}"])
    return table(["parameter (model)", "nominal", "truth", "joint estimate (error)",
                  "refined estimate", "std error", "error %", "abs(error) / se"], rows)


def _accuracy(r: dict) -> str:
    rows = []
    for name, acc in r["accuracy"].items():
        cells = [f"{num(acc[s][k]['mean_pct'], 3)} / {num(acc[s][k]['p95_pct'], 3)}"
                 for s in ("inside", "outside") for k in ("one_step", "rollout")]
        t = r["train_time_s"].get(name)
        rows.append([name, *cells, "-" if t is None else num(t, 3)])
    return table(["model", "one-step inside", "90-step rollout inside", "one-step outside",
                  "90-step rollout outside", "training s"], rows)


def _loops(r: dict) -> str:
    rows = []
    for name, cl in r["closed_loop"].items():
        rows.append([name, *(f"{num(cl[m]['ise'], 4)} ({cl[m]['ise_vs_true_plant']:.3f})"
                             for m in MODES),
                     str(sum(cl[m]["fallbacks"] for m in MODES))])
    return table(["MPC on", "ISE offset-free off (/ true plant)",
                  "ISE offset-free on (/ true plant)", "fallbacks"], rows)


def _outside(r: dict) -> str:
    """The hybrid's mean outside rollout error against the stronger data-driven network's and
    the true-equations PINN's."""
    acc = {n: a["outside"]["rollout"]["mean_pct"] for n, a in r["accuracy"].items()}
    best = min((n for n in acc if n.startswith("data_driven")), key=acc.get)
    return (f"Outside the data's region (90-step rollouts, mean): hybrid {num(acc['hybrid'], 3)} "
            f"%, {acc[best] / acc['hybrid']:.1f}x lower than the stronger data-driven network "
            f"(`{best}`, {num(acc[best], 3)} %) and {acc['hybrid'] / acc['true_eq']:.2f}x the "
            f"true-equations PINN's ({num(acc['true_eq'], 3)} %).")


def _seeds(case: str) -> list[str]:
    """The seed study's table (``<case>/seeds.json``), when it exists."""
    rel = f"{RESULTS}/mismatch/{case}/seeds.json"
    if not exists(rel):
        return []
    r = load(rel)
    rows = []
    for row in r["seeds"]:
        h, t = row["hybrid"]["accuracy"], row["true_eq"]["accuracy"]
        est = ", ".join(f"{k} {100 * (row['hybrid']['params'][k] / v - 1):+.3f} %"
                        for k, v in r["truth"].items())
        rows.append([str(row["seed"]), est,
                     *(f"{num(h[w]['rollout']['mean_pct'], 3)} / "
                       f"{num(t[w]['rollout']['mean_pct'], 3)} "
                       f"({row['rollout_ratio'][w]:.2f}x)" for w in ("inside", "outside")),
                     f"{row['hybrid']['ise_vs_true_plant']:.4f} / "
                     f"{row['true_eq']['ise_vs_true_plant']:.4f}",
                     f"{row['hybrid_over_true_eq_time']:.2f}x"])
    return [f"Training seeds ({case}, `make mismatch-seeds`, the same data): mean 90-step "
            "rollout error in % (hybrid / true_eq, their ratio), closed-loop ISE with "
            "offset-free off over that of MPC on the true mismatched model, training time "
            "ratio.",
            table(["seed", "estimate error", "rollout inside", "rollout outside",
                   "ISE / true plant (hybrid / true_eq)", "time"], rows),
            machine(r, f"`{rel}`")]


def _case(r: dict) -> list[str]:
    mis = ", ".join(f"{k} {100 * (r['truth'][k] / r['nominal_params'][k] - 1):+.0f} %"
                    for k in r["truth"])
    return [f"## {r['case']}: {mis}",
            f"Data: `{RESULTS}/mismatch/{r['data']}`.",
            _estimates(r),
            "Errors: |error| / range of the worst state, in %, mean / 95th percentile, on the "
            "mismatched plant.",
            _accuracy(r),
            _outside(r),
            f"Training with data over physics-only training of the same recipe (hybrid / "
            f"true_eq, one after the other in one process): "
            f"{r['hybrid_over_true_eq_time']:.2f}x.",
            _loops(r),
            machine(r, f"`{_rel(r['case'])}`"),
            *_seeds(r["case"])]


def render() -> str:
    recs = [load(_rel(c)) for c in CASES if exists(_rel(c))]
    blocks = [b for r in recs for b in _case(r)] or ["No record yet: run `make mismatch`."]
    return page(
        "Plant-model mismatch: plant data and learned parameters",
        "`make mismatch` (`scripts/mismatch_study.py`): the plant's parameters are off, and "
        "200 noisy samples of the shipped MPC with the nominal PINN on that plant are the "
        "data. Models: `nominal` (the shipped PINN), `data_driven` (the same network as the "
        "others, on the data alone, Levenberg-Marquardt stopped at the best error on a "
        "held-out fifth of the windows), `data_driven_adamw` (the same, regularised: "
        "full-batch AdamW with weight decay, stopped the same way), `hybrid` (physics + "
        "data, the mismatched parameters learned, a random start: the joint Adam stage, then "
        "the recipe on the calibrated equations), `adapted` (the shipped "
        "model fine-tuned on the same data and parameters with a short recipe), `true_eq` "
        "(physics only, the mismatched plant's "
        "true equations: the reference). Inside: windows of a held-out closed loop (noise "
        "seed 1, 300 steps); outside: rollouts from the nominal point under the case's "
        "evaluation inputs (other levels). Closed loops: noise seed 1, the case's schedule; "
        "`calibrated` is the physics with the hybrid's estimates (in the error table: on the "
        "reference integrator, the floor of any model with those estimates; in the closed "
        "loops: MPC on it), `true_plant` MPC on the true mismatched model.",
        *blocks)
