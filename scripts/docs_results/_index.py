"""The results index page: what each page holds and which records it is generated from."""

from __future__ import annotations

from ._format import MODELS, page, table

PAGES = (("accuracy.md", "PINN accuracy", f"`{MODELS}/<case>/metrics.json`"),
         ("closed_loop.md", "Closed loops", "`results/demo/demo.json`, `results/seeds_<case>/seeds.json`"),
         ("mpc_study.md", "State limits and rti", "`results/mpc_study/study.json`"),
         ("speed.md", "Speed", "`results/benchmark.json`"),
         ("export.md", "Outside JAX", "`results/benchmark.json`"),
         ("estimation.md", "Estimation", "`results/estimation/<case>.json`, `results/benchmark.json`"),
         ("scenarios.md", "Batched closed loops and reliability",
          "`results/benchmark.json`, `results/scenarios_<case>/study.json`"),
         ("tuning.md", "Tuning by gradient", "`results/tune_<case>/tune.json`, `results/benchmark.json`"),
         ("mismatch.md", "Plant-model mismatch", "`results/mismatch/<case>/<case>.json`"),
         ("stress.md", "Error bounds and the guarded MPC", "`results/stress/stress.json`"),
         ("plant.md", "On the plant network",
          "`results/plant_demo/summary.json`, `results/opcua/load.json`"))


def render() -> str:
    return page(
        "Results",
        "Every number on these pages is read from a record committed under `results/` (or a "
        "shipped model's `metrics.json`) by `python scripts/docs_results`; `make docs` runs it "
        "before building, and `tests/test_docs.py` fails when a page is out of date with its "
        "records. Timings are those of the machine that wrote each record, named at the foot "
        "of each page where the record says so. The commands that write the records are in "
        "[getting started](../getting_started.md).",
        table(["page", "generated from"], [[f"[{t}]({p})", src] for p, t, src in PAGES]),
        "Figures that no record holds are left out: the one-off XLA profile of an rti step, "
        "the segment-wise ISE and input pairs behind the CSTR's branch effect, the replay of "
        "one closed loop through two step versions, and the rollout spread over further "
        "evaluation seeds.",
    )
