"""Constraint scenarios and what each limit bounds.

A scenario is one task the limits must hold for: the nominal task (demonstrated start and
goal at ``time_scale``) first, then every vertex and sample of a :class:`~cdmp.Envelope`.
"""

from __future__ import annotations

import numpy as np

from ...choices import NLP_NORMS
from ...errors import InvalidParameterError
from ...limits import LIMIT_UNITS, Envelope
from ...model.primitive import CompositeDMP
from ...validate import number, unit_quaternion, vector

__all__ = ["NORMS", "LIMIT_OUTPUTS", "POSITION_LIMITS", "ORIENTATION_LIMITS", "UNITS", "ORDER", "scenarios",
           "scenario_inputs", "rollout_kwargs"]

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


def scenarios(model: CompositeDMP, time_scale: float = 1.0, envelope: Envelope | None = None) -> list[dict]:
    """Constraint scenarios: the nominal task first, then the envelope's vertices and samples.

    Each is a dict with ``start_position``, ``goal_position`` (3,) m, ``time_scale`` and
    optionally ``start_orientation``, ``goal_orientation`` (4,) wxyz, and ``name``.

    Raises
    ------
    InvalidParameterError : a time scale is not > 0, or a scenario has a moving goal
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
        d["time_scale"] = number(d["time_scale"], f"scenario {d['name']}: time_scale", positive=True)
        gv = vector(d.get("goal_velocity"), 3, f"scenario {d['name']}: goal_velocity", error=InvalidParameterError)
        if gv is not None and gv.any():
            raise InvalidParameterError(
                f"scenario {d['name']}: moving goals are not supported by constrained fitting; "
                "use the safety filter (cdmp.Planner) for moving goals")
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


def rollout_kwargs(model: CompositeDMP, scen: dict) -> dict:
    """Keyword arguments of :meth:`CompositeDMP.rollout` for the task of ``scen``."""
    p0, g, q0, qg, k = scenario_inputs(model, scen)
    kw = dict(start_position=p0, goal_position=g, time_scale=k)
    if model.has_orientation:
        kw.update(start_orientation=q0, goal_orientation=qg)
    return kw
