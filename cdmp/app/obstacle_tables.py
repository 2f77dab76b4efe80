"""The ``[[obstacles]]`` tables of a problem file, and what the report measures about them (issue #17).

A problem file lists keep-out / keep-in shapes for the controlled point as an array of tables::

    [[obstacles]]
    shape = "sphere"             # or "capsule", "box", "halfspace"
    center = [0.42, 0.04, 0.35]
    radius = 0.03
    velocity = [0.0, 0.0, 0.0]   # m/s, optional
    margin = 0.005               # m, optional

The keys of each shape are the arguments of :class:`cdmp.Sphere` (``center, radius``),
:class:`cdmp.Capsule` (``a, b, radius``), :class:`cdmp.Box` (``lower, upper, keep``) and
:class:`cdmp.HalfSpace` (``normal, offset``: stay where ``normal . p <= offset``); the validators
are :data:`cdmp.app.schema.OBSTACLE_SCHEMA`. :func:`check_obstacles` validates the tables (errors:
:class:`cdmp.errors.ProblemError` naming ``obstacles[i].key``), :func:`make_shapes` builds the shapes.

:func:`signed_distances` is the report's own geometry, in NumPy and independent of the planner's
compiled barrier rows: the signed distance of each point to each shape (moved to the point's time),
minus the shape's margin (positive outside a keep-out shape and inside a keep-in region).
:func:`obstacle_metrics` turns it into the ``plan`` entries of the report.
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import CdmpError, ProblemError, one_line
from ..online.obstacles import Box, Capsule, HalfSpace, Shape, Sphere
from .schema import MAX_OBSTACLES, OBSTACLE_REQUIRED, OBSTACLE_SCHEMA, FieldError

__all__ = ["check_obstacles", "make_shapes", "obstacles_override", "check_obstacle_task", "signed_distances",
           "obstacle_metrics", "OBSTACLE_TOLERANCE", "SHAPE_CLASSES", "ROBOT_OBSTACLES_NOTE"]

#: The warning of ``[[obstacles]]`` with ``[robot]``: what is kept out of the shapes, and what is not.
ROBOT_OBSTACLES_NOTE = ("{source}: [[obstacles]] with [robot]: the shapes are kept away from the tool frame's "
                        "point (the forward kinematics of the emitted joint positions), not from the arm's "
                        "links or the tool's extent; add a margin to the shapes for those")

#: A pose counts as inside an obstacle when its signed distance is below ``-OBSTACLE_TOLERANCE`` (m):
#: round-off only (the filter keeps the clearance >= 0 exactly, docs/obstacles.md).
OBSTACLE_TOLERANCE = 1e-9
#: ``shape`` of a table -> class.
SHAPE_CLASSES = {"sphere": Sphere, "capsule": Capsule, "box": Box, "halfspace": HalfSpace}


def _error(source: str, fld: str, msg: str) -> ProblemError:
    return ProblemError(one_line(f"{source}: {fld}: {msg}"))


def _check_table(i: int, table: Any, source: str) -> dict:
    """One ``[[obstacles]]`` table, validated: ``{"shape": name, key: value, ...}``."""
    here = f"obstacles[{i}]"
    if not isinstance(table, dict):
        raise _error(source, here, f"must be a table (shape = ..., ...), got {table!r:.60}")
    if "shape" not in table:
        raise _error(source, f"{here}.shape", f"missing; give one of {', '.join(OBSTACLE_SCHEMA)}")
    shape = table["shape"]
    if not isinstance(shape, str) or shape not in OBSTACLE_SCHEMA:
        near = difflib.get_close_matches(str(shape)[:60], list(OBSTACLE_SCHEMA), n=1)
        raise _error(source, f"{here}.shape", f"must be one of {', '.join(map(repr, OBSTACLE_SCHEMA))}, got "
                     f"{shape!r:.60}" + (f" (did you mean {near[0]!r}?)" if near else ""))
    spec = OBSTACLE_SCHEMA[shape]
    out: dict = {"shape": shape}
    for k, v in table.items():
        if k == "shape":
            continue
        if k not in spec:
            near = difflib.get_close_matches(str(k), list(spec), n=1)
            hint = f"did you mean {near[0]!r}?" if near else f"a {shape} takes {', '.join(spec)}"
            raise _error(source, f"{here}.{k}", f"not a key of a {shape}; {hint}")
        try:
            out[k] = spec[k](v)
        except FieldError as e:
            raise _error(source, f"{here}.{k}", str(e)) from None
    missing = [k for k in OBSTACLE_REQUIRED[shape] if k not in out]
    if missing:
        raise _error(source, f"{here}.{missing[0]}", f"missing; a {shape} needs "
                     f"{', '.join(OBSTACLE_REQUIRED[shape])}")
    if shape == "box" and (out["upper"] < out["lower"]).any():
        raise _error(source, f"{here}.upper", f"lower {out['lower'].tolist()} exceeds upper "
                     f"{out['upper'].tolist()} on some axis; give lower <= upper on every axis")
    if shape == "halfspace" and not np.linalg.norm(out["normal"]) > 1e-12:
        raise _error(source, f"{here}.normal", f"must be a nonzero vector, got {out['normal'].tolist()}")
    try:                                            # the constructor's own cross-checks (keep-in margin)
        _make(out)
    except CdmpError as e:
        raise _error(source, here, str(e)) from None
    return out


def check_obstacles(value: Any, source: str = "<problem>", others: Any = ()) -> list[dict]:
    """The ``obstacles`` entry of a problem table (an array of tables), validated; ``others`` (the
    other top-level names) are checked for a misspelt ``obstacles`` (``[[obstacle]]``).

    Returns
    -------
    list of dicts ``{"shape": ..., key: value}`` (vectors as (3,) arrays), in file order.

    Raises
    ------
    ProblemError naming ``obstacles`` or ``obstacles[i].key``.
    """
    for k in others:
        if isinstance(k, str) and difflib.get_close_matches(k, ["obstacles"], n=1, cutoff=0.75):
            raise _error(source, k, "unknown key; did you mean 'obstacles' ([[obstacles]])?")
    if value is None:
        return []
    if isinstance(value, dict):
        raise _error(source, "obstacles", "must be an array of tables: write [[obstacles]] (double "
                     "brackets) once per shape, not [obstacles]")
    if not isinstance(value, list):
        raise _error(source, "obstacles", f"must be an array of tables ([[obstacles]] shape = ...), got {value!r:.60}")
    if len(value) > MAX_OBSTACLES:
        raise _error(source, "obstacles", f"{len(value)} shapes; at most {MAX_OBSTACLES}")
    return [_check_table(i, t, source) for i, t in enumerate(value)]


def _make(table: dict) -> Shape:
    kw = {k: v for k, v in table.items() if k != "shape"}
    return SHAPE_CLASSES[table["shape"]](**kw)


def make_shapes(tables: Sequence[dict]) -> list[Shape]:
    """The :mod:`cdmp.online.obstacles` shapes of validated tables (:func:`check_obstacles`)."""
    return [_make(t) for t in tables]


# =========================================================================== the report's geometry
def _box_signed(Q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Signed distance to the box ``[lo, hi]``: positive outside, minus the depth inside."""
    outside = np.linalg.norm(np.maximum(np.maximum(lo - Q, Q - hi), 0.0), axis=1)
    depth = np.minimum(Q - lo, hi - Q).min(axis=1)
    return np.where(outside > 0.0, outside, -np.maximum(depth, 0.0))


