"""Figures like the paper's: PINN predictions (Figs. 3, 5, 6), closed loops (Figs. 4, 7) and
time per MPC step (Fig. 8), plus training histories.  Every function writes PNG files and
returns their paths."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg")
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pinn_jax import reference  # noqa: E402


def _label(system, i: int, kind: str = "state") -> str:
    if kind == "state":
        return f"{system.state_names[i]} [{system.state_units[i]}]"
    return f"{system.input_names[i]} [{system.input_units[i]}]"


def _save(fig, path: str) -> str:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def training_history(history: Mapping[str, Any], system, path: str) -> str:
    """Loss terms and NTK weights against the Adam step."""
    adam, w = history["adam"], history["ntk_weights"]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].semilogy(adam["step"], adam["loss"], "k", label="total (weighted)")
    for k in w:
        if k != "step":
            ax[0].semilogy(adam["step"], adam[k], label=k)
            ax[1].plot(w["step"], w[k], ".-", label=k)
    ax[0].set_xlabel("Adam step")
    ax[0].set_ylabel("mean squared scaled residual")
    ax[0].legend()
    ax[1].set_xlabel("Adam step")
    ax[1].set_ylabel("NTK weight")
    ax[1].legend()
    fig.suptitle(f"{system.name}: training")
    return _save(fig, path)


def _prediction_axes(system, true: np.ndarray, pinn: np.ndarray, us: np.ndarray):
    """States (reference vs PINN self-loop) over the steps, then every input with its trained
    bounds; returns (fig, axes)."""
    k = np.arange(1, us.shape[0] + 1)
    n = system.nx + system.nu
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.1 * n), sharex=True)
    for i in range(system.nx):
        axes[i].plot(k, true[:, i], color="tab:purple", label="reference (diffrax)")
        axes[i].plot(k, pinn[:, i], "r--", label="PINN (self-loop)")
        axes[i].set_ylabel(_label(system, i))
    for j in range(system.nu):
        ax = axes[system.nx + j]
        ax.step(np.arange(us.shape[0]), us[:, j], where="post", color="k")
        ax.axhline(system.u_lo[j], color="g", ls="--", lw=1)
        ax.axhline(system.u_hi[j], color="g", ls="--", lw=1, label="trained bounds")
        ax.set_ylabel(_label(system, j, "input"))
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel(f"step (dt = {system.dt} {system.time_unit})")
    return fig, axes


def extrapolation_figure(model, res: Mapping[str, Any], path: str) -> str:
    """Fig. 3: recursive PINN vs reference under MV changes, trained bounds dashed green, steps
    with inputs beyond them shaded orange."""
    system = model.system
    arr = res["_arrays"]
    fig, axes = _prediction_axes(system, arr["extrap_true"], arr["extrap_pinn"], arr["extrap_us"])
    for ax in axes:
        for s in np.flatnonzero(arr["extrap_outside"]):
            ax.axvspan(s, s + 1, color="orange", alpha=0.15, lw=0)
    axes[system.nx].legend(loc="best", fontsize=8)
    fig.suptitle(f"{system.name}: recursive PINN prediction; orange = inputs beyond trained bounds")
    return _save(fig, path)


def rollout_figure(model, res: Mapping[str, Any], path: str, which: int = 0) -> str:
    """One 90-step random-input rollout: PINN self-loop vs reference."""
    arr = res["_arrays"]
    fig, _ = _prediction_axes(model.system, arr["rollout_true"][which],
                              arr["rollout_pinn"][which], arr["rollout_us"][which])
    return _save(fig, path)


def _dae_hints(system) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """(differential-state starts, inputs, input step) for the DAE figures: the system's
    ``plot_hints`` or, where it gives none, points spread over its box and twice its max move."""
    h = system.plot_hints
    fr = (0.05, 0.3, 0.6, 0.85)
    lo_x, hi_x = system.x_lo[: system.n_diff], system.x_hi[: system.n_diff]
    starts = h.get("dae_starts") or [lo_x + f * (hi_x - lo_x) for f in fr]
    inputs = h.get("dae_inputs") or [system.u_lo + f * (system.u_hi - system.u_lo) for f in fr]
    step = h.get("dae_step") or 2.0 * system.du_max
    return ([np.asarray(v, float) for v in starts], [np.asarray(v, float) for v in inputs],
            np.asarray(step, float))


def _fmt(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:.4g}" for x in np.atleast_1d(v)) + ")"


def dae_initial_conditions_figure(model, path: str) -> str:
    """Fig. 5: PINN vs reference within one step, for several initial differential states and
    inputs (``_dae_hints``)."""
    system = model.system
    starts, inputs, _ = _dae_hints(system)
    ts = np.linspace(0.0, system.t_max, 26)
    fig, axes = plt.subplots(1, system.nx, figsize=(5 * system.nx, 3.8), squeeze=False)
    axes = axes[0]
    colors = plt.cm.viridis(np.linspace(0, 1, len(starts) * len(inputs)))
    z_mid = 0.5 * (system.x_lo[system.n_diff:] + system.x_hi[system.n_diff:])
    c = 0
    for xd in starts:
        for uv in inputs:
            u = jnp.asarray(uv)
            x0 = reference.consistent(system, jnp.concatenate([jnp.asarray(xd), jnp.asarray(z_mid)]), u)
            ref = np.asarray(jax.vmap(lambda t, x0=x0, u=u: reference.simulate(system, x0, u, t))(ts))
            pin = np.asarray(model.predict(x0, u, ts))
            for i in range(system.nx):
                axes[i].plot(ts, ref[:, i], color=colors[c], lw=1.5)
                axes[i].plot(ts, pin[:, i], "--", color="r", lw=0.8)
            c += 1
    for i in range(system.nx):
        axes[i].set_xlabel(f"t [{system.time_unit}]")
        axes[i].set_ylabel(_label(system, i))
    axes[0].plot([], [], color="k", label="reference (coloured by start and input)")
    axes[0].plot([], [], "r--", label="PINN")
    axes[0].legend(fontsize=8)
    names = ", ".join(system.state_names[: system.n_diff])
    fig.suptitle(f"{system.name}: ({names})(0) in {', '.join(_fmt(v) for v in starts)}; "
                 f"{', '.join(system.input_names)} in {', '.join(_fmt(v) for v in inputs)}",
                 fontsize=9)
    return _save(fig, path)


def dae_step_figure(model, path: str, steps: int = 40) -> str:
    """Fig. 6: input steps of +-``dae_step`` around the nominal input; PINN fed with plant
    states, PINN in self-loop, reference."""
    system = model.system
    nom = np.asarray(system.u_nominal, float)
    _, _, du = _dae_hints(system)
    seq = [nom] * 5 + [nom + du] * 10 + [nom - du] * 10 + [nom + du] * 10 + [nom] * steps
    us = np.clip(np.asarray(seq[:steps], float), system.u_lo, system.u_hi)
    x0 = reference.consistent(system, system.x_nominal, system.u_nominal)
    true = np.asarray(reference.rollout(system, x0, us))
    starts = np.concatenate([np.asarray(x0)[None], true[:-1]])
    fed = np.asarray(model.step(starts, us))
    loop = np.asarray(model.rollout(x0, us))
    k = np.arange(1, steps + 1)
    fig, axes = plt.subplots(system.nx + system.nu, 1, figsize=(8, 2.2 * (system.nx + system.nu)),
                             sharex=True)
    for i in range(system.nx):
        axes[i].plot(k, true[:, i], color="tab:purple", label="DAE model (reference)")
        axes[i].plot(k, fed[:, i], "bo", ms=3, label="PINN (plant state at k)")
        axes[i].plot(k, loop[:, i], "r--", label="PINN (self-loop)")
        axes[i].set_ylabel(_label(system, i))
    for j in range(system.nu):
        axes[system.nx + j].step(np.arange(steps), us[:, j], where="post", color="k")
        axes[system.nx + j].set_ylabel(_label(system, j, "input"))
    axes[-1].set_xlabel(f"step (dt = {system.dt:g} {system.time_unit})")
    axes[0].legend(fontsize=8)
    return _save(fig, path)


def model_figures(model, res: Mapping[str, Any], out_dir: str,
                  history: Mapping[str, Any] | None = None) -> list[str]:
    """All prediction figures for a model into ``out_dir``."""
    system = model.system
    paths = [extrapolation_figure(model, res, os.path.join(out_dir, "fig_extrapolation.png")),
             rollout_figure(model, res, os.path.join(out_dir, "fig_rollout.png"))]
    if system.is_dae:
        paths.append(dae_initial_conditions_figure(model, os.path.join(out_dir, "fig_dae_ics.png")))
        paths.append(dae_step_figure(model, os.path.join(out_dir, "fig_dae_steps.png")))
    if history is not None:
        paths.append(training_history(history, system, os.path.join(out_dir, "fig_training.png")))
    return paths


_STYLES = [("r", "--"), ("tab:purple", "-"), ("tab:blue", ":"), ("tab:green", "-.")]


def closed_loop_figure(system, results: Sequence[Mapping[str, Any]], path: str,
                       labels: Sequence[str] | None = None) -> str:
    """Figs. 4 / 7: closed loops of ``system`` overlaid: every state (the tracked ones with their
    setpoints, state limits when the runs have them), every MV with its bounds."""
    labels = labels or [r["summary"]["predictor"] for r in results]
    n = system.nx + system.nu
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.0 * n), sharex=True)
    for r, lab, (c, ls) in zip(results, labels, _STYLES, strict=False):
        rec = r["records"]
        k = np.arange(rec["x_plant"].shape[0])
        for i in range(system.nx):
            axes[i].plot(k, rec["x_plant"][:, i], color=c, ls=ls, label=f"MPC on {lab}")
        for j in range(system.nu):
            axes[system.nx + j].step(np.arange(rec["u"].shape[0]), rec["u"][:, j], where="post",
                                  color=c, ls=ls)
    rec = results[0]["records"]
    sp = np.asarray(rec["setpoint"]).reshape(rec["setpoint"].shape[0], -1)
    for j, i in enumerate(results[0]["summary"]["tracked"]):
        axes[i].step(np.arange(1, sp.shape[0] + 1), sp[:, j], where="pre", color="grey",
                     ls="--", label="setpoint")
    limits = next((r["summary"].get("state_limits") for r in results
                   if r["summary"].get("state_limits")), None)
    if limits:
        for key in ("x_min", "x_max"):
            for i, v in enumerate(limits[key]):
                if v is not None:
                    axes[i].axhline(v, color="r", ls=":", lw=1.0, label="state limit")
    for i in range(system.nx):
        axes[i].set_ylabel(_label(system, i))
    for j in range(system.nu):
        ax = axes[system.nx + j]
        ax.axhline(system.u_lo[j], color="g", ls="--", lw=0.8)
        ax.axhline(system.u_hi[j], color="g", ls="--", lw=0.8)
        ax.set_ylabel(_label(system, j, "input"))
    axes[results[0]["summary"]["tracked"][0]].legend(fontsize=8)
    axes[-1].set_xlabel(f"step (dt = {system.dt:g} {system.time_unit})")
    fig.suptitle(f"{system.name}: closed-loop setpoint tracking")
    return _save(fig, path)


def estimation_figure(system, results: Sequence[Mapping[str, Any]], path: str,
                      labels: Sequence[str] | None = None) -> str:
    """The estimated state against the plant's true state, one panel per state, for each run
    (estimate dashed, with a band of two EKF std where the run has an estimator), and the
    measurements where they exist (dots)."""
    labels = labels or [r["summary"]["predictor"] for r in results]
    fig, axes = plt.subplots(system.nx, 1, figsize=(8, 2.2 * system.nx), sharex=True, squeeze=False)
    axes = axes[:, 0]
    rec0 = results[0]["records"]
    k = np.arange(rec0["x_estimate"].shape[0])
    for i in range(system.nx):
        ax = axes[i]
        meas = rec0["x_measured"][:, i]
        if np.any(np.isfinite(meas)):
            ax.plot(k, meas, ".", color="0.6", ms=3, label="measured")
        ax.plot(k, rec0["x_plant"][:-1, i], color="k", lw=1.2, label="plant (true)")
        for r, lab, (c, _) in zip(results, labels, _STYLES, strict=False):
            rec = r["records"]
            est = rec["x_estimate"][:, i]
            kind = r["summary"].get("estimator", {}).get("kind", "none")
            ax.plot(k, est, color=c, ls="--", lw=1.0, label=f"estimate ({lab}, {kind})")
            sd = rec.get("estimate_std")
            if sd is not None and np.any(sd[:, i] > 0):
                ax.fill_between(k, est - 2 * sd[:, i], est + 2 * sd[:, i], color=c, alpha=0.15,
                                lw=0)
        ax.set_ylabel(_label(system, i))
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel(f"step (dt = {system.dt:g} {system.time_unit})")
    names = results[0]["summary"].get("estimator", {}).get("measured_names", [])
    fig.suptitle(f"{system.name}: state estimation (measured: {', '.join(names)})")
    return _save(fig, path)


def _setpoint_axis(ax, system, i: int, k: np.ndarray, sp: np.ndarray, same: bool) -> None:
    """Label the axis of tracked state ``i`` over steps ``k`` and draw its setpoint ``sp``
    (steps,) when the scenarios share it (``same``), else the zero line of the tracking
    error."""
    if same:
        ax.step(k, sp, where="pre", color="grey", ls="--", label="setpoint")
        ax.set_ylabel(_label(system, i))
    else:
        ax.axhline(0.0, color="grey", ls="--", lw=0.8, label="setpoint")
        ax.set_ylabel(f"{system.state_names[i]} - setpoint")
    ax.set_xlabel(f"step (dt = {system.dt:g} {system.time_unit})")


def scenarios_figure(system, result: Mapping[str, Any], path: str) -> str:
    """Batched closed loops: per tracked state the envelope over scenarios (min-max and
    5-95 %, median line) of the output with the setpoint, or of the tracking error when the
    setpoints differ between scenarios; and the histogram of the scenarios' ISE."""
    rec, summ = result["records"], result["summary"]
    tr = summ["tracked"]
    sp = np.asarray(rec["setpoint"])  # (N, steps, n_tr)
    same = bool(np.allclose(sp, sp[:1]))
    fig, axes = plt.subplots(len(tr) + 1, 1, figsize=(8, 2.4 * (len(tr) + 1)), squeeze=False)
    axes = axes[:, 0]
    k = np.arange(1, sp.shape[1] + 1)
    for j, i in enumerate(tr):
        y = rec["x_plant"][:, 1:, i] - (0.0 if same else sp[:, :, j])
        ax = axes[j]
        ax.fill_between(k, y.min(0), y.max(0), color="C0", alpha=0.15, lw=0, label="min-max")
        lo, hi = np.percentile(y, [5, 95], axis=0)
        ax.fill_between(k, lo, hi, color="C0", alpha=0.35, lw=0, label="5-95 %")
        ax.plot(k, np.median(y, 0), color="C0", lw=1.0, label="median")
        _setpoint_axis(ax, system, i, k, sp[0, :, j], same)
    axes[0].legend(fontsize=7)
    ise = np.asarray(summ["ise"])
    ax = axes[-1]
    pos = ise[ise > 0]
    bins = np.logspace(np.log10(pos.min()), np.log10(pos.max()) + 1e-9, 30) if pos.size else 30
    ax.hist(ise, bins=bins, color="C1")
    if pos.size:
        ax.set_xscale("log")
    ax.set_xlabel("ISE per scenario")
    ax.set_ylabel("scenarios")
    fig.suptitle(f"{system.name}: {summ['n']} closed loops [{summ['predictor']}]")
    return _save(fig, path)


