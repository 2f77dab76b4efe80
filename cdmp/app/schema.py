"""The fields of a problem file and their validators (DESIGN §4; every field in ``problems/README.md``).

:data:`SCHEMA` maps ``section -> key -> validator``; it is the complete list of valid fields
(section ``""`` holds the top-level keys). A validator takes the raw TOML value and returns the
validated one (floats, ints, NumPy arrays for vectors and quaternions, tuples for boxes and
ranges) or raises :class:`FieldError` with what the value must be; :func:`cdmp.app.problem.problem_from_dict`
prefixes the file and the field (``paper.toml: task.dt: must be > 0 s, got -0.001``).

The checks themselves are :mod:`cdmp.validate` with ``strict=True`` (plain TOML values only: no
strings for numbers, no booleans); the options are those of :mod:`cdmp.choices`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..choices import (
    ALIGNMENTS,
    BASES,
    FILTERS,
    FIT_METHODS,
    GATINGS,
    OBJECTIVES,
    ORIENTATION_TARGETS,
    PRESETS,
    ROBOT_NAMES,
    ROBOT_PLACEMENTS,
    SPATIAL_SCALINGS,
    TAU_REFERENCES,
    TOOL_ORIENTATIONS,
)
from ..errors import ProblemError
from ..model.params import MAX_BASIS
from ..validate import choice, number, unit_quaternion, vector
from ..verification.context import MAX_EFFORT

__all__ = ["SCHEMA", "FieldError", "Validator", "num", "integer", "boolean", "string", "one_of", "vec3",
           "quaternion", "box", "index_list", "string_list", "time_scale_range", "ORIENTATION_TASK_FIELDS", "MAX_STEPS",
           "QUATERNION_TOLERANCE", "OBSTACLE_SCHEMA", "OBSTACLE_REQUIRED", "OBSTACLE_COMMON", "MAX_OBSTACLES"]

#: Quaternions in a problem file whose norm is within this of 1 are normalised; others are an error.
QUATERNION_TOLERANCE = 1e-2
#: Fields of ``[task]`` that only make sense with an orientation.
ORIENTATION_TASK_FIELDS = ("start_orientation", "goal_orientation", "goal_angular_velocity",
                           "start_angular_velocity")
#: Largest number of rollout samples a problem may ask for (duration / dt).
MAX_STEPS = 2_000_000

#: A field validator: raw TOML value -> validated value (raises :class:`FieldError`).
Validator = Callable[[Any], Any]


class FieldError(ProblemError):
    """A value is wrong; the message says what it must be, without the field name (the caller
    adds the file and the field)."""


def num(**kw: Any) -> Validator:
    """A number validator: :func:`cdmp.validate.number` with ``kw`` (``positive``, ``lo``, ``unit``...)."""
    return lambda v: number(v, strict=True, error=FieldError, **kw)


def integer(**kw: Any) -> Validator:
    """An integer validator (``lo``, ``hi``, ``nonneg`` as in :func:`cdmp.validate.number`)."""
    return lambda v: number(v, integer=True, strict=True, error=FieldError, **kw)


def boolean(v: Any) -> bool:
    """``true`` or ``false``."""
    if not isinstance(v, bool):
        raise FieldError(f"must be true or false, got {v!r:.60}")
    return v


def string(v: Any) -> str:
    """A non-empty string."""
    if not isinstance(v, str) or not v.strip():
        raise FieldError(f"must be a non-empty string, got {v!r:.60}")
    return v


def one_of(options: Sequence[str]) -> Validator:
    """A choice validator: one of ``options`` (the error lists them and the nearest)."""
    return lambda v: choice(v, options, error=FieldError)


def robot_name(v: Any) -> str:
    """An arm cdmp knows by name (case-insensitive), see :data:`cdmp.choices.ROBOT_NAMES`."""
    return choice(string(v).lower(), ROBOT_NAMES, error=FieldError)


def vec3(v: Any) -> np.ndarray:
    """A list of 3 numbers, as a (3,) float array."""
    return vector(v, 3, strict=True, error=FieldError)


def quaternion(v: Any) -> np.ndarray:
    """A unit quaternion ``[w, x, y, z]`` (normalised when its norm is within
    :data:`QUATERNION_TOLERANCE` of 1)."""
    return unit_quaternion(v, tol=QUATERNION_TOLERANCE, strict=True, error=FieldError)


def box(v: Any) -> tuple[np.ndarray, np.ndarray]:
    """``[[lower x, y, z], [upper x, y, z]]`` with lower <= upper, as two (3,) arrays."""
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise FieldError(f"must be [[lower x, y, z], [upper x, y, z]], got {v!r:.60}")
    lo, hi = vec3(v[0]), vec3(v[1])
    if (hi < lo).any():
        raise FieldError(f"lower corner {lo.tolist()} exceeds upper corner {hi.tolist()}")
    return lo, hi


def joint_bound(v: Any) -> float | list[float]:
    """A positive number, or a list of them (one per joint): ``limits.joint_acceleration``, rad/s²."""
    if isinstance(v, (list, tuple)):
        if not v:
            raise FieldError("must be one number (rad/s^2) or a list of one per joint")
        return [number(x, positive=True, strict=True, error=FieldError, unit="rad/s^2") for x in v]
    return number(v, positive=True, strict=True, error=FieldError, unit="rad/s^2")


def index_list(v: Any) -> list[int]:
    """A non-empty list of distinct integers >= 0 (demonstration indices)."""
    if not isinstance(v, list) or not v:
        raise FieldError(f"must be a non-empty list of demonstration indices, e.g. [0, 1, 2], got {v!r:.60}")
    out = [integer(nonneg=True)(x) for x in v]
    if len(set(out)) != len(out):
        raise FieldError(f"lists an index twice: {out}")
    return out


def string_list(v: Any) -> list[str]:
    """A non-empty list of non-empty strings (paths)."""
    if not isinstance(v, list) or not v:
        raise FieldError(f"must be a non-empty list of file names, got {v!r:.60}")
    return [string(x) for x in v]


def time_scale_range(v: Any) -> tuple[float, float]:
    """A time scale ``k`` (the range ``(k, k)``) or ``[min, max]``, all > 0."""
    if isinstance(v, (list, tuple)):
        if len(v) != 2:
            raise FieldError(f"must be a number or [min, max], got {v!r:.60}")
        a, b = (number(x, positive=True, strict=True, error=FieldError) for x in v)
        if a > b:
            raise FieldError(f"[min, max] needs min <= max, got {v!r:.60}")
        return (a, b)
    a = number(v, positive=True, strict=True, error=FieldError)
    return (a, a)


#: section -> key -> validator. This is the complete list of valid fields (see problems/README.md).
SCHEMA: dict[str, dict[str, Validator]] = {
    "": {"name": string, "description": string},
    "demo": {"file": string, "files": string_list, "builtin": string, "lasa": string,
             "index": integer(nonneg=True), "indices": index_list,
             "position_scale": num(positive=True), "duration": num(positive=True, unit="s"),
             "window": integer(lo=5)},
    "dmp": {"preset": one_of(PRESETS), "n_basis": integer(lo=2, hi=MAX_BASIS), "alpha_z": num(positive=True),
            "beta_z": num(positive=True), "alpha_x": num(positive=True), "gamma": num(positive=True),
            "rho": num(positive=True),
            "spatial_scaling": one_of(SPATIAL_SCALINGS),
            "basis": one_of(BASES), "gating": one_of(GATINGS), "goal_filter": num(nonneg=True),
            "width_factor": num(positive=True),
            "tau_adaptation": boolean, "tau_reference": one_of(TAU_REFERENCES),
            "tau_min_ratio": num(positive=True), "tau_max_ratio": num(positive=True),
            "orientation_target": one_of(ORIENTATION_TARGETS),
            "zero_displacement_tol": num(nonneg=True), "ridge": num(nonneg=True)},
    "fit": {"method": one_of(FIT_METHODS), "objective": one_of(OBJECTIVES), "boundary": boolean,
            "end_weight": num(nonneg=True),
            "epochs": integer(lo=1),
            "lr_position": num(positive=True), "lr_orientation": num(positive=True),
            "align": one_of(ALIGNMENTS), "max_misalignment": num(positive=True)},
    "limits": {"linear_velocity": num(positive=True, unit="m/s"),
               "angular_velocity": num(positive=True, unit="rad/s"),
               "linear_acceleration": num(positive=True, unit="m/s^2"),
               "angular_acceleration": num(positive=True, unit="rad/s^2"),
               "linear_jerk": num(positive=True, unit="m/s^3"),
               "angular_jerk": num(positive=True, unit="rad/s^3"),
               "joint_acceleration": joint_bound},
    "task": {"start_position": vec3, "start_orientation": quaternion, "goal_position": vec3,
             "goal_orientation": quaternion, "goal_velocity": vec3, "goal_angular_velocity": vec3,
             "goal_motion_duration": num(nonneg=True, unit="s"),
             "start_velocity": vec3, "start_angular_velocity": vec3,
             "time_scale": num(positive=True), "duration": num(positive=True, unit="s"),
             "dt": num(positive=True, hi=1.0, unit="s"), "filter": one_of(FILTERS)},
    "envelope": {"demonstrated": boolean, "goal_box": box, "start_box": box,
                 "goal_rotation": num(nonneg=True, hi=math.pi),
                 "time_scale": time_scale_range, "goal_speed": num(nonneg=True, unit="m/s")},
    "certify": {"effort": num(positive=True, hi=MAX_EFFORT)},
    "robot": {"name": robot_name, "urdf": string, "frame": string, "place": one_of(ROBOT_PLACEMENTS),
              "tool_orientation": one_of(TOOL_ORIENTATIONS)},
}


# =========================================================================== [[obstacles]] (issue #17)
# An array of tables, one per shape: not a section of SCHEMA (cdmp.app.obstacle_tables validates it).
#: ``[[obstacles]]`` keys every shape takes (``velocity`` m/s, constant; ``margin`` m, >= 0).
OBSTACLE_COMMON: dict[str, Validator] = {"velocity": vec3, "margin": num(nonneg=True, unit="m")}
#: ``shape`` -> key -> validator of one ``[[obstacles]]`` table (besides ``shape`` itself); the keys
#: are the arguments of ``cdmp.Sphere``, ``Capsule``, ``Box``, ``HalfSpace``.
OBSTACLE_SCHEMA: dict[str, dict[str, Validator]] = {
    "sphere": {"center": vec3, "radius": num(positive=True, unit="m"), **OBSTACLE_COMMON},
    "capsule": {"a": vec3, "b": vec3, "radius": num(positive=True, unit="m"), **OBSTACLE_COMMON},
    "box": {"lower": vec3, "upper": vec3, "keep": one_of(("out", "in")), **OBSTACLE_COMMON},
    "halfspace": {"normal": vec3, "offset": num(unit="m"), **OBSTACLE_COMMON},
}
#: The keys a table of each shape must give.
OBSTACLE_REQUIRED: dict[str, tuple[str, ...]] = {"sphere": ("center", "radius"), "capsule": ("a", "b", "radius"),
                                                 "box": ("lower", "upper"), "halfspace": ("normal", "offset")}
#: Most ``[[obstacles]]`` tables a problem may have (each adds rows to the per-step QP).
MAX_OBSTACLES = 64
