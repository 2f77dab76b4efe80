"""Constraint scenarios, the envelope as a unit cube, and what each limit bounds.

A scenario is one task the limits must hold for: the nominal task (demonstrated start and
goal at ``time_scale``) first, then every vertex and sample of a :class:`~cdmp.Envelope`, then
the scenarios derived for the envelope's parts that have no vertices (:func:`derived`):

- ``goal_speed``: goals moving at ``goal_speed`` (the worst speed: the velocity output is
  ``p' = g' - z_p / tau``, so the goal's velocity adds to the DMP's) along the directions that
  matter, the warm start's peak-velocity and peak-acceleration directions and the
  displacement, each way, for a goal that moves ``kappa tau_d`` (as :func:`cdmp.certify` assumes)
  and one that moves throughout (``horizon kappa tau_d``); and at every vertex of the boxes,
  along that vertex's peak-velocity direction;
- ``goal_rotation``: goal orientations on the boundary of the cone, rotated by
  ``goal_rotation`` about the peak-angular-velocity axis, the orientation displacement's axis
  and their cross product, each way; and at every vertex, about its peak-angular-velocity axis.

What these miss, the dense verification finds: :class:`EnvelopeCube` maps the whole envelope
(boxes, time scales, the cone, the ball of goal velocities and the goal's motion time) to a
unit cube for seeded sampling and a compass search (:mod:`~cdmp.fitting.constrained.verify`).

A scenario is a dict with ``start_position``, ``goal_position`` (3,) m, ``time_scale`` and
optionally ``goal_orientation`` (4,) wxyz, ``goal_velocity`` (3,) m/s,
``goal_motion_duration`` s (default ``kappa tau_d`` for a moving goal) and ``name``.
"""

from __future__ import annotations

import numpy as np

from ... import quaternion as Q
from ...choices import NLP_NORMS
from ...errors import InvalidParameterError
from ...limits import LIMIT_UNITS, Envelope
from ...model.primitive import CompositeDMP
from ...validate import UNIT_TOL, number, unit_quaternion, vector

__all__ = ["NORMS", "LIMIT_OUTPUTS", "POSITION_LIMITS", "ORIENTATION_LIMITS", "UNITS", "ORDER", "scenarios",
           "derived", "scenario_inputs", "goal_motion", "on_grid", "rollout_kwargs", "rollout_duration",
           "EnvelopeCube", "describe"]

#: How a bound applies to a 3-vector: to its Euclidean norm, or to each component.
NORMS = NLP_NORMS
#: Limit name -> trajectory output it bounds.
LIMIT_OUTPUTS = {"linear_velocity": "velocity", "angular_velocity": "angular_velocity",
                 "linear_acceleration": "acceleration", "angular_acceleration": "angular_acceleration"}
POSITION_LIMITS = ("linear_velocity", "linear_acceleration")
ORIENTATION_LIMITS = ("angular_velocity", "angular_acceleration")
UNITS = LIMIT_UNITS
#: Time-derivative order of each limit's quantity (velocity 1, acceleration 2): how it scales
#: with the time scale.
ORDER = {"linear_velocity": 1, "angular_velocity": 1, "linear_acceleration": 2, "angular_acceleration": 2}
#: Two derived directions closer than this (cosine) are one.
SAME_DIRECTION = 0.995
#: Vertices that get their own derived moving / rotated-goal scenarios.
MAX_VERTEX_DERIVED = 16


def scenarios(model: CompositeDMP, time_scale: float = 1.0, envelope: Envelope | None = None,
              horizon: float = 1.5) -> list[dict]:
    """Constraint scenarios: the nominal task first, then the envelope's vertices, samples and
    derived scenarios (:func:`derived`).

    Raises
    ------
    InvalidParameterError : a time scale is not > 0, a malformed sample
    """
    out = [{"name": "nominal", "start_position": model.start_position, "goal_position": model.goal_position,
            "time_scale": float(time_scale)}]
    if envelope is not None:
        for i, v in enumerate(envelope.vertices(model.start_position, model.goal_position)):
            out.append({**v, "name": f"vertex{i}"})
        for i, v in enumerate(envelope.samples):
            out.append({"start_position": model.start_position, "goal_position": model.goal_position,
                        "time_scale": float(time_scale), **v, "name": f"sample{i}"})
    for d in out:
        _check(model, d)
    if envelope is not None:
        out += derived(model, envelope, horizon)
    return out


