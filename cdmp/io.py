"""Atomic file writes: a temporary file in the target's folder, fsync, then rename.

An interruption never leaves a half-written model, report or trajectory.
"""

from __future__ import annotations

import json
import os
import tempfile

__all__ = ["atomic_write_text", "atomic_write_bytes", "atomic_write_json", "jsonable"]


def jsonable(o, keep_inf: bool = False):
    """``o`` with NumPy arrays and scalars turned into plain JSON values (recursively).

    Non-finite floats become ``None`` (NaN, and inf unless ``keep_inf``) or the strings
    ``"inf"`` / ``"-inf"`` with ``keep_inf=True`` (so a reader can restore them).
    """
    import math
    import numpy as np
    if isinstance(o, dict):
        return {str(k): jsonable(v, keep_inf) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v, keep_inf) for v in o]
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist(), keep_inf)
    if isinstance(o, (bool, np.bool_)):
        return bool(o)
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, (float, np.floating)):
        o = float(o)
        if math.isfinite(o):
            return o
        if keep_inf and not math.isnan(o):
            return "inf" if o > 0 else "-inf"
        return None
    return o


def _umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=folder)
    try:
        os.fchmod(fd, 0o666 & ~_umask())      # mkstemp makes 0600; give the usual permissions
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def atomic_write_text(path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path, obj) -> None:
    """Write ``obj`` as indented JSON to ``path`` atomically (NaN/inf are rejected)."""
    atomic_write_text(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")
