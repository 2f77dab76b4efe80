"""Safety limits and task envelopes (plain validated data)."""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from .errors import InvalidParameterError
from .validate import number, vector

__all__ = ["Limits", "Envelope", "LIMIT_UNITS"]

#: Limit name -> SI unit.
LIMIT_UNITS = {"linear_velocity": "m/s", "angular_velocity": "rad/s", "linear_acceleration": "m/s²",
               "angular_acceleration": "rad/s²", "linear_jerk": "m/s³", "angular_jerk": "rad/s³"}


def _positive_or_none(name: str, v):
    if v is None:
        return None
    return number(v, f"{name} (None for no limit)", positive=True, unit=LIMIT_UNITS.get(name, ""))


@dataclass(frozen=True)
class Limits:
    """Bounds on the generated motion (SI units; ``None`` = unbounded).

    Parameters
    ----------
    linear_velocity : m/s, bound on the Euclidean norm ``|p'|``
    angular_velocity : rad/s, bound on ``|omega|``
    linear_acceleration : m/s², bound on ``|p''|`` (Euclidean norm)
    angular_acceleration : rad/s², bound on ``|omega'|``
    linear_jerk : m/s³, bound on the norm of the third derivative of ``p``
    angular_jerk : rad/s³, bound on ``|omega''|``
    joint_acceleration : rad/s², bound on each joint's ``|q''|`` (one number for every joint, or
        one per joint), enforced by a planner with a ``robot`` (:mod:`cdmp.online.robot_planner`)
        on the differences of its joint velocities. It is not a Cartesian bound: :meth:`items`
        and :meth:`to_dict` (what certification and the Cartesian metrics read) leave it out;
        :meth:`joint_acceleration_array` gives it per joint.

    The planner enforces every bound on the poses it emits (the executed-reference contract of
    :class:`cdmp.Planner`): velocities are first differences of the positions, accelerations
    and jerks their second and third differences.
    """

    linear_velocity: float | None = None
    angular_velocity: float | None = None
    linear_acceleration: float | None = None
    angular_acceleration: float | None = None
    linear_jerk: float | None = None
    angular_jerk: float | None = None
    joint_acceleration: float | tuple | None = None

    def __post_init__(self):
        for k in LIMIT_UNITS:
            object.__setattr__(self, k, _positive_or_none(k, getattr(self, k)))
        ja = self.joint_acceleration
        if ja is not None:
            if np.ndim(ja) == 0:
                ja = _positive_or_none("joint_acceleration", ja)
            else:
                try:
                    vals = [float(v) for v in np.ravel(np.asarray(ja, dtype=float))]
                except (TypeError, ValueError):
                    raise InvalidParameterError(f"joint_acceleration must be a number or one number per "
                                                f"joint (rad/s²), got {ja!r:.80}") from None
                if not vals:
                    raise InvalidParameterError("joint_acceleration: give one number (rad/s²) or one per joint")
                ja = tuple(_positive_or_none("joint_acceleration", v) for v in vals)
            object.__setattr__(self, "joint_acceleration", ja)

    def joint_acceleration_array(self, n: int) -> np.ndarray | None:
        """The joint acceleration bound as ``(n,)`` rad/s² (None when not set).

        Raises
        ------
        InvalidParameterError : a per-joint bound with a number of entries other than ``n``
        """
        ja = self.joint_acceleration
        if ja is None:
            return None
        if np.ndim(ja) == 0:
            return np.full(n, float(ja))
        if len(ja) != n:
            raise InvalidParameterError(f"joint_acceleration has {len(ja)} entries but the robot has {n} joints; "
                                        f"give one number for every joint or exactly {n}")
        return np.array(ja, dtype=float)

    def items(self) -> list[tuple[str, float]]:
        """``(name, bound)`` for every bound that is set."""
        return [(k, getattr(self, k)) for k in LIMIT_UNITS if getattr(self, k) is not None]

    def to_dict(self) -> dict:
        """The Cartesian bounds that are set (``joint_acceleration`` is left out: see the class)."""
        return dict(self.items())

    @classmethod
    def from_dict(cls, d: dict) -> Limits:
        if not isinstance(d, dict):
            raise InvalidParameterError(f"limits must be a table of bounds, got {type(d).__name__}")
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise InvalidParameterError(f"unknown limit(s) {sorted(unknown)}; "
                                        f"valid: {sorted(cls.__dataclass_fields__)}")
        return cls(**d)


def _box(name: str, b):
    if b is None:
        return None
    try:
        lower, upper = b
    except (TypeError, ValueError):
        raise InvalidParameterError(f"{name} must be (lower (3,), upper (3,)), got {b!r:.80}") from None
    lo = vector(lower, 3, f"{name} lower corner", error=InvalidParameterError)
    hi = vector(upper, 3, f"{name} upper corner", error=InvalidParameterError)
    if (hi < lo).any():
        raise InvalidParameterError(f"{name}: need lower <= upper, got {lo} / {hi}")
    return lo, hi