def _check(model: CompositeDMP, d: dict) -> None:
    nm = d.get("name", "scenario")
    d["time_scale"] = number(d.get("time_scale", 1.0), f"scenario {nm}: time_scale", positive=True)
    for k in ("goal_velocity",):
        if d.get(k) is not None:
            d[k] = vector(d[k], 3, f"scenario {nm}: {k}", error=InvalidParameterError)
    if d.get("goal_motion_duration") is not None:
        d["goal_motion_duration"] = number(d["goal_motion_duration"], f"scenario {nm}: goal_motion_duration",
                                           nonneg=True, unit="s")
    if d.get("goal_orientation") is not None:
        if not model.has_orientation:
            raise InvalidParameterError(f"scenario {nm}: goal_orientation given, but the model is position-only")
        q = vector(d["goal_orientation"], 4, f"scenario {nm}: goal_orientation", error=InvalidParameterError)
        if abs(np.linalg.norm(q) - 1.0) > UNIT_TOL:
            raise InvalidParameterError(f"scenario {nm}: goal_orientation must be a unit quaternion [w, x, y, z]")
        d["goal_orientation"] = q / np.linalg.norm(q)


def _unit(v: np.ndarray) -> np.ndarray | None:
    n = float(np.linalg.norm(v))
    return None if n < 1e-12 else v / n


def _directions(cands: list) -> list[np.ndarray]:
    """The distinct unit directions of ``cands`` (each way), in order."""
    out: list[np.ndarray] = []
    for c in cands:
        u = None if c is None else _unit(np.asarray(c, float))
        if u is None:
            continue
        for s in (u, -u):
            if all(float(s @ o) < SAME_DIRECTION for o in out):
                out.append(s)
    return out


def _peak_direction(y: np.ndarray) -> np.ndarray:
    return y[int(np.argmax(np.linalg.norm(y, axis=1)))]


def derived(model: CompositeDMP, envelope: Envelope, horizon: float = 1.5) -> list[dict]:
    """Scenarios for ``goal_speed`` and ``goal_rotation`` (see the module docstring), at the
    envelope's smallest time scale and the boxes' centres, from the model's own rollouts."""
    cube = EnvelopeCube(model, envelope, horizon)
    if cube.speed == 0 and cube.rotation == 0:
        return []
    k = envelope.time_scale[0]
    base = cube.centre(k)
    tr = model.rollout(dt=0.01, duration=horizon * k * model.tau_d,
                       **rollout_kwargs(model, {**base, "name": "derived"}))
    out = []
    if cube.speed > 0:
        cands = [_peak_direction(tr.velocity), _peak_direction(tr.acceleration),
                 base["goal_position"] - base["start_position"]]
        for i, u in enumerate(_directions(cands)):
            for j, T in enumerate((k * model.tau_d, horizon * k * model.tau_d)):
                out.append({**base, "goal_velocity": cube.speed * u, "goal_motion_duration": float(T),
                            "name": f"goal_speed{i}{'ab'[j]}"})
    if cube.rotation > 0:
        w = _peak_direction(tr.angular_velocity)
        axis = Q.to_rotation_vector(Q.multiply(base["goal_orientation"], Q.conjugate(model.start_orientation)))
        cands = [w, axis, None if _unit(w) is None or _unit(axis) is None else np.cross(w, axis)]
        for i, u in enumerate(_directions(cands + [np.eye(3)[0]])):
            out.append({**base, "goal_orientation": cube.rotated(u * cube.rotation), "name": f"goal_rotation{i}"})
    # at every vertex of the boxes (at most MAX_VERTEX_DERIVED): the goal moving along, and the
    # goal rotated about, that vertex's own peak direction
    verts = envelope.vertices(model.start_position, model.goal_position)
    if len(verts) > 1:
        for i, v in enumerate(verts[:MAX_VERTEX_DERIVED]):
            sc = {**base, **v}
            tv = model.rollout(dt=0.01, duration=horizon * v["time_scale"] * model.tau_d,
                               **rollout_kwargs(model, {**sc, "name": "derived"}))
            if cube.speed > 0 and _unit(_peak_direction(tv.velocity)) is not None:
                out.append({**sc, "goal_velocity": cube.speed * _unit(_peak_direction(tv.velocity)),
                            "goal_motion_duration": horizon * v["time_scale"] * model.tau_d,
                            "name": f"vertex{i}_goal_speed"})
            if cube.rotation > 0 and _unit(_peak_direction(tv.angular_velocity)) is not None:
                out.append({**sc, "goal_orientation": cube.rotated(_unit(_peak_direction(tv.angular_velocity))
                                                                   * cube.rotation),
                            "name": f"vertex{i}_goal_rotation"})
    return out


