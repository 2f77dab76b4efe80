"""The tasks certification rolls out: the nominal task, the envelope as a unit cube, extra samples.

A scenario is a dict (see :mod:`cdmp.verification.rollouts`): ``start_position``,
``goal_position``, ``time_scale`` and optionally ``goal_orientation``, ``goal_velocity``, ``tau``.
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass

import numpy as np

from .. import quaternion as Q
from ..errors import InvalidParameterError
from ..limits import Envelope
from ..model.primitive import CompositeDMP
from ..validate import UNIT_TOL, number, unit_quaternion, vector

__all__ = ["Nominal", "nominal_task", "EnvelopeSpace", "extra_scenario", "box_or_point", "distance_to_box",
           "scenario_key", "scenario_json", "NOMINAL_KEYS", "BALL_DIRECTIONS", "BALL_KINDS"]

#: Unit directions put on the surface of a ball of the envelope (goal rotation, goal velocity):
#: the 6 axis directions and the 8 cube corners mapped onto the sphere.
BALL_DIRECTIONS = tuple([s * np.eye(3)[i] for i in range(3) for s in (1.0, -1.0)]
                        + [np.array(c, float) / np.sqrt(3.0) for c in itertools.product((1, -1), repeat=3)])
#: The ball-valued coordinates of :class:`EnvelopeSpace`: goal rotation and goal velocity.
BALL_KINDS = ("r", "v")

#: Keys of the ``nominal`` task of :func:`cdmp.certify`, with their lengths.
NOMINAL_KEYS = {"start_position": 3, "goal_position": 3, "start_orientation": 4, "goal_orientation": 4}


@dataclass
class Nominal:
    """The task the envelope is centred on (orientations None for a position-only model)."""

    start_position: np.ndarray
    goal_position: np.ndarray
    start_orientation: np.ndarray | None
    goal_orientation: np.ndarray | None

    def to_dict(self) -> dict:
        """JSON-ready lists (None kept)."""
        return {k: (None if v is None else np.asarray(v).tolist()) for k, v in asdict(self).items()}


def nominal_task(model: CompositeDMP, nominal: dict | None) -> Nominal:
    """The validated nominal task: ``nominal``'s entries, the demonstration's where missing.

    Raises
    ------
    InvalidParameterError : an unknown key, a malformed vector or quaternion, or an orientation
        for a position-only model.
    """
    nominal = dict(nominal or {})
    unknown = set(nominal) - set(NOMINAL_KEYS)
    if unknown:
        raise InvalidParameterError(f"nominal: unknown key(s) {sorted(unknown)}; valid: {', '.join(NOMINAL_KEYS)}")
    out = {}
    for k, n in NOMINAL_KEYS.items():
        v = nominal.get(k)
        if v is None:
            v = getattr(model, k)
        elif k.endswith("orientation") and not model.has_orientation:
            raise InvalidParameterError(f"nominal {k} given, but this is a position-only model")
        if v is not None:
            name = f"nominal {k}"
            v = (unit_quaternion(v, name, error=InvalidParameterError) if n == 4
                 else vector(v, n, name, error=InvalidParameterError))
        out[k] = v
    return Nominal(**out)


def extra_scenario(model: CompositeDMP, extra: dict, k0: float, nom: Nominal) -> dict:
    """A scenario from one of ``Envelope.samples`` (missing keys: the nominal task, ``k0``).

    Raises
    ------
    InvalidParameterError : a malformed entry.
    """
    E = InvalidParameterError
    sc = {"start_position": vector(extra.get("start_position"), 3, "envelope sample start_position",
                                   nom.start_position, error=E),
          "goal_position": vector(extra.get("goal_position"), 3, "envelope sample goal_position",
                                  nom.goal_position, error=E),
          "time_scale": number(extra.get("time_scale", k0), "envelope sample time_scale", positive=True)}
    if extra.get("goal_velocity") is not None:
        sc["goal_velocity"] = vector(extra["goal_velocity"], 3, "envelope sample goal_velocity", error=E)
    if model.has_orientation and extra.get("goal_orientation") is not None:
        q = vector(extra["goal_orientation"], 4, "envelope sample goal_orientation", error=E)
        if abs(np.linalg.norm(q) - 1.0) > UNIT_TOL:
            raise E(f"envelope sample goal_orientation must be a unit quaternion [w, x, y, z], got {q}")
        sc["goal_orientation"] = q
    return _in_key_order(sc)


def _in_key_order(sc: dict) -> dict:
    order = ("start_position", "goal_position", "time_scale", "goal_orientation", "goal_velocity")
    return {k: sc[k] for k in order if k in sc}


def box_or_point(box: tuple | None, point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)`` of ``box``, or the degenerate box at ``point`` when ``box`` is None."""
    if box is None:
        v = np.asarray(point, float)
        return v.copy(), v.copy()
    return np.asarray(box[0], float), np.asarray(box[1], float)


