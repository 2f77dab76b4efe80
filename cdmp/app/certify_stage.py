"""The certify stage: the ``certificate`` section of the report.

A *certifier* is a function ``certifier(model, limits, envelope, *, problem, trajectory)``
returning a dict or an object with ``holds, method, margin`` (converted by
:func:`certificate_section`). Two are provided:

:func:`library_certifier` (the default)
    :func:`cdmp.certify` of the problem's task and envelope, with the task's filter: under
    ``qp``/``temporal`` the bounds hold by construction and the section also holds the
    certificate of the unfiltered DMP (key ``dmp``). Its ``margin`` is ``1 - peak / limit``.
:func:`nominal_rollout_check`
    A placeholder that only checks the peaks of the one planned trajectory at its samples
    (``"method": "nominal-rollout-check"``; ``margin`` is ``bound - peak``): evidence, not a
    certificate over the envelope.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import InvalidParameterError
from ..limits import Envelope, Limits
from ..model.primitive import CompositeDMP
from ..model.trajectory import Trajectory
from ..verification.certificate import FILTER_ONLY_LIMITS
from ..verification.certify import certify
from .certify_obstacles import add_obstacle_verdicts
from .metrics import LIMIT_TOLERANCE, limit_series
from .plan_stage import rollout_planner
from .problem import Problem, no_progress

__all__ = ["certify_stage", "library_certifier", "nominal_rollout_check", "certificate_section",
           "task_envelope", "CertifierFunction"]

#: ``certifier(model, limits, envelope, *, problem, trajectory) -> dict | certificate``.
CertifierFunction = Callable[..., Any]
#: Filters under which the executed motion is bounded by construction.
_FILTERED = ("qp", "temporal")



def nominal_rollout_check(model: CompositeDMP, limits: Limits, envelope: Envelope | None = None, *,
                          problem: Problem | None = None, trajectory: Trajectory | None = None) -> dict:
    """Placeholder verdict: the peaks of the nominal plan against the limits.

    This checks only the one planned trajectory (sampled at ``dt``), not the envelope, and does
    not bound inter-sample excursions, so it is evidence, not a certificate; the result says so
    (``"method": "nominal-rollout-check"``, ``envelope_checked: false``).

    Returns
    -------
    dict with ``holds`` (bool), ``method``, ``peak`` and ``margin`` (``1 - peak/limit`` as in
    :class:`cdmp.Certificate`, keyed by limit name), ``bounds``, ``envelope_checked``, ``note``.
    """
    if trajectory is None:
        if problem is None:
            raise InvalidParameterError("nominal_rollout_check needs the problem or the trajectory: "
                                        "pass problem=... or trajectory=...")
        trajectory = rollout_planner(model, problem, limits)
    peak, margin = {}, {}
    for name, (bound, s) in limit_series(trajectory, limits).items():
        peak[name] = float(np.max(s))
        margin[name] = float(1.0 - peak[name] / bound)
    bounds = limits.to_dict()
    return {"holds": all(m >= -LIMIT_TOLERANCE for m in margin.values()),
            "method": "nominal-rollout-check", "peak": peak, "margin": margin,
            "bounds": bounds, "envelope_checked": False,
            "note": "placeholder verdict: only the nominal plan of [task] was checked, at its "
                    "samples; this is not a certificate over [envelope]"}


def certificate_section(cert: Any) -> dict:
    """A certificate (dict, dataclass or object with ``holds, method, peak, margin``) as a dict."""
    if isinstance(cert, dict):
        return dict(cert)
    if hasattr(cert, "to_dict"):
        return dict(cert.to_dict())
    out = {}
    for k in ("holds", "method", "peak", "margin", "worst_case", "bounds", "note", "details"):
        if hasattr(cert, k):
            out[k] = getattr(cert, k)
    out["holds"] = bool(out.get("holds", False))
    return out


def task_envelope(problem: Problem | None, envelope: Envelope | None) -> tuple[Envelope, dict]:
    """The envelope to certify (covering the task's time scale and moving goal) and the keyword
    arguments of :func:`cdmp.certify` for the task (``dt``, ``nominal``, ``goal_motion_duration``,
    and the ``[certify]`` options of the problem: ``effort`` when given)."""
    t = problem.task if problem is not None else {}
    nominal = {k: t[k] for k in ("start_position", "goal_position", "start_orientation",
                                 "goal_orientation") if t.get(k) is not None}
    env = envelope or Envelope(time_scale=t.get("time_scale", 1.0))
    speed = float(np.linalg.norm(t.get("goal_velocity", np.zeros(3))))
    if speed > env.goal_speed:
        env = Envelope(start_box=env.start_box, goal_box=env.goal_box, goal_rotation=env.goal_rotation,
                       time_scale=env.time_scale, goal_speed=speed, samples=env.samples)
    kw = dict(dt=t.get("dt", 0.001), nominal=nominal, goal_motion_duration=t.get("goal_motion_duration"))
    if problem is not None:
        kw.update(problem.certify_options())
    return env, kw


def library_certifier(model: CompositeDMP, limits: Limits, envelope: Envelope | None = None, *,
                      problem: Problem | None = None, trajectory: Trajectory | None = None,
                      certify_fn: Callable[..., Any] = certify) -> dict | Any:
    """:func:`cdmp.certify` of the problem's task and envelope.

    The certificate's ``holds``, ``method`` and ``margin`` describe what is executed: with the
    planner's ``qp`` or ``temporal`` filter the bounds hold by construction (the certificate
    states the feasibility argument). Under ``dmp`` the section also holds the certificate of
    the unfiltered DMP over the envelope (the nominal task, the envelope's boxes and time
    scales, a goal speed covering the task's moving goal): whether the filter will ever have
    to act. Without a filter that is the certificate itself.

    ``certify_fn`` is the certification function (default :func:`cdmp.certify`; any function
    with its signature).
    """
    if not limits.items():
        return {"holds": True, "method": "none", "margin": {}, "peak": {},
                "note": "no [limits] given: there is nothing to certify"}
    env, kw = task_envelope(problem, envelope)
    filt = problem.task.get("filter", "qp") if problem is not None else "qp"
    shapes = problem.make_obstacles() if problem is not None and problem.obstacles else []
    if shapes:              # the keep-out verdicts, and what obstacles do to the jerk bound's (certify_obstacles)
        plain = library_certifier(model, limits, envelope, trajectory=trajectory, certify_fn=certify_fn,
                                  problem=_without_obstacles(problem))
        return add_obstacle_verdicts(certificate_section(plain), model, limits, shapes, filt, env, kw,
                                     samples=min(int(kw.get("samples") or 64), 64),
                                     robot=problem.robot is not None)
    # the open-loop DMP is certified without jerk bounds (only the filter enforces those)
    open_loop = Limits(**{k: v for k, v in limits.to_dict().items() if k not in FILTER_ONLY_LIMITS})
    jerk = [k for k in FILTER_ONLY_LIMITS if k in limits.to_dict()]
    raw = certify_fn(model, open_loop, env, **kw) if open_loop.items() else None
    if filt not in _FILTERED:
        if not jerk:
            return raw
        # without a filter nothing enforces a jerk bound, and the open-loop analysis does not
        # certify one: the certificate cannot hold
        section = certificate_section(raw) if raw is not None else {"method": "none", "margin": {}, "peak": {}}
        section["holds"] = False
        section["not_certified"] = jerk
        section["note"] = (f"{', '.join(jerk)}: not certified (jerk bounds are enforced only by the "
                           f"planner's filter, task.filter = \"qp\" or \"temporal\")")
        return section
    section = certificate_section(certify_fn(model, limits, env, filter=filt, **kw))
    if raw is not None:
        section["dmp"] = certificate_section(raw)
    return section


def _without_obstacles(problem: Problem) -> Problem:
    """The same problem without its ``[[obstacles]]`` (a shallow copy)."""
    p = copy.copy(problem)
    p.obstacles = []
    return p


def certify_stage(model: CompositeDMP, problem: Problem, limits: Limits, envelope: Envelope | None,
                  trajectory: Trajectory | None, certifier: CertifierFunction | None = None,
                  progress: Callable[[str], None] = no_progress) -> dict:
    """Run the certifier (default :func:`library_certifier`); returns the ``certificate`` section
    (``holds, method, margin, ...`` and ``seconds``)."""
    certifier = certifier or library_certifier
    progress("certifying the limits")
    t0 = time.perf_counter()
    cert = certificate_section(certifier(model, limits, envelope, problem=problem,
                                         trajectory=trajectory))
    cert["seconds"] = time.perf_counter() - t0
    progress(f"certificate: {'holds' if cert['holds'] else 'DOES NOT hold'}")
    return cert
