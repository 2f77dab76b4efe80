"""A rolled-out motion (:class:`Trajectory`) and its one CSV file format (written and read here)."""

from __future__ import annotations

import io as _io
import os
from dataclasses import dataclass

import numpy as np

from .. import quaternion as Q
from ..errors import InvalidInputError
from ..io import MiB, PathLike, atomic_write_text, read_text

__all__ = ["Trajectory", "CSV_COLUMNS", "MAX_CSV_ROWS", "TRAJECTORY_MARKER"]

#: Field -> CSV columns, in file order (after ``t``).
CSV_COLUMNS = {
    "position": ["x", "y", "z"], "velocity": ["vx", "vy", "vz"],
    "acceleration": ["ax", "ay", "az"], "orientation": ["qw", "qx", "qy", "qz"],
    "angular_velocity": ["wx", "wy", "wz"], "angular_acceleration": ["dwx", "dwy", "dwz"],
    "tau": ["tau"], "phase": ["phase"], "goal_position": ["gx", "gy", "gz"],
    "goal_orientation": ["gqw", "gqx", "gqy", "gqz"],
}
_ORI_FIELDS = ("orientation", "angular_velocity", "angular_acceleration", "goal_orientation")
#: The start of the header of every trajectory file written by :meth:`Trajectory.to_csv`.
TRAJECTORY_MARKER = b"t,x,y,z,vx,vy,vz,"
#: Trajectory files with more rows than this are rejected (20 min at 1 kHz).
MAX_CSV_ROWS = 1_200_000
MAX_CSV_BYTES = 512 * MiB


@dataclass
class Trajectory:
    """A rolled-out motion; time along axis 0 (SI units).

    Attributes: ``t`` (T,), ``position``, ``velocity``, ``acceleration`` (T, 3),
    ``orientation`` (T, 4) wxyz, ``angular_velocity``, ``angular_acceleration`` (T, 3)
    (None for position-only models), ``tau``, ``phase`` (T,), and the goal that was
    tracked: ``goal_position`` (T, 3), ``goal_orientation`` (T, 4) or None.
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    orientation: np.ndarray | None
    angular_velocity: np.ndarray | None
    angular_acceleration: np.ndarray | None
    tau: np.ndarray
    phase: np.ndarray
    goal_position: np.ndarray
    goal_orientation: np.ndarray | None = None

    @property
    def speed(self) -> np.ndarray:
        """``|p'(t)|``, m/s."""
        return np.linalg.norm(self.velocity, axis=1)

    @property
    def angular_speed(self) -> np.ndarray | None:
        """``|omega(t)|``, rad/s (None without orientation)."""
        return None if self.angular_velocity is None else np.linalg.norm(self.angular_velocity, axis=1)

    def final_position_error(self) -> float:
        return float(np.linalg.norm(self.position[-1] - self.goal_position[-1]))

    def final_orientation_error(self) -> float:
        if self.orientation is None:
            return 0.0
        return float(Q.angle_between(self.orientation[-1], self.goal_orientation[-1]))

    def to_csv(self, path: PathLike) -> None:
        """Write every field (and the tracked goal) as CSV, atomically; read back by :meth:`from_csv`.

        Columns ``t, x, y, z, vx, vy, vz, ax, ay, az[, qw, qx, qy, qz, wx, wy, wz, dwx, dwy,
        dwz], tau, phase, gx, gy, gz[, gqw, gqx, gqy, gqz]`` (SI units).
        """
        ori = self.orientation is not None
        names, cols = ["t"], [self.t[:, None]]
        for f, c in CSV_COLUMNS.items():
            if f in _ORI_FIELDS and not ori:
                continue
            cols.append(np.asarray(getattr(self, f), float).reshape(len(self.t), -1))
            names += c
        buf = _io.StringIO()
        np.savetxt(buf, np.hstack(cols), delimiter=",", header=",".join(names), comments="", fmt="%.12g")
        atomic_write_text(path, buf.getvalue())

    @classmethod
    def from_csv(cls, path: PathLike) -> Trajectory:
        """Read a file written by :meth:`to_csv`; :class:`~cdmp.InvalidInputError` names what is wrong."""
        path = os.fspath(path)
        text = read_text(path, MAX_CSV_BYTES, "trajectory file", InvalidInputError)
        lines = [r for r in text.splitlines() if r.strip()]
        header = [h.strip() for h in lines[0].split(",")] if lines else []
        ori = "qw" in header
        want = ["t"] + [c for f, cs in CSV_COLUMNS.items() if ori or f not in _ORI_FIELDS for c in cs]
        if header != want:
            raise InvalidInputError(f"{path}: not a cdmp trajectory file (header must be "
                                    f"{','.join(want)}); write one with 'cdmp plan'")
        rows = lines[1:]
        if len(rows) < 2:
            raise InvalidInputError(f"{path}: needs at least 2 samples, has {len(rows)}")
        if len(rows) > MAX_CSV_ROWS:
            raise InvalidInputError(f"{path}: more than {MAX_CSV_ROWS} samples")
        try:
            a = np.array([[float(x) for x in r.split(",")] for r in rows], float)
        except ValueError as e:
            raise InvalidInputError(f"{path}: a row is not numeric: {e}") from None
        if a.ndim != 2 or a.shape[1] != len(want):
            raise InvalidInputError(f"{path}: every row needs {len(want)} values (truncated file?)")
        if not np.isfinite(a).all():
            raise InvalidInputError(f"{path}: has non-finite values")
        if (np.diff(a[:, 0]) <= 0).any():
            raise InvalidInputError(f"{path}: time (column t) must be strictly increasing")
        k, d = 1, {"t": a[:, 0]}
        for f, cs in CSV_COLUMNS.items():
            if f in _ORI_FIELDS and not ori:
                d[f] = None
                continue
            v = a[:, k:k + len(cs)]
            d[f] = v[:, 0] if len(cs) == 1 else v
            k += len(cs)
        return cls(**d)
