"""The controller's state (``closed_loop.LoopState``) as JSON, for the historian's row and
the restart that resumes from it."""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from pinn_jax import closed_loop


def state_json(state: closed_loop.LoopState) -> dict[str, Any]:
    """The controller state as JSON-ready lists (the estimator's state as its leaves)."""
    leaves = None if state.est_state is None else [
        np.asarray(a).tolist() for a in jax.tree_util.tree_leaves(state.est_state)]
    arr = lambda a: None if a is None else np.asarray(a, np.float64).tolist()  # noqa: E731
    return {"u_last": arr(state.u_last), "plan": arr(state.plan), "x_warm": arr(state.x_warm),
            "dist": arr(state.dist), "last_meas": arr(state.last_meas),
            "last_u": arr(state.last_u), "est": leaves, "calm": int(state.calm),
            "guarded": bool(state.guarded)}


def state_from_json(js: dict[str, Any], start: closed_loop.LoopState
                    ) -> closed_loop.LoopState:
    """The controller state of ``state_json``, the estimator's structure from ``start``."""
    arr = lambda a: None if a is None else np.asarray(  # noqa: E731
        [[np.nan if v is None else v for v in r] if isinstance(r, list) else
         (np.nan if r is None else r) for r in a], np.float64)
    est = start.est_state
    if est is not None and js["est"] is not None:
        treedef = jax.tree_util.tree_structure(est)
        est = jax.tree_util.tree_unflatten(treedef, [np.asarray(v) for v in js["est"]])
    return closed_loop.LoopState(arr(js["u_last"]), arr(js["plan"]), arr(js["x_warm"]),
                                 arr(js["dist"]), arr(js["last_meas"]), arr(js["last_u"]),
                                 est, int(js["calm"]), bool(js["guarded"]))
