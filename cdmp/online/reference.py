"""The reference that :meth:`cdmp.online.planner.Planner.step` returns, one per control step."""

from __future__ import annotations

import numpy as np

__all__ = ["Reference"]


class Reference:
    """The reference of one planner step (SI units; arrays are the planner's copies).

    Attributes
    ----------
    t : s since :meth:`Planner.reset`
    position : (3,) m; orientation : (4,) wxyz or None -- the executed pose now
    velocity : (3,) m/s; angular_velocity : (3,) rad/s or None -- the executed (filtered) twist
        over the step: the next reference's pose is ``position + dt * velocity`` and
        ``exp(dt * angular_velocity / 2) * orientation`` (the executed-reference contract)
    acceleration, angular_acceleration : (3,) -- ``(v[k] - v[k-1]) / dt``, the backward
        difference of the executed twists (the second difference of the poses)
    tau : the DMP's temporal scaling used in this step (s), including any slow-down
    phase : x
    filter_active : the filter changed the DMP's twist, or slowed its time (temporal)
    time_scaling : sigma, the factor by which τ was raised (temporal, phase stopping); >= 1, except
        below 1 where ``Planner(speed_up=...)`` lets the temporal mode run faster than its time scale
    lag : m, distance from the reference to the goal; angular_lag : rad
    tracking_error : m (+ rho rad), measured pose vs reference (0 without a measurement)
    goal_held : the given goal was not finite, the last valid one was used
    feasible : False if the velocity and acceleration bounds could not both be met (the
        velocity bound was kept); only happens for a start velocity above the limit -- or, with
        obstacles, if a barrier or the jerk bound could not be met (docs/obstacles.md)
    blocked : with obstacles: the obstacles have held the point still while the DMP pushes
        (for ``BLOCKED_AFTER`` s); False without obstacles
    obstacle_clearance : m, the smallest clearance of this pose to the obstacles (inf without)
    segment : with a :class:`cdmp.Sequence`: the index of the active primitive (None without)
    joint_position, joint_velocity, joint_acceleration : (n,) rad, rad/s, rad/s² -- with a
        ``robot``: the arm's joint reference (None without)
    """

    __slots__ = ("t", "position", "orientation", "velocity", "angular_velocity", "acceleration",
                 "angular_acceleration", "tau", "phase", "filter_active", "time_scaling", "lag",
                 "angular_lag", "tracking_error", "goal_held", "feasible", "blocked", "obstacle_clearance",
                 "segment", "joint_position", "joint_velocity", "joint_acceleration")

    def __init__(self, t: float, position: np.ndarray, orientation: np.ndarray | None,
                 velocity: np.ndarray, angular_velocity: np.ndarray | None, acceleration: np.ndarray,
                 angular_acceleration: np.ndarray | None, tau: float, phase: float, filter_active: bool,
                 time_scaling: float, lag: float, angular_lag: float, tracking_error: float,
                 goal_held: bool, feasible: bool) -> None:
        self.t = t
        self.position = position
        self.orientation = orientation
        self.velocity = velocity
        self.angular_velocity = angular_velocity
        self.acceleration = acceleration
        self.angular_acceleration = angular_acceleration
        self.tau = tau
        self.phase = phase
        self.filter_active = filter_active
        self.time_scaling = time_scaling
        self.lag = lag
        self.angular_lag = angular_lag
        self.tracking_error = tracking_error
        self.goal_held = goal_held
        self.feasible = feasible
        self.blocked = False
        self.obstacle_clearance = float("inf")
        self.segment = None
        self.joint_position = self.joint_velocity = self.joint_acceleration = None

    def __repr__(self) -> str:
        return (f"Reference(t={self.t:.4f}, position={self.position}, velocity={self.velocity}, "
                f"tau={self.tau:.4g}, phase={self.phase:.4g}, filter_active={self.filter_active})")