def signed_distances(shapes: Sequence[Shape], points: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
    """Signed clearance (m) of each point to each shape, minus the shape's margin.

    Parameters
    ----------
    shapes : cdmp.Sphere, Capsule, Box, HalfSpace (as given at t = 0; moving ones are moved to ``t``)
    points : (T, 3) m
    t : (T,) s, the time of each point (default 0)

    Returns
    -------
    (T, n) m: positive outside a keep-out shape / inside a keep-in region, negative inside an
    obstacle (its depth) or outside the workspace. Plain NumPy, independent of the planner's barrier.
    """
    P = np.asarray(points, float).reshape(-1, 3)
    t = np.zeros(P.shape[0]) if t is None else np.asarray(t, float).reshape(-1)
    out = np.empty((P.shape[0], len(shapes)))
    for j, s in enumerate(shapes):
        Q = P - t[:, None] * s.velocity          # the point in the shape's frame at t = 0
        if isinstance(s, Sphere):
            d = np.linalg.norm(Q - s.center, axis=1) - s.radius
        elif isinstance(s, Capsule):
            ab = s.b - s.a
            L2 = float(ab @ ab)
            u = np.zeros(len(Q)) if L2 == 0.0 else np.clip((Q - s.a) @ ab / L2, 0.0, 1.0)
            d = np.linalg.norm(Q - (s.a + u[:, None] * ab), axis=1) - s.radius
        elif isinstance(s, Box):
            d = _box_signed(Q, s.lower, s.upper)
            d = d if s.keep == "out" else -d
        elif isinstance(s, HalfSpace):
            d = s.offset - Q @ s.normal
        else:
            raise TypeError(f"not a shape: {s!r}")
        out[:, j] = d - s.margin
    return out


def obstacle_metrics(shapes: Sequence[Shape], t: np.ndarray, position: np.ndarray,
                     blocked: np.ndarray | None = None, feasible: np.ndarray | None = None,
                     enforced: bool = False) -> dict:
    """The ``plan`` entries about obstacles of a planned trajectory (emitted positions at times ``t``).

    Returns
    -------
    dict with ``obstacles`` (how many), ``obstacles_enforced`` (the planner's filter kept them),
    ``min_obstacle_distance`` (m, the smallest :func:`signed_distances` of any emitted pose; None
    without obstacles), ``obstacle_distances`` (per shape), ``obstacle_violations`` (poses inside
    any obstacle by more than :data:`OBSTACLE_TOLERANCE`), ``blocked_steps`` (steps the planner
    reported ``blocked``; None when the planner does not report it) and ``infeasible_steps``
    (steps with ``feasible`` False; None likewise).
    """
    n = len(shapes)
    out: dict = {"obstacles": n, "obstacles_enforced": bool(enforced and n)}
    if n:
        d = signed_distances(shapes, position, t)
        out["min_obstacle_distance"] = float(d.min())
        out["obstacle_distances"] = [float(x) for x in d.min(axis=0)]
        out["obstacle_violations"] = int(np.count_nonzero(d.min(axis=1) < -OBSTACLE_TOLERANCE))
    else:
        out.update(min_obstacle_distance=None, obstacle_distances=[], obstacle_violations=0)
    out["blocked_steps"] = None if blocked is None else int(np.count_nonzero(blocked))
    out["infeasible_steps"] = None if feasible is None else int(np.count_nonzero(~np.asarray(feasible, bool)))
    return out


def obstacles_override(item: str, key: str, value: Any) -> list:
    """The new ``obstacles`` list of the override ``--set obstacles=[...]`` (``value``: its parsed
    TOML value, an array of inline tables); the list is replaced as a whole (validated later)."""
    example = 'obstacles=[{shape = "sphere", center = [0.4, 0.0, 0.3], radius = 0.03}]'
    if key != "obstacles":
        raise ProblemError(f"--set {item!r}: [[obstacles]] is a list of tables and is replaced as a whole, "
                           f"e.g. --set '{example}' (obstacles=[] for none)")
    if not isinstance(value, list):
        raise ProblemError(f"--set {item!r}: must be a TOML array of inline tables, e.g. --set '{example}'")
    return value


def check_obstacle_task(problem, demo) -> tuple[dict, list[str]]:
    """``cdmp check`` of the ``[[obstacles]]`` against the task: the start and the (final) goal.

    The start (``task.start_position``, else the demonstration's) must be outside every shape at
    t = 0 (the planner refuses it): a :class:`ProblemError` naming the shape otherwise. A final goal
    inside a shape is a warning (the plan will stop at its surface, ``blocked``). With a ``[robot]``
    that places the demonstration the positions are not known here and are not checked.

    Returns
    -------
    summary : ``{"count", "shapes", "start_clearance", "goal_clearance"}`` (m; None when not checked)
    warnings : list of one-line messages
    """
    shapes = problem.make_obstacles()
    out = {"count": len(shapes), "shapes": [s.kind for s in shapes], "start_clearance": None,
           "goal_clearance": None}
    if not shapes or (problem.robot or {}).get("place", "none") != "none":
        return out, []
    task = problem.task
    start = np.asarray(task.get("start_position", demo.position[0]), float)
    final = problem.sequence[-1] if problem.sequence else task   # a sequence: its last segment's goal
    if problem.sequence and "goal_position" not in final:       # (its demonstration's goal)
        from .sequence_stage import segment_problem
        last = segment_problem(problem, len(problem.sequence) - 1).load_demonstration()
        final = {**final, "goal_position": last.position[-1]}
    goal = np.asarray(final.get("goal_position", demo.position[-1]), float)
    if "goal_velocity" in final and "goal_motion_duration" in final:
        goal = goal + np.asarray(final["goal_velocity"]) * final["goal_motion_duration"]
    d0, dg = signed_distances(shapes, start[None])[0], signed_distances(shapes, goal[None])[0]
    out["start_clearance"], out["goal_clearance"] = float(d0.min()), float(dg.min())
    i = int(np.argmin(d0))
    if d0[i] < 0:
        raise _error(problem.source, f"obstacles[{i}]", f"the start position {np.round(start, 6).tolist()} is "
                     f"inside this {shapes[i].kind} by {-d0[i]:.4g} m; move the start or the obstacle")
    j = int(np.argmin(dg))
    warns = []
    if dg[j] < 0:
        warns.append(f"{problem.source}: obstacles[{j}]: the final goal {np.round(goal, 6).tolist()} is inside "
                     f"this {shapes[j].kind} by {-dg[j]:.4g} m; the plan will stop at its surface (blocked)")
    return out, warns
