"""The accuracy report: error scales per state, summary statistics, the JSON-able result and
its Markdown table."""

from __future__ import annotations

from typing import Any

import numpy as np

from pinn_jax.systems.base import System


def error_scale(system: System) -> np.ndarray:
    """Divisor of the absolute error per state (nx,): the system's ``error_scale`` (CSTR:
    |nominal|; electrode: 1, absolute errors), else its box range ``x_hi - x_lo``."""
    return np.asarray(system.accuracy_scale)


def error_units(system: System) -> str:
    """How the accuracy figures of ``system`` are scaled, in words."""
    if system.error_scale is None:
        return "relative to the box range x_hi - x_lo"
    if all(float(v) == 1.0 for v in system.error_scale):
        return "absolute (" + ", ".join(
            f"{n} {u}" for n, u in zip(system.state_names, system.state_units, strict=True)) + ")"
    return "divided by error_scale " + ", ".join(
        f"{n} {v:.4g} {u}" for n, v, u in zip(system.state_names, system.error_scale, system.state_units,
                                             strict=True))


def stats(err: np.ndarray, names: tuple[str, ...]) -> dict[str, dict[str, float]]:
    """Median, p95, max and mean of each column of ``err`` (n, len(names)), by name."""
    return {n: {"median": float(np.median(err[:, i])), "p95": float(np.percentile(err[:, i], 95)),
                "max": float(np.max(err[:, i])), "mean": float(np.mean(err[:, i]))}
            for i, n in enumerate(names)}


def public(result: dict[str, Any]) -> dict[str, Any]:
    """The result without its raw arrays (for JSON)."""
    return {k: v for k, v in result.items() if not k.startswith("_")}


def format_table(res: dict[str, Any], system: System) -> str:
    """Markdown table of the accuracy figures."""
    lines = ["| set | state | median | p95 | max |", "|---|---|---|---|---|"]
    for s in ("box", "near", "rollout"):
        for n in system.state_names:
            r = res[s][n]
            lines.append(f"| {s} | {n} | {r['median']:.3g} | {r['p95']:.3g} | {r['max']:.3g} |")
    ex = res["extrapolation"]
    for part in ("inside", "outside"):
        if ex[part]:
            for n in system.state_names:
                r = ex[part][n]
                lines.append(f"| extrapolation ({part}) | {n} | {r['median']:.3g} | {r['p95']:.3g}"
                             f" | {r['max']:.3g} |")
    return "\n".join(lines)


def format_bound_table(bound: dict[str, Any], system: System) -> str:
    """Markdown table of the error bounds' coverage and tightness (``evaluate``'s
    ``"bound"``), raw and calibrated."""
    lines = [f"error bound: {bound['method']}, {bound['points']} points, factor "
             f"{bound['factor']:.4g}" + ("" if bound["calibrated"] else " (uncalibrated)"), "",
             "| set | state | coverage raw | coverage calibrated | tightness median "
             "(calibrated) | tightness p95 |", "|---|---|---|---|---|---|"]
    for s in ("box", "near", "rollout"):
        for n in system.state_names:
            r, c = bound[s]["raw"][n], bound[s]["calibrated"][n]
            lines.append(f"| {s} | {n} | {r['coverage']:.4f} | {c['coverage']:.4f} | "
                         f"{c['tightness_median']:.3g} | {c['tightness_p95']:.3g} |")
    return "\n".join(lines)
