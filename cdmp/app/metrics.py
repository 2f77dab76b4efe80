"""What the report measures: reproduction error of a fit, and the errors, peaks and limit
violations of a planned trajectory.

Units: m, rad, m/s, rad/s, m/s², rad/s², s. Norms are Euclidean.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .. import quaternion as Q
from ..demonstration import Demonstration
from ..fitting.targets import reproduction_rmse
from ..limits import Limits
from ..model.primitive import CompositeDMP
from ..model.trajectory import Trajectory

__all__ = ["reproduction_error", "trajectory_metrics", "limit_series", "LIMIT_SERIES",
           "GOAL_POSITION_TOLERANCE", "GOAL_ORIENTATION_TOLERANCE", "LIMIT_TOLERANCE"]

#: A plan "reached" the goal when its final errors are within these (m, rad).
GOAL_POSITION_TOLERANCE = 1e-3
GOAL_ORIENTATION_TOLERANCE = 1e-3
#: Relative slack when counting limit violations of sampled trajectories (round-off only).
LIMIT_TOLERANCE = 1e-9


def _norms(a: np.ndarray | None) -> np.ndarray | None:
    return None if a is None else np.linalg.norm(a, axis=1)


def _rate(tr: Trajectory, a: np.ndarray | None) -> np.ndarray | None:
    if a is None or tr.t.shape[0] < 2:
        return None
    return np.linalg.norm(np.gradient(a, tr.t, axis=0), axis=1)


#: Cartesian limit name -> function(trajectory) -> (T,) norms, or None when the trajectory has no
#: such series (no orientation). Jerks are finite differences of the accelerations. Limits not
#: listed here (``joint_acceleration``) are not Cartesian: the robot stage checks them.
LIMIT_SERIES: dict[str, Callable[[Trajectory], np.ndarray | None]] = {
    "linear_velocity": lambda tr: tr.speed,
    "angular_velocity": lambda tr: tr.angular_speed,
    "linear_acceleration": lambda tr: _norms(tr.acceleration),
    "angular_acceleration": lambda tr: _norms(tr.angular_acceleration),
    "linear_jerk": lambda tr: _rate(tr, tr.acceleration),
    "angular_jerk": lambda tr: _rate(tr, tr.angular_acceleration),
}


def limit_series(traj: Trajectory, limits: Limits) -> dict[str, tuple[float, np.ndarray]]:
    """``name -> (bound, (T,) norms)`` for every set limit that ``traj`` has a series for."""
    out = {}
    for name, bound in limits.items():
        f = LIMIT_SERIES.get(name)
        s = None if f is None else f(traj)
        if s is not None:
            out[name] = (bound, s)
    return out


def reproduction_error(model: CompositeDMP, demo: Demonstration, dt: float | None = None) -> tuple[float, float | None]:
    """RMSE of the model replayed with the demonstration's own start, goal and tau: the one
    definition, :func:`cdmp.fitting.targets.reproduction_rmse`.

    Returns
    -------
    rmse_position : m; rmse_orientation : rad (geodesic angle) or None without orientation
    """
    return reproduction_rmse(model, demo, dt=dt)


def _settling(traj: Trajectory, ep: np.ndarray, eo: np.ndarray) -> tuple[bool, float | None]:
    """Whether the plan ends within the goal tolerances, and since when (s) it stays there."""
    inside = (ep <= GOAL_POSITION_TOLERANCE) & (eo <= GOAL_ORIENTATION_TOLERANCE)
    if not inside[-1]:
        return False, None
    out = np.flatnonzero(~inside)
    return True, float(traj.t[0] if out.size == 0 else traj.t[min(out[-1] + 1, len(traj.t) - 1)])


def _violations(traj: Trajectory, limits: Limits) -> tuple[int, dict[str, int]]:
    """Samples that exceed any set bound (by more than :data:`LIMIT_TOLERANCE`), and per bound."""
    bad = np.zeros(traj.t.shape, bool)
    per = {}
    for name, (bound, s) in limit_series(traj, limits).items():
        over = s > bound * (1.0 + LIMIT_TOLERANCE)
        per[name] = int(np.count_nonzero(over))
        bad |= over
    return int(np.count_nonzero(bad)), per


def trajectory_metrics(traj: Trajectory, limits: Limits) -> dict:
    """Final errors to the goal, peak speeds and accelerations, and limit violations.

    Returns
    -------
    dict with ``final_position_error`` (m), ``final_orientation_error`` (rad, None without
    orientation), ``max_linear_speed`` (m/s), ``max_angular_speed`` (rad/s or None),
    ``max_linear_acceleration``, ``max_angular_acceleration``, ``limit_violations`` (number of
    samples that exceed any set bound), ``violations`` (per limit), ``goal_reached`` (within
    :data:`GOAL_POSITION_TOLERANCE` / :data:`GOAL_ORIENTATION_TOLERANCE`), ``settling_time``
    (s: from then on within the tolerances, or None), ``tau_initial``, ``tau_final``, ``tau_max``,
    ``duration``, ``n_samples``, ``dt``.
    """
    ori = traj.orientation is not None
    ep = np.linalg.norm(traj.position - traj.goal_position, axis=1)
    eo = Q.angle_between(traj.orientation, traj.goal_orientation) if ori else np.zeros_like(ep)
    reached, settle = _settling(traj, ep, eo)
    n_bad, per = _violations(traj, limits)
    peak = lambda name: None if (s := LIMIT_SERIES[name](traj)) is None else float(np.max(s))
    return {
        "final_position_error": float(ep[-1]),
        "final_orientation_error": float(eo[-1]) if ori else None,
        "max_linear_speed": peak("linear_velocity"),
        "max_angular_speed": peak("angular_velocity"),
        "max_linear_acceleration": peak("linear_acceleration"),
        "max_angular_acceleration": peak("angular_acceleration"),
        "limit_violations": n_bad,
        "violations": per,
        "goal_reached": reached,
        "settling_time": settle,
        "tau_initial": float(traj.tau[0]), "tau_final": float(traj.tau[-1]),
        "tau_max": float(np.max(traj.tau)),
        "duration": float(traj.t[-1]), "n_samples": int(traj.t.shape[0]),
        "dt": float(traj.t[1] - traj.t[0]) if traj.t.shape[0] > 1 else None,
    }
