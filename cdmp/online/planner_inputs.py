"""Goal and measurement intake of :class:`cdmp.online.planner.Planner` (a mixin).

Kept apart from the step so that the planner module stays readable; the methods use the
planner's buffers, set up in ``Planner._alloc``.
"""

from __future__ import annotations

import numpy as np

from ..errors import InvalidInputError
from ..validate import UNIT_TOL
from .goal_filter import restart_goal_filter

__all__ = ["InputHooks", "GOAL_JUMP_TOL"]

#: A goal differing from the previous one extrapolated by more than this (m, quaternion) is a jump.
GOAL_JUMP_TOL = 1e-10


class InputHooks:
    """:meth:`_take_goal` and :meth:`_take_measurement` of the planner."""

    def _take_goal(self, goal_position, goal_orientation, goal_velocity, goal_angular_velocity):
        """Goal intake (compiled): ``(held, jump)``; raises on malformed input."""
        ur = self._u_raw
        try:
            ur[self._g_pos] = goal_position
            ur[self._g_vel] = 0.0 if goal_velocity is None else goal_velocity
            if self.orientation:
                if goal_orientation is None:
                    raise InvalidInputError("goal_orientation is required for a composite model")
                ur[self._g_ori] = goal_orientation
                ur[self._g_w] = 0.0 if goal_angular_velocity is None else goal_angular_velocity
            elif goal_orientation is not None or goal_angular_velocity is not None:
                raise InvalidInputError("goal orientation given, but this is a position-only model")
        except (ValueError, TypeError) as e:
            raise InvalidInputError(f"goal inputs must be vectors of 3 (position, velocities) "
                                    f"and 4 (quaternion) numbers: {e}") from e
        self._call_intake()
        valid, qnorm, jump, trusted = self._intake_info.tolist()
        held = valid == 0.0
        if held:
            if not self._have_goal:
                raise InvalidInputError("the first goal must be finite (there is no earlier goal to hold)")
            self.goal_holds += 1
        else:
            if self.orientation and abs(qnorm - 1.0) > UNIT_TOL:
                raise InvalidInputError(f"goal_orientation must be a unit quaternion [w, x, y, z], "
                                        f"its norm is {qnorm:.6g}")
            self._u_last[:] = self._u
            self._have_goal = True
            if trusted == 0.0:
                self.goal_velocity_distrusted += 1
                if self._k == 1 and self.structure.goal_filter:   # the filter started from it
                    restart_goal_filter(self)
        self._u_chk[:] = self._u_chk_next
        self._k_in[1] = 0.0
        return held, jump

    def _take_measurement(self, measured_position, measured_orientation) -> bool:
        """Store the measured pose; returns whether its orientation is to be the reference's."""
        if measured_position is None:
            if measured_orientation is not None:
                raise InvalidInputError("measured_orientation needs measured_position as well")
            self._c[self._c_meas] = 0.0
            return False
        meas, ori = self._meas, self.orientation and measured_orientation is not None
        try:
            meas[self._p_pos] = measured_position
            if ori:
                meas[self._p_ori] = measured_orientation
        except (ValueError, TypeError) as e:
            raise InvalidInputError(f"measured pose must be 3 (+4) numbers: {e}") from e
        if not np.isfinite(meas[self._p_pos]).all() or (ori and not np.isfinite(meas[self._p_ori]).all()):
            raise InvalidInputError("measured pose must be finite")
        self._c[self._c_meas] = 1.0
        return self.orientation and measured_orientation is None
