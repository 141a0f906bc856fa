"""Atomic file writes: every file goes to a temporary sibling in the same directory, is flushed
to disk, then renamed into place, so an interrupted write never leaves a half-written file and
an existing file is either kept whole or replaced whole.

``write_json`` (numbers, NumPy and JAX arrays), ``write_npz`` (named arrays), ``write_text``
and ``write_bytes``; each creates the parent directory if needed.  ``replace_dir`` does the same
for a whole directory.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable
from typing import IO, Any

import jax
import numpy as np


def _atomic(path: str, mode: str, write: Callable[[IO], None], suffix: str = "") -> None:
    """Write ``path`` through ``write(fh)`` on a temporary sibling, then rename it into place."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=suffix)
    try:
        with os.fdopen(fd, mode) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def json_default(o: Any) -> Any:
    """``json.dump``'s ``default``: arrays to nested lists, NumPy scalars to Python numbers."""
    if isinstance(o, (np.ndarray, jax.Array)):
        return np.asarray(o).tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o)}")


def write_json(path: str, obj: Any) -> None:
    """Write ``obj`` as JSON (indent 1) to ``path`` atomically."""
    _atomic(path, "w", lambda fh: json.dump(obj, fh, indent=1, default=json_default), ".json")


def write_text(path: str, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    _atomic(path, "w", lambda fh: fh.write(text))


def write_bytes(path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    _atomic(path, "wb", lambda fh: fh.write(data))


def write_npz(path: str, arrays: dict[str, Any]) -> None:
    """Write named arrays to ``path`` (``np.savez``, uncompressed) atomically."""
    _atomic(path, "wb", lambda fh: np.savez(fh, **{k: np.asarray(v) for k, v in arrays.items()}),
            ".npz")


def replace_dir(path: str, fill: Callable[[str], None]) -> str:
    """Build a directory by ``fill(tmp)`` in a temporary sibling of ``path``, then rename it into
    place (replacing any previous ``path`` whole); on any error nothing is left behind and a
    previous ``path`` is kept.  Returns the absolute path."""
    path = os.path.abspath(path)
    parent = os.path.dirname(path)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(dir=parent, prefix=f".{os.path.basename(path)}.tmp-")
    os.chmod(tmp, 0o755)
    try:
        fill(tmp)
        old = None
        if os.path.exists(path):
            old = tempfile.mkdtemp(dir=parent, prefix=f".{os.path.basename(path)}.old-")
            os.rmdir(old)
            os.replace(path, old)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path
