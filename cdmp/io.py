"""Files: the one capped reader, atomic writes, JSON values, and where the shared data lives.

Reading: :func:`read_text` reads at most a stated number of bytes (so a huge or endless
file cannot exhaust memory), decodes UTF-8 (a byte-order mark is dropped) and raises the
caller's :class:`~cdmp.CdmpError` subclass naming the file. Writing: a temporary file in the
target's folder, fsync, then rename, so an interruption never leaves a half-written model,
report or trajectory.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from .errors import CdmpError, OutputError

__all__ = ["read_bytes", "read_text", "check_output_file", "check_output_dir", "staged_dir",
           "atomic_write_text", "atomic_write_bytes", "atomic_write_json", "jsonable", "data_dir",
           "DATA_VARIABLE", "MiB", "PathLike"]

#: What cdmp accepts as a file name: a ``str`` or an ``os.PathLike`` (e.g. ``pathlib.Path``).
PathLike = str | os.PathLike[str]

MiB = 1024 * 1024
#: The environment variable that names the folder of the shared demonstration data.
DATA_VARIABLE = "CDMP_DATA"


def read_bytes(path: PathLike, limit: int, what: str = "file", error: type[Exception] = CdmpError,
               head: bool = False) -> bytes:
    """The content of ``path``, at most ``limit`` bytes, or ``error`` naming the file; with
    ``head=True`` its first ``limit`` bytes, whatever its size (to tell a file's kind)."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(limit if head else limit + 1)
    except FileNotFoundError:
        raise error(f"{path}: no such file (expected a {what})") from None
    except IsADirectoryError:
        raise error(f"{path}: is a folder, expected a {what}") from None
    except OSError as e:
        raise error(f"{path}: cannot read: {e.strerror or e}") from None
    if len(raw) > limit:
        raise error(f"{path}: larger than {limit / MiB:g} MiB; not a {what} cdmp reads") from None
    return raw


def read_text(path: PathLike, limit: int, what: str = "file", error: type[Exception] = CdmpError) -> str:
    """:func:`read_bytes` decoded as UTF-8 (a leading byte-order mark is dropped)."""
    raw = read_bytes(path, limit, what, error)
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise error(f"{os.fspath(path)}: not UTF-8 text ({e.reason} at byte {e.start})") from None


def data_dir(required: bool = True) -> Path | None:
    """The folder of the shared demonstration data: ``$CDMP_DATA``.

    Problem files refer to it as ``${CDMP_DATA}/...``; tests, benchmarks and examples read it
    through this function. Unset, it falls back to ``shared/data`` beside the repository
    checkout (the development layout) when that folder exists.
    """
    env = os.environ.get(DATA_VARIABLE)
    if env:
        return Path(env)
    guess = Path(__file__).resolve().parents[2] / "shared" / "data"
    if guess.is_dir():
        return guess
    if required:
        raise CdmpError(f"the demonstration data folder is unknown: set {DATA_VARIABLE} to it "
                        f"(e.g. export {DATA_VARIABLE}=/path/to/shared/data)")
    return None


def jsonable(o: Any, keep_inf: bool = False) -> Any:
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


def atomic_write_bytes(path: PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise OutputError(f"{path}: is a folder; give a file name to write to")
    try:
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=folder)
    except OSError as e:
        raise OutputError(f"{path}: cannot write there: {e.strerror or e}") from e
    try:
        os.fchmod(fd, 0o666 & ~_umask())      # mkstemp makes 0600; give the usual permissions
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(e, OSError):         # name the target, not the temporary file
            raise OutputError(f"{path}: cannot write: {e.strerror or e}") from e
        raise


def atomic_write_text(path: PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: PathLike, obj: Any) -> None:
    """Write ``obj`` as indented JSON to ``path`` atomically (NaN/inf are rejected: pass it
    through :func:`jsonable` first); nothing is written when it cannot be encoded."""
    try:
        text = json.dumps(obj, indent=2, allow_nan=False) + "\n"
    except (TypeError, ValueError) as e:
        raise CdmpError(f"{os.fspath(path)}: cannot be written as JSON ({e}); "
                        "convert the values with cdmp.io.jsonable") from e
    atomic_write_text(path, text)


def check_output_file(path: PathLike, marker: bytes, what: str) -> None:
    """Refuse, before any work, to write ``path`` when it is a folder or an existing file that is
    not a ``what`` (one whose first 4 KiB do not contain ``marker``): nothing else is overwritten."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise OutputError(f"{path}: is a folder; give a file name for the {what}")
    if os.path.lexists(path):
        if marker not in read_bytes(path, 4096, what, OutputError, head=True):
            raise OutputError(f"{path}: exists and is not a {what}; not overwritten (remove it or "
                              "choose another name)")


def check_output_dir(path: PathLike) -> None:
    """Refuse, before any work, an output folder that is an existing file."""
    path = os.fspath(path)
    if os.path.lexists(path) and not os.path.isdir(path):
        raise OutputError(f"{path}: is a file, not a folder; choose another output folder")


class staged_dir:  # noqa: N801  (a context manager used like a function)
    """Build an output folder all or nothing: ``with staged_dir(out) as tmp:`` writes into a
    temporary folder beside ``out``; on success its files replace those of ``out`` (a new
    ``out`` appears in one rename; into an existing one ``report.json`` moves last), on any
    error or interruption the temporary folder is removed and ``out`` is untouched."""

    LAST = "report.json"

    def __init__(self, out_dir: PathLike):
        self.out = os.path.abspath(os.fspath(out_dir))
        check_output_dir(self.out)
        self.tmp = None

    def __enter__(self) -> str:
        parent = os.path.dirname(self.out)
        try:
            os.makedirs(parent, exist_ok=True)
            self.tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(self.out)}.tmp-", dir=parent)
        except OSError as e:
            raise OutputError(f"{self.out}: cannot write there: {e.strerror or e}") from e
        return self.tmp

    def __exit__(self, kind, value, tb) -> None:
        if kind is None:
            try:
                self._publish()
            except OSError as e:
                raise OutputError(f"{self.out}: cannot write: {e.strerror or e}") from e
            finally:
                shutil.rmtree(self.tmp, ignore_errors=True)
        else:
            shutil.rmtree(self.tmp, ignore_errors=True)

    def _publish(self) -> None:
        os.chmod(self.tmp, 0o777 & ~_umask())
        if not os.path.lexists(self.out):
            os.rename(self.tmp, self.out)
            return
        names = sorted(os.listdir(self.tmp), key=lambda n: n == self.LAST)
        for name in names:
            os.replace(os.path.join(self.tmp, name), os.path.join(self.out, name))
