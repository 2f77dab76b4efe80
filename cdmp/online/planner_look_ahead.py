"""The look-ahead of :class:`cdmp.online.planner.Planner` (a mixin): when to plan the path ahead
(:mod:`cdmp.online.look_ahead`) and what the post function is told of the plan.

Kept apart from the step so that the planner module stays readable; the methods use the
planner's buffers, set up in ``Planner._alloc``.
"""

from __future__ import annotations

import numpy as np

from ..errors import InvalidInputError, InvalidParameterError
from ..validate import number, unit_quaternion, vector
from .look_ahead import LookAhead
from .planner_inputs import GOAL_JUMP_TOL

__all__ = ["LookAheadHooks", "LOOK_AHEAD_STILL"]

#: ``filter="temporal"`` plans the path ahead once the goal has been still (and without a stated
#: velocity) for this long, s (and at the first step if it is still then)
LOOK_AHEAD_STILL = 0.05


class LookAheadHooks:
    """:meth:`_init_look_ahead` (construction) and :meth:`_plan_ahead` (each step) of the planner."""

    def _init_look_ahead(self, look_ahead: bool, speed_up: float) -> None:
        self.speed_up = number(speed_up, "speed_up", positive=True)
        if self.speed_up < 1.0:
            raise InvalidParameterError(f"speed_up must be >= 1 (1: never faster than time_scale), got {speed_up!r}; "
                                        f"to slow the motion down raise time_scale instead")
        self._look = (LookAhead(self.model, self.dt, self.limits, self.orientation, self.speed_up)
                      if look_ahead and self.filter == "temporal" and self._has_bounds else None)
        if self.speed_up > 1.0 and self._look is None:
            raise InvalidParameterError("speed_up > 1 needs filter='temporal' with bounds and look_ahead=True "
                                        "(the plan of the path ahead is what makes running faster safe)")
        if self.speed_up > 1.0 and self._has_jerk:
            # measured: at the acceleration bounds the jerk filter cannot follow the plan and the
            # motion leaves the path for good (benchmarks/bench_executed.py, 2026-12-20)
            raise InvalidParameterError("speed_up > 1 with a jerk bound is not supported: the plan of the path "
                                        "ahead has no jerk term; use speed_up=1 (the default) with jerk bounds")
        self._still_needed = max(1, int(round(LOOK_AHEAD_STILL / self.dt)))
        self._still = 0
        self._planned_for = None

    def _plan_before(self, goal_position, goal_orientation) -> None:
        """``reset(..., goal_position=...)``: make the first step's plan now, toward that goal held
        still, from the state the first step will start from (kept there if the first step's goal
        and state are these; otherwise that step plans again)."""
        st = self.structure
        g = vector(goal_position, 3, "goal_position")
        parts = dict(position=g, velocity=np.zeros(3))
        if self.orientation:
            if goal_orientation is None:
                raise InvalidInputError("goal_orientation is required with goal_position for a composite model")
            q = unit_quaternion(goal_orientation, "goal_orientation")
            parts.update(orientation=q / np.sqrt(q @ q), angular_velocity=np.zeros(3))
        elif goal_orientation is not None:
            raise InvalidInputError("goal_orientation given, but this is a position-only model")
        if self._look is None:
            return
        u, s = st.goal.pack(**parts), np.empty(st.n_state)
        self._f_init.call_into((self._pose, self._prev, u, self._P), (s,))
        self._look.plan(s, u, self._P, float(s[self._i_tau]))
        self._planned_for = u, s

    def _plan_ahead(self, jump: float, first: bool) -> None:
        """``filter="temporal"``: keep the plan of the path ahead while the goal is still, make one
        when it has been still for :data:`LOOK_AHEAD_STILL` (a share per step, see
        :meth:`LookAhead.advance`) or at the first step (from rest: at once, as the plan is needed
        from the start, unless ``reset`` made it already; moving, e.g. a sequence's next segment:
        in shares), and tell the post function the plan's ``sigma_min`` at the current phase."""
        look, u, c = self._look, self._u, self._c
        still = (first or jump <= GOAL_JUMP_TOL) and not u[self._g_vel].any() and \
            not (self.orientation and u[self._g_w].any())
        if not still:
            self._still = 0
            look.cancel()
            c[self._c_look] = 0.0
            return
        self._still += 1
        if first and self._planned_for is not None:        # made by reset: for this goal and state?
            u0, s0 = self._planned_for
            if np.abs(u0 - u).max() > 1e-12 or np.abs(s0 - self._s).max() > 1e-12:
                look.cancel()
            self._planned_for = None
        if not look.valid:
            if look.pending:
                look.advance()
            elif first or self._still >= self._still_needed:
                s = self._s.copy()
                s[self._i_tau] = self._tau_nom
                if first and not self._prev.any():   # from rest it is needed from the start (measured)
                    look.plan(s, u, self._P, self._tau_nom)
                else:
                    look.start(s, u, self._P, self._tau_nom)
        if look.valid:
            c[self._c_look] = 1.0
            c[self._c_sigma_min] = look.sigma_min(self._s[self._i_x])
