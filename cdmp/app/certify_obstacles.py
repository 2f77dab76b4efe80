"""The ``[[obstacles]]`` part of a problem's certificate (issue #17): what the keep-out rests on.

:func:`add_obstacle_verdicts` changes the certificate section of :func:`cdmp.app.certify_stage.
library_certifier` when the problem has obstacles; every sentence it adds is decided here:

- **With the planner's filter** (``qp``/``temporal``), keep-out is a verdict of its own,
  ``certificate.verdict["obstacles"]``: ``"by construction"`` when every shape is static (the
  discrete-time barrier keeps the next emitted pose outside every convex shape, and the braking
  step meets every barrier row whenever the previous step did, so the barrier QP is never empty,
  by induction from a start outside: docs/obstacles.md), ``"not certified"`` when a shape moves
  (a shape that moves toward the point can outrun the limits; the planner reports such steps
  ``feasible = False``). A ``linear_jerk`` bound (with a velocity bound, static shapes) stays by
  construction: the filter keeps the braking distance of a jerk-limited braking law
  (:mod:`cdmp.online.obstacle_brake`, :data:`BRAKING_STATEMENT`). Otherwise (a moving shape, no
  velocity bound) the obstacle stage may drop it when no jerk-feasible step meets the barrier, its
  verdict becomes ``"relaxed near obstacles"`` and the certificate does not hold for it.
  With ``[robot]`` (the arm in the loop) the statement is :data:`ROBOT_STATEMENT` (the rows on
  FK's executed secant); with a ``joint_acceleration`` bound the verdict is ``"checked per step"``
  (:data:`ROBOT_JOINT_ACCELERATION`) and the certificate does not hold for it.
- **For the unfiltered DMP** (``certificate.dmp``, or the certificate itself under
  ``filter = "none"``): seeded sampling of the envelope -- the nominal task, the corners of its
  boxes at the smallest and largest time scale, and ``samples`` random tasks -- rolled out at the
  task's ``dt`` and measured with :func:`cdmp.app.obstacle_tables.signed_distances`;
  ``peak["obstacle_penetration"]`` is the deepest point inside a shape (m, 0 when none enters),
  verdict ``"violated"`` or ``"no violation found"`` (sampling: never ``"proved"``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..limits import Envelope, Limits
from ..model.primitive import CompositeDMP
from ..online.obstacles import Shape
from ..verification.scenarios import EnvelopeSpace, nominal_task
from .obstacle_tables import OBSTACLE_TOLERANCE, signed_distances

__all__ = ["add_obstacle_verdicts", "sampled_penetration", "KEEP_OUT_STATEMENT", "JERK_STATEMENT",
           "BRAKING_STATEMENT", "ROBOT_STATEMENT", "ROBOT_JOINT_ACCELERATION"]

KEEP_OUT_STATEMENT = (
    "The planner emits p_k+1 = p_k + dt v_k. For each convex shape with clearance h (distance to its "
    "core minus radius and margin; offset - n.p for a half-space) the filter imposes n.v >= -h(p_k)/H, "
    "the supporting half-space at the nearest point; convexity gives h(p_k+1) >= h(p_k)(1 - dt/H) >= 0, "
    "so every emitted pose is outside every keep-out shape and inside every keep-in region. With "
    "H >= dt + v_max/a_max the braking step v_prev (1 - a_max dt/|v_prev|)^+ meets every barrier row "
    "whenever the previous step met them, and lies in the velocity and acceleration balls: the "
    "barrier QP is never empty, by induction from a start outside the shapes (the planner refuses "
    "a start inside one). The QP's answer is checked exactly and, if it misses a row by rounding, "
    "replaced by the nearest feasible point toward the braking step (docs/obstacles.md).")
_MOVING = ("Not certified: a shape moves. A shape that moves toward the point faster than the limits "
           "let it brake or get out of the way can reach it; the planner reports such steps with "
           "feasible = False and then emits the least-violating velocity within the velocity and "
           "acceleration bounds.")
JERK_STATEMENT = (
    "Not certified with obstacles here (a moving shape, or no linear velocity bound): when no step "
    "within the jerk bound meets the barrier rows, the obstacle stage drops the jerk bound for that "
    "step and keeps the keep-out, velocity and acceleration bounds exactly; the planner counts these "
    "steps (obstacle_filter.relaxed_steps).")
BRAKING_STATEMENT = (
    "With a jerk bound (and a velocity bound) near static shapes the filter also keeps the braking "
    "distance: the emitted velocity is one from which a fixed jerk-limited braking law, simulated to "
    "rest, stays within every bound and keeps every future position outside the shapes. The braking "
    "law's own next step keeps that property (its continuation is the tail of the same braking), so "
    "it is always a feasible anchor, by induction from rest outside the shapes; the emitted step is "
    "the point nearest the QP's answer on the segment from it that keeps the balls and the braking "
    "distance (cdmp/online/obstacle_brake.py).")


ROBOT_STATEMENT = (
    "With the arm in the planner's loop the keep-out is on the tool frame's point FK(q) of the emitted "
    "joint positions (not on the arm's links). The Cartesian obstacle stage aims at the shapes inflated "
    "by 1e-6 m; the joint QP carries the barrier rows on the executed secant S = (FK(q + dt q') - "
    "FK(q))/dt, n.S >= -h(FK(q))/H, checked exactly with forward kinematics before a step is emitted; "
    "convexity of each clearance gives h(FK(q_k+1)) >= h(FK(q_k))(1 - dt/H) >= 0 for any FK(q_k+1). "
    "For static shapes without a joint acceleration bound a step meeting the rows always exists: "
    "q' = 0 lies in the joint box (velocity limits, position limits over the step, braking bound), "
    "its secant is 0 and G 0 = 0 <= h = c/H; it also meets the speed bounds. So the keep-out, the "
    "joint bounds and the speed bounds hold on every step, by induction from a start outside the "
    "shapes; the Cartesian acceleration and jerk bounds may give way on steps the planner reports "
    "(feasible = False), as without obstacles (cdmp/online/robot_obstacles.py).")
ROBOT_JOINT_ACCELERATION = (
    "Checked per step, not certified: with the arm in the loop and a joint acceleration bound, q' = 0 "
    "may lie outside the joint box, and no step meeting the barrier rows is known to exist by "
    "construction. Every emitted step's rows are checked exactly on FK of the joint positions; "
    "a step where no candidate meets them is reported (feasible = False; "
    "planner.joint_stage.n_unsafe) (cdmp/online/robot_obstacles.py).")


def add_obstacle_verdicts(section: dict, model: CompositeDMP, limits: Limits, shapes: Sequence[Shape],
                          filt: str, env: Envelope, kw: dict, samples: int = 64, seed: int = 0,
                          robot: bool = False) -> dict:
    """``section`` (a certificate dict) with the obstacle verdicts of the module docstring;
    ``robot``: the arm is in the planner's loop (:data:`ROBOT_STATEMENT`)."""
    if not shapes:
        return section
    section = dict(section)
    for key in ("verdict", "method", "statements", "peak", "margin"):
        section[key] = dict(section.get(key) or {})
    if filt in ("qp", "temporal"):
        static = all(not np.any(s.velocity) for s in shapes)
        section["verdict"]["obstacles"] = "by construction" if static else "not certified"
        section["method"]["obstacles"] = "filter"
        section["statements"]["obstacles"] = KEEP_OUT_STATEMENT if static else _MOVING
        per_step = robot and static and limits.joint_acceleration is not None
        if per_step:
            section["verdict"]["obstacles"] = "checked per step"
            section["statements"]["obstacles"] = ROBOT_JOINT_ACCELERATION
        elif robot and static:
            section["statements"]["obstacles"] = ROBOT_STATEMENT
        jerk_relaxed = limits.linear_jerk is not None and (limits.linear_velocity is None or not static)
        if jerk_relaxed:
            section["verdict"]["linear_jerk"] = "relaxed near obstacles"
            section["statements"]["linear_jerk"] = JERK_STATEMENT
        elif limits.linear_jerk is not None:
            section["statements"]["linear_jerk"] = (section["statements"].get("linear_jerk", "") + " "
                                                    + BRAKING_STATEMENT).strip()
            if static and not robot:
                section["statements"]["obstacles"] += " " + BRAKING_STATEMENT
        section["holds"] = bool(section.get("holds")) and static and not jerk_relaxed and not per_step
        raw = section.get("dmp")
        if isinstance(raw, dict):
            section["dmp"] = _sampled_section(raw, model, shapes, env, kw, samples, seed)
        return section
    return _sampled_section(section, model, shapes, env, kw, samples, seed)


