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
            # views of the planner's buffers that the hook reads and writes every step (made once)
            lin, pp = self._t_lin, self._p_pos
            self._obstacle_views = (self._pose[pp], self._prev[lin], self._dprev[lin], self._u[self._g_pos],
                                    self._pose_next[pp], self._acc[lin], self._y_next[self._o_pos], np.zeros(3))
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
        p, y, out = self._obstacle_views[0], self._obstacle_views[6], self._obstacle_views[7]
        np.subtract(y, p, out=out)
        return np.divide(out, self.dt, out=out)

    def _filter_obstacles(self, info: list) -> None:
        """The obstacle QP on the linear velocity the ball filter returned; updates the executed
        velocity, the pose after the step and the reported acceleration in place."""
        p, prev, dprev, goal, p_next, acc, _, _ = self._obstacle_views
        # (the filter reads v0 = the executed velocity buffer and returns a new array when it changes it)
        v, changed, feasible = self._obstacles.step(p, self._ve, prev, dprev, self._secant, goal)
        if changed:
            self._ve[:] = v
            np.add(p, np.multiply(self.dt, v, out=p_next), out=p_next)      # p + dt v
            np.divide(np.subtract(v, prev, out=acc), self.dt, out=acc)       # (v - prev) / dt
            info[_ACTIVE] = 1.0
        if not feasible:
            info[_FEASIBLE] = 0.0

