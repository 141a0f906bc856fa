"""Sparse Jacobians of a plant's right-hand side: the pattern, a colouring of its columns and
the Jacobian from one forward-mode tangent per colour.

A process unit couples each state to a few neighbours (a column stage to the stages above and
below), so its Jacobian df/dx (n, n) has a few nonzeros per row.  Columns that share no row
(structurally orthogonal) are pushed through one tangent together (Curtis, Powell & Reid
1974): the 82-state column needs 5 tangents for its Jacobian instead of 82.  Its nonzeros
lie on 5 diagonals, so the Jacobian is kept by diagonals (``band_values``) and a product with
it is 5 elementwise products of shifted vectors (``band_matvec``) instead of n^2 operations.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax._types import Array

PATTERN_POINTS, PATTERN_SEED = 8, 0
"""Random points of the box (besides the nominal one) whose Jacobians give the pattern."""


def pattern_of(jac: Callable[[np.ndarray, np.ndarray], np.ndarray], x_lo: np.ndarray,
               x_hi: np.ndarray, u_lo: np.ndarray, u_hi: np.ndarray, x_nominal: np.ndarray,
               u_nominal: np.ndarray) -> np.ndarray:
    """(n, n) bool: the entries of ``jac(x, u)`` (n, n) nonzero at the nominal point or at any
    of ``PATTERN_POINTS`` points drawn uniform in the box (seed ``PATTERN_SEED``), and the
    diagonal."""
    rng = np.random.default_rng(PATTERN_SEED)
    xs = [x_nominal, *rng.uniform(x_lo, x_hi, (PATTERN_POINTS, len(x_lo)))]
    us = [u_nominal, *rng.uniform(u_lo, u_hi, (PATTERN_POINTS, len(u_lo)))]
    pattern = np.zeros((len(x_lo), len(x_lo)), bool)
    for x, u in zip(xs, us, strict=True):
        j = np.asarray(jac(x, u))
        pattern |= (j != 0) | ~np.isfinite(j)
    return pattern | np.eye(len(x_lo), dtype=bool)


def column_colors(pattern: np.ndarray) -> np.ndarray:
    """(n,) int: a colour per column such that no row has nonzeros in two columns of one
    colour (greedy, in column order)."""
    n = pattern.shape[1]
    colors = np.full(n, -1, int)
    used: list[np.ndarray] = []  # rows covered by each colour
    for j in range(n):
        rows = pattern[:, j]
        for c, cover in enumerate(used):
            if not np.any(cover & rows):
                colors[j] = c
                used[c] = cover | rows
                break
        else:
            colors[j] = len(used)
            used.append(rows.copy())
    return colors


def _compressed(fn: Callable[[Array], Array], z: Array, colors: np.ndarray) -> Array:
    """(colours, n): df/dz at z times the sum of the unit vectors of each colour's columns."""
    seeds = jnp.asarray(np.eye(int(colors.max()) + 1)[colors].T, z.dtype)
    return jax.vmap(lambda v: jax.jvp(fn, (z,), (v,))[1])(seeds)


def sparse_jacobian(fn: Callable[[Array], Array], z: Array, pattern: np.ndarray) -> Array:
    """df/dz (n, n) at z (n,) of ``fn`` whose nonzeros lie in ``pattern``, from one forward
    tangent per colour of ``column_colors`` (equal to ``jax.jacfwd`` when the pattern holds
    every nonzero)."""
    colors = column_colors(pattern)
    return _compressed(fn, z, colors).T[:, colors] * jnp.asarray(pattern, z.dtype)


def offsets_of(pattern: np.ndarray) -> tuple[int, ...]:
    """The diagonals j - i holding the nonzeros of ``pattern``, ascending."""
    rows, cols = np.nonzero(pattern)
    return tuple(int(d) for d in np.unique(cols - rows))


def _band_index(pattern: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(diagonals, n) column index j = i + d (clipped) and whether (i, j) is in the pattern."""
    n = pattern.shape[0]
    i = np.arange(n)
    j = i[None, :] + np.asarray(offsets_of(pattern))[:, None]
    jc = np.clip(j, 0, n - 1)
    return jc, (j >= 0) & (j < n) & pattern[i[None, :], jc]


def band_values(fn: Callable[[Array], Array], z: Array, pattern: np.ndarray) -> Array:
    """df/dz at z (n,) by diagonals (``offsets_of(pattern)``), (diagonals, n):
    D[k, i] = J[i, i + d_k], zero off the pattern; one forward tangent per colour."""
    colors = column_colors(pattern)
    jc, valid = _band_index(pattern)
    comp = _compressed(fn, z, colors)
    rows = np.broadcast_to(np.arange(pattern.shape[0]), jc.shape)
    return comp[colors[jc], rows] * jnp.asarray(valid, z.dtype)


def band_matvec(band: Array, offsets: tuple[int, ...], v: Array) -> Array:
    """A v (n,) for A by diagonals ``band`` (diagonals, n) at ``offsets``: the sum of the
    elementwise products with the shifted copies of v (one static gather)."""
    n = v.shape[0]
    lo, hi = max(0, -min(offsets)), max(0, max(offsets))
    idx = lo + np.asarray(offsets)[:, None] + np.arange(n)[None, :]  # (diagonals, n), static
    return jnp.sum(band * jnp.pad(v, (lo, hi))[idx], axis=0)


def band_dense(band: Array, pattern: np.ndarray) -> Array:
    """The (n, n) matrix of the diagonals ``band`` of ``band_values``."""
    jc, valid = _band_index(pattern)
    rows = np.broadcast_to(np.arange(pattern.shape[0]), jc.shape)
    return jnp.zeros(pattern.shape, band.dtype).at[rows[valid], jc[valid]].set(band[valid])


__all__ = ["PATTERN_POINTS", "PATTERN_SEED", "band_dense", "band_matvec", "band_values",
           "column_colors", "offsets_of", "pattern_of", "sparse_jacobian"]