def scenario_inputs(model: CompositeDMP, scen: dict
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, float]:
    """Start and goal of a scenario (defaults: the demonstration's), validated.

    Returns
    -------
    p0, g : (3,) m; q0, qg : (4,) unit quaternions wxyz (None without orientation); time_scale
    """
    nm = scen.get("name", "scenario")
    p0 = vector(scen.get("start_position"), 3, f"{nm}: start_position", model.start_position)
    g = vector(scen.get("goal_position"), 3, f"{nm}: goal_position", model.goal_position)
    q0 = qg = None
    if model.has_orientation:
        q0 = unit_quaternion(scen.get("start_orientation"), f"{nm}: start_orientation", model.start_orientation)
        qg = unit_quaternion(scen.get("goal_orientation"), f"{nm}: goal_orientation", model.goal_orientation)
    return p0, g, q0, qg, number(scen.get("time_scale"), f"{nm}: time_scale", positive=True)


def goal_motion(model: CompositeDMP, scen: dict) -> tuple[np.ndarray, float | None]:
    """The goal's velocity (3,) m/s and how long it moves (None: a still goal)."""
    gd = np.zeros(3) if scen.get("goal_velocity") is None else np.asarray(scen["goal_velocity"], float)
    if not gd.any():
        return gd, None
    T = scen.get("goal_motion_duration")
    return gd, float(scen["time_scale"]) * model.tau_d if T is None else float(T)


def on_grid(model: CompositeDMP, scen: dict, dt: float) -> dict:
    """``scen`` with its goal's motion time (default ``kappa tau_d``) rounded to a multiple of
    ``dt``: the goal then stops at a sample, where the sampled velocity jumps from ``v + g'`` to
    ``v`` (otherwise the step that crosses the stop reports the average goal velocity)."""
    gd, T = goal_motion(model, scen)
    if T is None:
        return dict(scen)
    return {**scen, "goal_motion_duration": max(1, round(T / dt)) * dt}


def rollout_duration(model: CompositeDMP, scen: dict, tau0: float, horizon: float) -> float:
    """s a scenario is constrained and verified over: ``horizon tau_0`` plus the goal's motion."""
    _, T = goal_motion(model, scen)
    return horizon * tau0 + (T or 0.0)


def rollout_kwargs(model: CompositeDMP, scen: dict) -> dict:
    """Keyword arguments of :meth:`CompositeDMP.rollout` for the task of ``scen``."""
    p0, g, q0, qg, k = scenario_inputs(model, scen)
    kw = dict(start_position=p0, goal_position=g, time_scale=k)
    if model.has_orientation:
        kw.update(start_orientation=q0, goal_orientation=qg)
    gd, T = goal_motion(model, scen)
    if T is not None:
        kw.update(goal_velocity=gd, goal_motion_duration=T)
    return kw


def describe(scen: dict) -> str:
    """A scenario in one line, for messages."""
    parts = [f"{scen.get('name', 'scenario')}: start {np.round(scen['start_position'], 4).tolist()}",
             f"goal {np.round(scen['goal_position'], 4).tolist()}", f"time_scale {scen['time_scale']:.4g}"]
    if scen.get("goal_orientation") is not None:
        parts.append(f"goal_orientation {np.round(scen['goal_orientation'], 4).tolist()}")
    if scen.get("goal_velocity") is not None and np.any(scen["goal_velocity"]):
        parts.append(f"goal_velocity {np.round(scen['goal_velocity'], 4).tolist()} m/s for "
                     f"{scen.get('goal_motion_duration', 'kappa tau_d')} s")
    return ", ".join(parts)


