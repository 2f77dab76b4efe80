"""The planner's obstacle hooks (:class:`ObstacleHooks`, a mixin of :class:`cdmp.online.planner.Planner`).

The obstacle stage (:class:`cdmp.online.obstacle_filter.ObstacleFilter`, docs/obstacles.md) runs
after the planner's exact ball filter, on the linear velocity it returned; when it changes the
velocity, the executed pose after the step and the reported acceleration are updated in place
and the step is marked active (so the DMP is re-synced to the executed motion).
"""

from __future__ import annotations

import numpy as np

from ..errors import InvalidParameterError
from .obstacle_filter import ObstacleFilter
from .step_functions import POST_INFO

__all__ = ["ObstacleHooks"]

_ACTIVE, _FEASIBLE = POST_INFO.index("active"), POST_INFO.index("feasible")


class ObstacleHooks:
    """``set_obstacles``, ``obstacles``, ``obstacle_filter`` and the per-step hook of the planner."""

    def set_obstacles(self, obstacles) -> None:
        """Replace the keep-out / keep-in shapes (from the next step on; None or [] for none).

        Shapes may be set at any step (e.g. a moving obstacle's latest estimate); a shape set onto
        the point is not an error: the step reports ``feasible = False`` and moves out as fast as
        the limits allow (docs/obstacles.md).
        """
        if self.filter == "none" and obstacles:
            raise InvalidParameterError("obstacles need a safety filter: use filter='qp' or 'temporal', "
                                        "not 'none'")
        if self._obstacles is None:
            self._obstacles = ObstacleFilter(obstacles, self.limits, self.dt, **self._obstacle_options)
        else:
            self._obstacles.set_obstacles(obstacles)

    @property
    def obstacles(self) -> list:
        """The shapes where they are now (moving ones advanced to the current step)."""
        return [] if self._obstacles is None else self._obstacles.set.current()

    @property
    def obstacle_filter(self) -> ObstacleFilter | None:
        """The obstacle stage (its counters: ``qp_steps``, ``blocked_steps``, ``infeasible_steps``,
        ``relaxed_steps``), or None."""
        return self._obstacles

    def _secant(self) -> np.ndarray:
        """The DMP's desired linear velocity: from the executed position to its position after the step."""
        self._call_output()
        return (self._y_next[self._o_pos] - self._pose[self._p_pos]) / self.dt

    def _filter_obstacles(self, info: list) -> None:
        """The obstacle QP on the linear velocity the ball filter returned; updates the executed
        velocity, the pose after the step and the reported acceleration in place."""
        lin, pp = self._t_lin, self._p_pos
        prev = self._prev[lin]
        v, changed, feasible = self._obstacles.step(self._pose[pp], self._ve.copy(), prev, self._dprev[lin],
                                                    self._secant, self._u[self._g_pos])
        if changed:
            self._ve[:] = v
            self._pose_next[pp] = self._pose[pp] + self.dt * v
            self._acc[lin] = (v - prev) / self.dt
            info[_ACTIVE] = 1.0
        if not feasible:
            info[_FEASIBLE] = 0.0