def _sampled_section(section: dict, model, shapes, env, kw, samples, seed) -> dict:
    section = dict(section)
    for key in ("verdict", "method", "peak", "margin"):
        section[key] = dict(section.get(key) or {})
    depth, n = sampled_penetration(model, shapes, env, kw, samples, seed)
    violated = depth > OBSTACLE_TOLERANCE
    section["peak"]["obstacle_penetration"] = depth
    section["verdict"]["obstacles"] = "violated" if violated else "no violation found"
    section["method"]["obstacles"] = "sampling"
    section["obstacle_scenarios"] = n
    section["holds"] = bool(section.get("holds", True)) and not violated
    return section


def sampled_penetration(model: CompositeDMP, shapes: Sequence[Shape], env: Envelope, kw: dict,
                        samples: int = 64, seed: int = 0) -> tuple[float, int]:
    """``(depth, n)``: the deepest point (m, >= 0) of the open-loop DMP inside any shape over
    ``n`` sampled tasks of ``env`` (nominal, box corners at both ends of the time scale, ``samples``
    seeded random ones)."""
    space = EnvelopeSpace(model, env, nominal_task(model, kw.get("nominal")))
    points = [space.neutral()]
    ik = [i for i, (kind, _) in enumerate(space.dims) if kind == "k"]    # the time-scale coordinate, if a range
    for corner in space.corner_points(cap=16):
        if not ik:                      # no time-scale range: each corner once
            points.append(corner)
        for k in ((0.0, 1.0) if ik else ()):                # else at both ends of the time scale
            u = corner.copy()
            u[ik] = k
            points.append(u)
    rng = np.random.default_rng(seed)
    points += [space.canonical(rng.random(space.k)) for _ in range(int(samples))]
    dt, tm = kw.get("dt", 0.001), kw.get("goal_motion_duration")
    depth = 0.0
    for u in points:
        sc = space.scenario(u)
        traj = model.rollout(start_position=sc["start_position"], goal_position=sc["goal_position"],
                             start_orientation=getattr(space.nom, "start_orientation", None),
                             goal_orientation=sc.get("goal_orientation"), time_scale=sc["time_scale"],
                             goal_velocity=sc.get("goal_velocity"), goal_motion_duration=tm, dt=dt)
        d = signed_distances(shapes, traj.position, traj.t)
        depth = max(depth, float(-d.min()))
    return max(depth, 0.0), len(points)