def solve_time_figure(system, results: Sequence[Mapping[str, Any]], path: str,
                      labels: Sequence[str] | None = None) -> str:
    """Fig. 8: time per MPC step for several configurations (log scale), with the sampling
    time for reference."""
    labels = labels or [r["summary"]["predictor"] for r in results]
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for r, lab, (c, ls) in zip(results, labels, _STYLES, strict=False):
        t = 1e3 * np.asarray(r["records"]["solve_time_s"])
        med = np.median(t)
        ax.semilogy(np.arange(t.size), t, color=c, ls=ls, marker=".", ms=3,
                    label=f"{lab} (median {med:.3g} ms)")
    dt_ms = system.dt * system.seconds_per_time_unit * 1e3
    ax.axhline(dt_ms, color="k", lw=0.8, ls="--", label=f"sampling time {system.dt:g} {system.time_unit}")
    ax.set_xlabel("closed-loop step")
    ax.set_ylabel("time per MPC step [ms]")
    ax.legend(fontsize=8)
    fig.suptitle(f"{system.name}: computational time per MPC step")
    return _save(fig, path)


def tune_figure(system, summary: Mapping[str, Any], records: Mapping[str, np.ndarray],
                setpoint: np.ndarray, tracked: Sequence[int], path: str) -> str:
    """Gradient-based tuning: the training cost per Adam iterate (the held-out costs before
    and after as markers), and per tracked state the held-out closed loops before and after
    tuning (median and 5-95 % band over scenarios; the tracking error when the setpoints
    differ between scenarios)."""
    tr = list(tracked)
    models = [m for m in ("pinn", "true") if f"{m}_before_x_plant" in records]
    fig, axes = plt.subplots(len(tr) + 1, 1, figsize=(8, 2.6 * (len(tr) + 1)), squeeze=False)
    axes = axes[:, 0]
    ax = axes[0]
    cost = np.asarray(summary["train_cost"])
    ax.plot(np.arange(cost.size), cost, "o-", ms=3, color="C0", label="training cost")
    ax.plot([summary["best_iterate"]], [cost[summary["best_iterate"]]], "*", ms=10, color="C3",
            label="tuned (lowest)")
    for j, m in enumerate(models):
        h = summary["heldout"][m]
        ax.plot([0, summary["best_iterate"]], [h["before"]["cost_mean"], h["after"]["cost_mean"]],
                "s--", color=f"C{j + 1}", ms=5, label=f"held-out {m}: before -> tuned")
    ax.set_yscale("log")
    ax.set_xlabel("Adam iterate")
    ax.set_ylabel("mean closed-loop cost")
    ax.legend(fontsize=7)
    sp = np.asarray(setpoint)  # (N, steps, n_tr)
    same = bool(np.allclose(sp, sp[:1]))
    k = np.arange(1, sp.shape[1] + 1)
    styles = {"before": ("C1", "before"), "after": ("C0", "after")}
    m0 = models[0]
    for j, i in enumerate(tr):
        ax = axes[j + 1]
        for when, (c, lab) in styles.items():
            y = records[f"{m0}_{when}_x_plant"][:, 1:, i] - (0.0 if same else sp[:, :, j])
            lo, hi = np.percentile(y, [5, 95], axis=0)
            ax.fill_between(k, lo, hi, color=c, alpha=0.25, lw=0)
            ax.plot(k, np.median(y, 0), color=c, lw=1.0, label=f"{m0} {lab} (median, 5-95 %)")
        _setpoint_axis(ax, system, i, k, sp[0, :, j], same)
    axes[1].legend(fontsize=7)
    fig.suptitle(f"{system.name}: tuning {', '.join(summary['params'])} "
                 f"({summary['heldout']['n']} held-out closed loops)")
    return _save(fig, path)