@dataclass(frozen=True)
class Envelope:
    """A set of tasks: boxes of start and goal positions, a cone of goal orientations,
    a range of time scales and a goal speed.

    Parameters
    ----------
    start_box, goal_box : (lower (3,), upper (3,)) absolute positions in m, or None (nominal)
    goal_rotation : rad, half-angle of the cone of goal orientations around the nominal one
    time_scale : (min, max) of kappa, or a single value
    goal_speed : m/s, largest speed of a moving goal
    samples : extra scenarios as dicts with keys of :meth:`scenarios`
    """

    start_box: tuple | None = None
    goal_box: tuple | None = None
    goal_rotation: float = 0.0
    time_scale: tuple | float = (1.0, 1.0)
    goal_speed: float = 0.0
    samples: tuple = field(default_factory=tuple)

    def __post_init__(self):
        object.__setattr__(self, "start_box", _box("start_box", self.start_box))
        object.__setattr__(self, "goal_box", _box("goal_box", self.goal_box))
        ts = self.time_scale
        ts = (ts, ts) if np.isscalar(ts) else tuple(ts)
        if len(ts) != 2:
            raise InvalidParameterError(f"time_scale must be (min, max) or one number, got {ts}")
        ts = tuple(number(v, "time_scale", positive=True) for v in ts)
        if ts[0] > ts[1]:
            raise InvalidParameterError(f"time_scale must be (min, max) with min <= max, got {ts}")
        object.__setattr__(self, "time_scale", ts)
        for k in ("goal_rotation", "goal_speed"):
            object.__setattr__(self, k, number(getattr(self, k), k, nonneg=True))
        if self.goal_rotation > np.pi:
            raise InvalidParameterError(f"goal_rotation must be <= pi rad, got {self.goal_rotation}")
        object.__setattr__(self, "samples", tuple(dict(s) for s in self.samples))

    @classmethod
    def from_demonstrations(cls, demos) -> Envelope:
        """The envelope of tasks that several demonstrations of one skill span.

        - ``start_box`` / ``goal_box``: the smallest boxes holding every demonstration's start /
          goal position;
        - ``goal_rotation``: the largest angle between a demonstration's goal orientation and
          their mean (:func:`cdmp.quaternion.mean`, the goal of ``cdmp.fit(demos)``); 0 without
          orientation;
        - ``time_scale``: ``(min, max)`` of each duration over the mean duration (the ``tau_d`` of
          ``cdmp.fit(demos)``);
        - ``goal_speed``: 0 (demonstrations have a goal at rest).

        Parameters
        ----------
        demos : list of cdmp.Demonstration (or one)
        """
        from . import quaternion as Q
        from .demonstration import Demonstration
        if isinstance(demos, Demonstration):
            demos = [demos]
        if not isinstance(demos, (list, tuple)) or not demos or \
                not all(isinstance(d, Demonstration) for d in demos):
            raise InvalidParameterError("demos must be a non-empty list of cdmp.Demonstration, got "
                                        f"{type(demos).__name__}")
        p0 = np.array([d.position[0] for d in demos])
        g = np.array([d.position[-1] for d in demos])
        rot = 0.0
        if all(d.has_orientation for d in demos):
            qg = np.array([d.orientation[-1] for d in demos])
            rot = float(min(Q.angle_between(qg, Q.mean(qg)).max(), np.pi))
        dur = np.array([d.duration for d in demos])
        k = dur / dur.mean()
        return cls(start_box=(p0.min(0), p0.max(0)), goal_box=(g.min(0), g.max(0)), goal_rotation=rot,
                   time_scale=(float(k.min()), float(k.max())))

    def vertices(self, nominal_start: npt.ArrayLike, nominal_goal: npt.ArrayLike) -> list[dict]:
        """Corner scenarios: every combination of box corners and time-scale extremes.

        Each scenario is ``{"start_position", "goal_position", "time_scale"}``.
        Orientation and goal speed are not enumerated here (they are not linear parts).
        """
        def corners(box, nominal):
            if box is None:
                return [np.asarray(nominal, float)]
            lo, hi = box
            return [np.where(np.array(c, bool), hi, lo) for c in itertools.product((0, 1), repeat=3)]
        ks = sorted(set(self.time_scale))
        out = []
        for p0 in corners(self.start_box, nominal_start):
            for g in corners(self.goal_box, nominal_goal):
                for k in ks:
                    out.append({"start_position": p0, "goal_position": g, "time_scale": k})
        return out

    def sample(self, rng: np.random.Generator, n: int, nominal_start: npt.ArrayLike,
               nominal_goal: npt.ArrayLike) -> list[dict]:
        """``n`` uniform random scenarios from inside the boxes and the time-scale range."""
        def draw(box, nominal):
            if box is None:
                return np.tile(np.asarray(nominal, float), (n, 1))
            lo, hi = box
            return lo + (hi - lo) * rng.random((n, 3))
        P0, G = draw(self.start_box, nominal_start), draw(self.goal_box, nominal_goal)
        K = self.time_scale[0] + (self.time_scale[1] - self.time_scale[0]) * rng.random(n)
        return [{"start_position": P0[i], "goal_position": G[i], "time_scale": float(K[i])}
                for i in range(n)]

    def to_dict(self) -> dict:
        d = {"goal_rotation": self.goal_rotation, "time_scale": list(self.time_scale),
             "goal_speed": self.goal_speed}
        for k in ("start_box", "goal_box"):
            b = getattr(self, k)
            d[k] = None if b is None else [b[0].tolist(), b[1].tolist()]
        return d