def distance_to_box(lo: np.ndarray, hi: np.ndarray) -> float:
    """Smallest ``|d|`` over the box ``[lo, hi]``."""
    c = np.clip(0.0, lo, hi)
    return float(np.linalg.norm(c))


def scenario_key(sc: dict) -> np.ndarray:
    """A scenario's values as one flat vector (keys sorted), to compare scenarios."""
    return np.concatenate([np.atleast_1d(np.asarray(v, float)).ravel() for k, v in sorted(sc.items())])


def scenario_json(sc: dict) -> dict:
    """A scenario with its arrays as lists."""
    return {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in sc.items()}


class EnvelopeSpace:
    """The envelope as a unit cube ``[0, 1]^k`` (for sampling and search).

    Coordinates: non-degenerate axes of the start box and the goal box, the time scale
    (when a range), the goal rotation (rotation vector in the ball of radius ``goal_rotation``,
    cube mapped then projected onto the ball) and the goal velocity (ball of radius
    ``goal_speed``, same map).

    Attributes
    ----------
    dims : list of ``(kind, axis)``, kind ``"p"`` start, ``"g"`` goal, ``"k"`` time scale,
        ``"r"`` goal rotation, ``"v"`` goal velocity
    k : the number of coordinates
    """

    def __init__(self, model: CompositeDMP, env: Envelope, nominal: Nominal) -> None:
        self.model, self.env, self.nom = model, env, nominal
        self.p_lo, self.p_hi = box_or_point(env.start_box, nominal.start_position)
        self.g_lo, self.g_hi = box_or_point(env.goal_box, nominal.goal_position)
        self.dims = [("p", i) for i in range(3) if self.p_hi[i] > self.p_lo[i]]
        self.dims += [("g", i) for i in range(3) if self.g_hi[i] > self.g_lo[i]]
        k0, k1 = env.time_scale
        if k1 > k0:
            self.dims.append(("k", 0))
        self.rot = model.has_orientation and env.goal_rotation > 0
        if self.rot:
            self.dims += [("r", i) for i in range(3)]
        if env.goal_speed > 0:
            self.dims += [("v", i) for i in range(3)]
        self.k = len(self.dims)

    def scenario(self, u: np.ndarray) -> dict:
        """The scenario at unit coordinates ``u`` (k,)."""
        env = self.env
        p = 0.5 * (self.p_lo + self.p_hi)
        g = 0.5 * (self.g_lo + self.g_hi)
        if env.start_box is None:
            p = self.nom.start_position.copy()
        if env.goal_box is None:
            g = self.nom.goal_position.copy()
        (k0, k1), kap = env.time_scale, env.time_scale[0]
        r, v = np.zeros(3), np.zeros(3)
        for (kind, i), ui in zip(self.dims, u):
            if kind == "p":
                p[i] = self.p_lo[i] + (self.p_hi[i] - self.p_lo[i]) * ui
            elif kind == "g":
                g[i] = self.g_lo[i] + (self.g_hi[i] - self.g_lo[i]) * ui
            elif kind == "k":
                kap = k0 + (k1 - k0) * ui
            elif kind == "r":
                r[i] = env.goal_rotation * (2 * ui - 1)
            else:
                v[i] = env.goal_speed * (2 * ui - 1)
        sc = {"start_position": p, "goal_position": g, "time_scale": float(kap)}
        if self.model.has_orientation:
            sc["goal_orientation"] = Q.multiply(Q.from_rotation_vector(_into_ball(r, env.goal_rotation)),
                                                self.nom.goal_orientation)
        if env.goal_speed > 0:
            sc["goal_velocity"] = _into_ball(v, env.goal_speed)
        return sc

    def neutral(self) -> np.ndarray:
        """Unit coordinates of the nominal-ish scenario: box centres, kappa_min, no rotation, still goal."""
        u = np.full(self.k, 0.5)
        for j, (kind, _) in enumerate(self.dims):
            if kind == "k":
                u[j] = 0.0
        return u

    def corner_points(self, cap: int = 64) -> list[np.ndarray]:
        """Corners of the position dims (others neutral), at most ``cap``."""
        pos = [j for j, (kind, _) in enumerate(self.dims) if kind in "pg"]
        out = []
        for bits in itertools.product((0.0, 1.0), repeat=len(pos)):
            u = self.neutral()
            u[pos] = bits
            out.append(u)
            if len(out) >= cap:
                break
        return out

    # ---- the balls of goal rotations and goal velocities ------------------------------------
    def ball(self, kind: str) -> list[int]:
        """The 3 coordinates of ball ``kind`` (``"r"`` or ``"v"``; empty when the envelope has none)."""
        return [j for j, (kd, _) in enumerate(self.dims) if kd == kind]

    def radius(self, kind: str) -> float:
        """The radius of ball ``kind``: ``goal_rotation`` (rad) or ``goal_speed`` (m/s)."""
        return self.env.goal_rotation if kind == "r" else self.env.goal_speed

    def canonical(self, u: np.ndarray) -> np.ndarray:
        """The unit coordinates of the same scenario whose ball parts lie inside their balls.

        :meth:`scenario` projects each ball part onto its ball, so every cube point outside it
        stands for a point of the sphere; the canonical point is that point of the sphere (a
        compass step from it moves along the surface, or inward). ``u`` is clipped to the cube.
        """
        u = np.clip(np.asarray(u, float), 0.0, 1.0)
        for kind in BALL_KINDS:
            idx = self.ball(kind)
            if idx:
                c = 2.0 * u[idx] - 1.0
                n = float(np.linalg.norm(c))
                if n > 1.0:
                    u[idx] = 0.5 * (c / n + 1.0)
        return u

    def on_ball(self, u: np.ndarray, kind: str, direction: np.ndarray, fraction: float = 1.0) -> np.ndarray:
        """``u`` with ball ``kind`` at ``fraction`` of its radius along ``direction`` (a copy)."""
        u = np.array(u, float)
        d = np.asarray(direction, float)
        u[self.ball(kind)] = 0.5 * (fraction * d / np.linalg.norm(d) + 1.0)
        return u

    def on_surface(self, u: np.ndarray, kind: str) -> np.ndarray | None:
        """``u`` with ball ``kind`` pushed radially onto its sphere (None: already there, or at the centre)."""
        c = 2.0 * np.asarray(u, float)[self.ball(kind)] - 1.0
        n = float(np.linalg.norm(c))
        if n < 1e-12 or n >= 1.0 - 1e-12:
            return None
        return self.on_ball(u, kind, c)

    def boundary_points(self, directions: dict[str, list[np.ndarray]] | None = None
                        ) -> tuple[list[np.ndarray], list[str]]:
        """Neutral points with one ball on its sphere: along :data:`BALL_DIRECTIONS` and along
        ``directions[kind]`` (extra directions per ball; zero vectors are skipped), and the
        ball (``"r"`` or ``"v"``) each point is on."""
        out, kinds = [], []
        for kind in BALL_KINDS:
            if not self.ball(kind):
                continue
            extra = [d for d in (directions or {}).get(kind, []) if np.linalg.norm(d) > 1e-12]
            for d in list(BALL_DIRECTIONS) + extra:
                out.append(self.on_ball(self.neutral(), kind, d))
                kinds.append(kind)
        return out, kinds

    def key(self, u: np.ndarray) -> tuple:
        """A hashable key of the scenario at ``u`` (its canonical coordinates, rounded)."""
        return tuple(np.round(self.canonical(u), 12))


def _into_ball(v: np.ndarray, radius: float) -> np.ndarray:
    """``v`` projected onto the ball of ``radius`` (in place)."""
    nv = np.linalg.norm(v)
    if nv > radius:
        v *= radius / nv
    return v