class EnvelopeCube:
    """The whole envelope as a unit cube ``[0, 1]^k``, for seeded sampling and a compass search.

    Coordinates (only those the envelope varies): the start box's and the goal box's axes, the
    time scale, the goal rotation (a rotation vector: the cube ``[-1, 1]^3`` projected onto the
    unit ball, times ``goal_rotation``), the goal velocity (the same map, times ``goal_speed``)
    and the goal's motion time (``[0, horizon kappa tau_d]``).
    """

    def __init__(self, model: CompositeDMP, env: Envelope, horizon: float = 1.5) -> None:
        self.model, self.env, self.horizon = model, env, float(horizon)
        box = lambda b, p: (np.asarray(p, float), np.asarray(p, float)) if b is None else (b[0], b[1])
        self.p_lo, self.p_hi = box(env.start_box, model.start_position)
        self.g_lo, self.g_hi = box(env.goal_box, model.goal_position)
        self.rotation = env.goal_rotation if model.has_orientation else 0.0
        self.speed = env.goal_speed
        self.dims = [("p", i) for i in range(3) if self.p_hi[i] > self.p_lo[i]]
        self.dims += [("g", i) for i in range(3) if self.g_hi[i] > self.g_lo[i]]
        if env.time_scale[1] > env.time_scale[0]:
            self.dims.append(("k", 0))
        if self.rotation > 0:
            self.dims += [("r", i) for i in range(3)]
        if self.speed > 0:
            self.dims += [("v", i) for i in range(3)] + [("t", 0)]
        self.k = len(self.dims)

    def rotated(self, r: np.ndarray) -> np.ndarray:
        """The nominal goal orientation rotated by the rotation vector ``r`` (as :func:`cdmp.certify`)."""
        return Q.multiply(Q.from_rotation_vector(np.asarray(r, float)), self.model.goal_orientation)

    def centre(self, time_scale: float) -> dict:
        """The boxes' centres at ``time_scale``, nominal goal orientation, still goal."""
        sc = {"start_position": 0.5 * (self.p_lo + self.p_hi), "goal_position": 0.5 * (self.g_lo + self.g_hi),
              "time_scale": float(time_scale)}
        if self.model.has_orientation:
            sc["goal_orientation"] = np.asarray(self.model.goal_orientation, float)
        return sc

    def scenario(self, u: np.ndarray, name: str = "probe") -> dict:
        """The scenario at unit coordinates ``u`` (k,)."""
        k0, k1 = self.env.time_scale
        sc = self.centre(k0)
        r, v, tf = np.zeros(3), np.zeros(3), 1.0 / self.horizon
        for (kind, i), ui in zip(self.dims, np.clip(u, 0.0, 1.0)):
            if kind == "p":
                sc["start_position"][i] = self.p_lo[i] + (self.p_hi[i] - self.p_lo[i]) * ui
            elif kind == "g":
                sc["goal_position"][i] = self.g_lo[i] + (self.g_hi[i] - self.g_lo[i]) * ui
            elif kind == "k":
                sc["time_scale"] = float(k0 + (k1 - k0) * ui)
            elif kind == "r":
                r[i] = 2 * ui - 1
            elif kind == "v":
                v[i] = 2 * ui - 1
            else:
                tf = float(ui)
        if self.rotation > 0:
            sc["goal_orientation"] = self.rotated(_into_ball(r) * self.rotation)
        if self.speed > 0:
            sc["goal_velocity"] = _into_ball(v) * self.speed
            sc["goal_motion_duration"] = tf * self.horizon * sc["time_scale"] * self.model.tau_d
        sc["name"] = name
        return sc

    def random(self, rng: np.random.Generator, n: int) -> list[np.ndarray]:
        """``n`` seeded points where the peaks usually are, and inside: the first half at
        random corners of the boxes and time scales, with the goal velocity and rotation on
        their spheres and the goal moving ``kappa tau_d`` or throughout; the second half
        uniform in the cube, every other one with the velocity and rotation on their spheres."""
        if self.k == 0:
            return []
        kinds = np.array([kd for kd, _ in self.dims])
        ball = {kd: np.nonzero(kinds == kd)[0] for kd in ("r", "v")}
        out = []
        for i in range(n):
            corner = i < n // 2
            u = rng.random(self.k)
            if corner:
                box = np.isin(kinds, ("p", "g", "k"))
                u[box] = rng.random(int(box.sum())) < 0.5
                u[kinds == "t"] = 1.0 if rng.random() < 0.5 else 1.0 / self.horizon
            if corner or i % 2 == 0:
                for j in ball.values():
                    if j.size:
                        c = rng.normal(size=3)
                        u[j] = 0.5 * (c / np.linalg.norm(c) + 1)
            out.append(u)
        return out


    def aligned(self, model: CompositeDMP, cap: int = 8) -> list[np.ndarray]:
        """Points where ``model``'s peaks are likely: at box corners (at most ``cap``, smallest
        time scale), the goal moving throughout along that corner's still-goal peak-velocity
        direction and rotated about its peak-angular-velocity axis (``p' = g' - z_p / tau``:
        the goal's velocity adds to the DMP's), along the diagonals that grow or shrink every
        axis of the displacement (the diagonal spatial scaling) and toward the start, each
        combined with the goal rotated about the peak axis, toward and away from the start
        orientation (tau follows ``|W e|``, position and rotation together)."""
        if self.k == 0 or (self.speed == 0 and self.rotation == 0):
            return []
        kinds = [kd for kd, _ in self.dims]
        box = [j for j, kd in enumerate(kinds) if kd in ("p", "g")]
        out = []
        for n in range(min(cap, 2 ** len(box))):
            u = np.full(self.k, 0.5)
            for b, j in enumerate(box):
                u[j] = float((n >> b) & 1)
            for j, kd in enumerate(kinds):
                if kd in ("k", "t"):
                    u[j] = 0.0 if kd == "k" else 1.0
            still = dict(self.scenario(u))
            still.pop("goal_velocity", None)
            if self.rotation > 0:
                still["goal_orientation"] = np.asarray(model.goal_orientation, float)
            tr = model.rollout(dt=0.01, duration=self.horizon * still["time_scale"] * model.tau_d,
                               **rollout_kwargs(model, still))
            jv = [i for i, k2 in enumerate(kinds) if k2 == "v"]
            jr = [i for i, k2 in enumerate(kinds) if k2 == "r"]
            dv = _unit(_peak_direction(tr.velocity))
            dr = None if tr.angular_velocity is None else _unit(_peak_direction(tr.angular_velocity))
            # and the diagonals that grow (or shrink) every axis of the displacement (with the
            # diagonal spatial scaling S_ii = d_i / d_demo_i each axis' forcing term scales), the
            # goal moving toward the start (a smaller |W e|: a smaller tau, a faster motion), the
            # goal rotated toward or away from the start orientation (the same through tau)
            d = still["goal_position"] - still["start_position"]
            cv = [dv, _unit(np.sign(d)), _unit(-np.sign(d)), _unit(-d)]
            cr = [None]
            if self.rotation > 0:
                axis = _unit(Q.to_rotation_vector(Q.multiply(still["goal_orientation"],
                                                              Q.conjugate(model.start_orientation))))
                cr = [dr] + ([] if axis is None else [-axis, axis])
            for cand_v in (cv if jv else [None]):
                for cand_r in cr:
                    c = u.copy()
                    if jv and cand_v is not None:
                        c[jv] = 0.5 * (cand_v + 1)
                    if jr and cand_r is not None:
                        c[jr] = 0.5 * (cand_r + 1)
                    out.append(c)
        return out


def _into_ball(v: np.ndarray) -> np.ndarray:
    """``v`` projected onto the unit ball."""
    nv = float(np.linalg.norm(v))
    return v / nv if nv > 1 else v
