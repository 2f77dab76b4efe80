"""Solving a problem: the fit -> plan -> certify stages and the ``report.json`` they produce.

:func:`solve` runs the three stages on a :class:`cdmp.problem.Problem` and returns the report
(a JSON-able dict with the keys of DESIGN §4 and more); :func:`write_report` stores it atomically.
Each stage is a plain function, so a caller (or the command line) can run one alone:

``fit_stage(problem, demo) -> (model, section)``
    :func:`cdmp.fit` with ``[dmp]`` and ``[fit]``; the section holds the method, the reproduction
    RMSE (the model replayed with the demonstration's own start, goal and tau, against the
    demonstration: metres and radians) and the time.
``plan_stage(model, problem, limits, planner=None) -> (trajectory, section)``
    The task of ``[task]`` planned by ``planner(model, problem, limits) -> Trajectory``
    (default :data:`PLANNER`), then measured: final errors to the (moving) goal, peak speeds,
    samples that break a limit.
``certify_stage(model, problem, limits, envelope, trajectory, certifier=None) -> section``
    ``certifier(model, limits, envelope, problem=..., trajectory=...) -> dict`` (default
    :data:`CERTIFIER`); an object result (e.g. a ``cdmp.certify`` certificate) is converted with
    :func:`certificate_section`.

The defaults are deliberately simple and say so in the report: :func:`rollout_planner` is the
open-loop :meth:`cdmp.CompositeDMP.rollout` (no safety filter), and :func:`nominal_rollout_check`
only checks the nominal rollout (``"method": "nominal-rollout-check"``), which is evidence, not a
certificate over the envelope. To use the safety-filtered planner and the envelope certificate,
set ``cdmp.report.PLANNER = cdmp.report.planner_planner`` and
``cdmp.report.CERTIFIER = cdmp.report.library_certifier`` (or pass them to :func:`solve`).
"""

from __future__ import annotations

import os
import time

import numpy as np

from .. import quaternion as Q
from ..io import atomic_write_json, jsonable as _jsonable

__all__ = ["solve", "write_report", "fit_stage", "plan_stage", "certify_stage",
           "rollout_planner", "planner_planner", "nominal_rollout_check", "library_certifier",
           "certificate_section", "trajectory_metrics", "reproduction_error", "PLANNER", "CERTIFIER",
           "GOAL_POSITION_TOLERANCE", "GOAL_ORIENTATION_TOLERANCE", "LIMIT_TOLERANCE"]

#: A plan "reached" the goal when its final errors are within these (m, rad).
GOAL_POSITION_TOLERANCE = 1e-3
GOAL_ORIENTATION_TOLERANCE = 1e-3
#: Relative slack when counting limit violations of sampled trajectories (round-off only).
LIMIT_TOLERANCE = 1e-9

_LIMIT_SERIES = {  # limit name -> function(trajectory) -> (T,) norms or None
    "linear_velocity": lambda tr: tr.speed,
    "angular_velocity": lambda tr: tr.angular_speed,
    "linear_acceleration": lambda tr: np.linalg.norm(tr.acceleration, axis=1),
    "angular_acceleration": lambda tr: (None if tr.angular_acceleration is None else
                                        np.linalg.norm(tr.angular_acceleration, axis=1)),
}


def _noop(_msg):
    pass


# =========================================================================== fit
def reproduction_error(model, demo, dt: float | None = None):
    """RMSE of the model replayed with the demonstration's own start, goal and tau.

    Parameters
    ----------
    model : CompositeDMP
    demo : Demonstration
    dt : rollout step, s (default: the demonstration's median sample spacing, at most 1 ms)

    Returns
    -------
    rmse_position : m; rmse_orientation : rad (geodesic angle) or None without orientation
    """
    t = demo.t - demo.t[0]
    if dt is None:
        dt = float(min(1e-3, np.median(np.diff(t))))
    tr = model.rollout(duration=demo.duration, dt=dt)
    p = np.column_stack([np.interp(t, tr.t, tr.position[:, i]) for i in range(3)])
    rp = float(np.sqrt(np.mean(np.sum((p - demo.position) ** 2, axis=1))))
    if not model.has_orientation:
        return rp, None
    q = Q.normalize(np.column_stack([np.interp(t, tr.t, tr.orientation[:, i]) for i in range(4)]))
    ro = float(np.sqrt(np.mean(Q.angle_between(q, demo.orientation) ** 2)))
    return rp, ro


def fit_stage(problem, demo, progress=_noop):
    """Fit the model of ``[dmp]`` / ``[fit]`` to ``demo``.

    Returns
    -------
    model : CompositeDMP
    section : dict with ``method, rmse_position (m), rmse_orientation (rad or None), seconds``,
        ``n_basis``, the forcing-term RMSE and the method's own information.
    """
    from ..fitting.fit import fit
    opts = problem.fit_options()
    method = opts.pop("method")
    kw = dict(problem.dmp_params())
    if method == "nlp":
        kw.update(limits=problem.make_limits(), envelope=problem.make_envelope(),
                  time_scale=problem.task.get("time_scale", 1.0))
    progress(f"fitting: method {method}, N = {kw.get('n_basis', 10)} basis functions, "
             f"{demo.n_samples} samples")
    t0 = time.perf_counter()
    model = fit(demo, method=method, **opts, **kw)
    seconds = time.perf_counter() - t0
    rp, ro = reproduction_error(model, demo)
    info = {k: v for k, v in model.fit_info.items() if k not in ("method", "seconds")}
    section = {"method": method, "rmse_position": rp, "rmse_orientation": ro, "seconds": seconds,
               "n_basis": model.params.n_basis, **info}
    progress(f"fitted in {seconds:.2f} s: reproduction RMSE {rp * 1e3:.3g} mm"
             + ("" if ro is None else f", {ro:.3g} rad"))
    return model, section


# =========================================================================== plan
def rollout_planner(model, problem, limits):
    """Plan ``[task]`` with the open-loop rollout (no safety filter): a :class:`cdmp.Trajectory`."""
    return model.rollout(**problem.rollout_kwargs(model))


def planner_planner(model, problem, limits):
    """Plan ``[task]`` with :class:`cdmp.Planner` (the safety filter of ``task.filter``), step by step.

    The goal follows the same schedule as :meth:`cdmp.CompositeDMP.goal_sequence` (constant
    velocity for ``goal_motion_duration`` s, then still). Returns a :class:`cdmp.Trajectory` of
    the references; accelerations are finite differences of the reference velocities.
    """
    import cdmp
    from ..model.trajectory import Trajectory
    kw = problem.rollout_kwargs(model)
    ori = model.has_orientation
    dt = kw.get("dt", 0.001)
    kappa = kw.get("time_scale", 1.0)
    tm = kw.get("goal_motion_duration")
    moving = np.any(kw.get("goal_velocity", np.zeros(3)) != 0) or (
        ori and np.any(kw.get("goal_angular_velocity", np.zeros(3)) != 0))
    duration = kw.get("duration")
    if duration is None:
        duration = kappa * model.tau_d + (tm if (moving and tm is not None) else 0.0)
    n = int(round(duration / dt)) + 1
    t = np.arange(n) * dt
    g0 = kw.get("goal_position", model.goal_position)
    qg0 = kw.get("goal_orientation", model.goal_orientation) if ori else None
    U = model.goal_sequence(t, np.asarray(g0, float), qg0, np.asarray(kw.get("goal_velocity", np.zeros(3))),
                            np.asarray(kw.get("goal_angular_velocity", np.zeros(3))) if ori else None,
                            tm, dt)
    planner = cdmp.Planner(model, limits=limits, dt=dt, filter=problem.task.get("filter", "qp"),
                           time_scale=kappa)
    p0 = kw.get("start_position", model.start_position)
    q0 = kw.get("start_orientation", model.start_orientation) if ori else None
    planner.reset(p0, q0)
    P, V, Qs, W = (np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 4)), np.empty((n, 3)))
    tau, phase = np.empty(n), np.empty(n)
    for k in range(n):
        if ori:
            ref = planner.step(U[0:3, k], U[6:10, k], goal_velocity=U[3:6, k],
                               goal_angular_velocity=U[10:13, k])
            Qs[k], W[k] = ref.orientation, ref.angular_velocity
        else:
            ref = planner.step(U[0:3, k], None, goal_velocity=U[3:6, k])
        P[k], V[k], tau[k], phase[k] = ref.position, ref.velocity, ref.tau, ref.phase
    return Trajectory(t=t, position=P, velocity=V, acceleration=np.gradient(V, dt, axis=0),
                      orientation=Qs if ori else None, angular_velocity=W if ori else None,
                      angular_acceleration=np.gradient(W, dt, axis=0) if ori else None,
                      tau=tau, phase=phase, goal_position=U[0:3].T.copy(),
                      goal_orientation=U[6:10].T.copy() if ori else None)


#: The planner :func:`solve` uses by default: ``planner(model, problem, limits) -> Trajectory``.
PLANNER = planner_planner


def trajectory_metrics(traj, limits) -> dict:
    """Final errors to the goal, peak speeds and accelerations, and limit violations.

    Returns
    -------
    dict with ``final_position_error`` (m), ``final_orientation_error`` (rad, None without
    orientation), ``max_linear_speed`` (m/s), ``max_angular_speed`` (rad/s or None),
    ``max_linear_acceleration``, ``max_angular_acceleration``, ``limit_violations`` (number of
    samples that exceed any set bound), ``violations`` (per limit), ``goal_reached`` (within
    :data:`GOAL_POSITION_TOLERANCE` / :data:`GOAL_ORIENTATION_TOLERANCE`), ``settling_time``
    (s: from then on within the tolerances, or None), ``tau_initial``, ``tau_final``, ``tau_max``.
    """
    ori = traj.orientation is not None
    ep = np.linalg.norm(traj.position - traj.goal_position, axis=1)
    eo = Q.angle_between(traj.orientation, traj.goal_orientation) if ori else np.zeros_like(ep)
    inside = (ep <= GOAL_POSITION_TOLERANCE) & (eo <= GOAL_ORIENTATION_TOLERANCE)
    settle = None
    if inside[-1]:
        out = np.flatnonzero(~inside)
        settle = float(traj.t[0] if out.size == 0 else traj.t[min(out[-1] + 1, len(traj.t) - 1)])
    series = {k: f(traj) for k, f in _LIMIT_SERIES.items()}
    peak = lambda a: None if a is None else float(np.max(a))  # noqa: E731
    bad = np.zeros(traj.t.shape, bool)
    per = {}
    for name, bound in limits.items():
        s = series[name]
        if s is None:
            continue
        over = s > bound * (1.0 + LIMIT_TOLERANCE)
        per[name] = int(np.count_nonzero(over))
        bad |= over
    return {
        "final_position_error": float(ep[-1]),
        "final_orientation_error": float(eo[-1]) if ori else None,
        "max_linear_speed": peak(series["linear_velocity"]),
        "max_angular_speed": peak(series["angular_velocity"]),
        "max_linear_acceleration": peak(series["linear_acceleration"]),
        "max_angular_acceleration": peak(series["angular_acceleration"]),
        "limit_violations": int(np.count_nonzero(bad)),
        "violations": per,
        "goal_reached": bool(inside[-1]),
        "settling_time": settle,
        "tau_initial": float(traj.tau[0]), "tau_final": float(traj.tau[-1]),
        "tau_max": float(np.max(traj.tau)),
        "duration": float(traj.t[-1]), "n_samples": int(traj.t.shape[0]),
        "dt": float(traj.t[1] - traj.t[0]) if traj.t.shape[0] > 1 else None,
    }


def plan_stage(model, problem, limits, planner=None, progress=_noop):
    """Plan ``[task]`` and measure the result.

    Returns
    -------
    trajectory : cdmp.Trajectory
    section : dict of :func:`trajectory_metrics` plus ``method`` and ``seconds``.
    """
    planner = planner or PLANNER
    name = getattr(planner, "__name__", "planner")
    method = {"rollout_planner": "rollout", "planner_planner": "planner"}.get(name, name)
    problem.check_steps(model.tau_d)
    progress(f"planning the task ({method})")
    t0 = time.perf_counter()
    traj = planner(model, problem, limits)
    seconds = time.perf_counter() - t0
    section = {"method": method, **trajectory_metrics(traj, limits), "seconds": seconds}
    if method == "rollout":
        section["filter"] = "none (open-loop rollout; the safety filter is not applied)"
    else:
        section["filter"] = problem.task.get("filter", "qp")
    progress(f"planned in {seconds:.2f} s: final error {section['final_position_error'] * 1e3:.3g} mm"
             + ("" if section["final_orientation_error"] is None else
                f" / {section['final_orientation_error']:.3g} rad")
             + f", {section['limit_violations']} limit violation(s)")
    return traj, section


# =========================================================================== certify
def nominal_rollout_check(model, limits, envelope=None, *, problem=None, trajectory=None) -> dict:
    """Placeholder verdict: the peaks of the nominal plan against the limits.

    This checks only the one planned trajectory (sampled at ``dt``), not the envelope, and does
    not bound inter-sample excursions, so it is evidence, not a certificate; the result says so
    (``"method": "nominal-rollout-check"``, ``envelope_checked: false``).

    Returns
    -------
    dict with ``holds`` (bool), ``method``, ``peak`` and ``margin`` (bound - peak, keyed by limit
    name), ``bounds``, ``envelope_checked``, ``note``.
    """
    if trajectory is None:
        if problem is None:
            raise ValueError("nominal_rollout_check needs the problem or the trajectory")
        trajectory = rollout_planner(model, problem, limits)
    peak, margin = {}, {}
    for name, bound in limits.items():
        s = _LIMIT_SERIES[name](trajectory)
        if s is None:
            continue
        peak[name] = float(np.max(s))
        margin[name] = float(bound - peak[name])
    return {"holds": all(m >= -LIMIT_TOLERANCE * limits.to_dict()[k] for k, m in margin.items()),
            "method": "nominal-rollout-check", "peak": peak, "margin": margin,
            "bounds": limits.to_dict(), "envelope_checked": False,
            "note": "placeholder verdict: only the nominal plan of [task] was checked, at its "
                    "samples; this is not a certificate over [envelope]"}


def certificate_section(cert) -> dict:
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


def library_certifier(model, limits, envelope=None, *, problem=None, trajectory=None):
    """:func:`cdmp.certify` of the problem's task and envelope.

    The certificate's ``holds``, ``method`` and ``margin`` describe what is executed: with the
    planner's ``qp`` or ``temporal`` filter the bounds hold by construction (the certificate
    states the feasibility argument). Under ``dmp`` the section also holds the certificate of
    the unfiltered DMP over the envelope (the nominal task, the envelope's boxes and time
    scales, a goal speed covering the task's moving goal): whether the filter will ever have
    to act. Without a filter that is the certificate itself.
    """
    import cdmp
    from ..limits import Envelope
    if not limits.items():
        return {"holds": True, "method": "none", "margin": {}, "peak": {},
                "note": "no [limits] given: there is nothing to certify"}
    t = problem.task if problem is not None else {}
    nominal = {k: t[k] for k in ("start_position", "goal_position", "start_orientation",
                                 "goal_orientation") if t.get(k) is not None}
    env = envelope or Envelope(time_scale=t.get("time_scale", 1.0))
    speed = float(np.linalg.norm(t.get("goal_velocity", np.zeros(3))))
    if speed > env.goal_speed:
        env = Envelope(start_box=env.start_box, goal_box=env.goal_box, goal_rotation=env.goal_rotation,
                       time_scale=env.time_scale, goal_speed=speed, samples=env.samples)
    kw = dict(dt=t.get("dt", 0.001), nominal=nominal, goal_motion_duration=t.get("goal_motion_duration"))
    raw = cdmp.certify(model, limits, env, **kw)
    filt = t.get("filter", "qp")
    if filt not in ("qp", "temporal"):
        return raw
    section = certificate_section(cdmp.certify(model, limits, env, filter=filt, **kw))
    section["dmp"] = certificate_section(raw)
    return section


#: The certifier :func:`solve` uses by default (see :func:`certify_stage`).
CERTIFIER = library_certifier


def certify_stage(model, problem, limits, envelope, trajectory, certifier=None, progress=_noop):
    """Run the certifier; returns the ``certificate`` section (``holds, method, margin, ...``)."""
    certifier = certifier or CERTIFIER
    progress("certifying the velocity bounds")
    t0 = time.perf_counter()
    cert = certificate_section(certifier(model, limits, envelope, problem=problem,
                                         trajectory=trajectory))
    cert["seconds"] = time.perf_counter() - t0
    progress(f"certificate: {'holds' if cert['holds'] else 'DOES NOT hold'}")
    return cert


# =========================================================================== all together
def solve(problem, out_dir=None, *, plots: bool = True, planner=None, certifier=None,
          progress=_noop, save_model: bool = True, save_trajectory: bool = False) -> dict:
    """Fit, plan and certify ``problem``; write ``report.json`` and figures into ``out_dir``.

    Parameters
    ----------
    problem : cdmp.problem.Problem
    out_dir : folder for ``report.json``, ``model.json``, PNG figures (None: write nothing)
    plots : draw the figures (needs matplotlib)
    planner, certifier : stage functions (default :data:`PLANNER`, :data:`CERTIFIER`)
    progress : callable taking one-line progress messages
    save_model, save_trajectory : also write ``model.json`` / ``trajectory.csv``

    Returns
    -------
    The report (dict): ``cdmp_version, problem, demo, fit, plan, certificate, figures, files,
    seconds``.
    """
    from .. import __version__
    t0 = time.perf_counter()
    demo = problem.load_demonstration()
    limits = problem.make_limits()
    envelope = problem.make_envelope()
    robot = None
    if problem.robot is not None:
        robot, demo = load_robot(problem, demo)
    model, fit_sec = fit_stage(problem, demo, progress)
    traj, plan_sec = plan_stage(model, problem, limits, planner, progress)
    cert = certify_stage(model, problem, limits, envelope, traj, certifier, progress)
    report = {
        "cdmp_version": __version__,
        "problem": problem.to_dict(),
        "demo": {"n_samples": demo.n_samples, "duration": demo.duration,
                 "has_orientation": demo.has_orientation, "quaternion_sign_flips": demo.n_flips},
        "fit": fit_sec, "plan": plan_sec, "certificate": cert, "figures": [], "files": [],
    }
    execution = None
    if robot is not None:
        execution, report["robot"] = robot_stage(robot, problem, traj, limits, progress)
    if out_dir is not None:
        os.makedirs(out_dir, exist_ok=True)
        if save_model:
            model.save(os.path.join(out_dir, "model.json"))
            report["files"].append("model.json")
        if save_trajectory:
            traj.to_csv(os.path.join(out_dir, "trajectory.csv"))
            report["files"].append("trajectory.csv")
        if plots:
            from .plot import save_report_figures
            progress("drawing figures")
            report["figures"] = save_report_figures(traj, demo, limits, out_dir,
                                                    title=problem.name)
            if execution is not None:
                from .plot import plot_execution
                plot_execution(execution, traj.goal_position, os.path.join(out_dir, "robot.png"),
                               title=f"{problem.name}: {robot.name}")
                report["figures"].append("robot.png")
    report["seconds"] = time.perf_counter() - t0
    if out_dir is not None:
        write_report(report, os.path.join(out_dir, "report.json"))
    return report


def load_robot(problem, demo):
    """The ``[robot]`` arm, and the demonstration placed in its workspace when asked.

    ``robot.place = "start" | "middle"`` translates the demonstration so that its start (or the
    midpoint of start and end) lies at the arm's home pose (``"none"``, the default: the
    demonstration is already in the robot's base frame); ``robot.tool_orientation = "home"``
    rotates all orientations by one constant rotation so that the first is the home orientation.
    """
    from ..online.robot import Robot, place_demonstration
    r = problem.robot
    if "urdf" in r:
        path = os.path.normpath(os.path.join(problem.base_dir, r["urdf"]))
        robot = Robot.from_urdf(path, frame=r.get("frame"))
    else:
        robot = Robot.load(r["name"], frame=r.get("frame"))
    place = r.get("place", "none")
    if place != "none" or r.get("tool_orientation", "keep") != "keep":
        demo = place_demonstration(demo, robot, anchor="start" if place == "none" else place,
                                   orientation=r.get("tool_orientation", "keep"))
    return robot, demo


def robot_stage(robot, problem, traj, limits, progress=_noop):
    """Execute the planned reference on the arm (joint-space QP filter, kinematic simulation).

    Returns the :class:`cdmp.joint_filter.ExecutionReport` and the report's ``robot`` section
    (``name, joint_velocity_violations, joint_position_violations, peak_joint_velocity_ratio,
    max_tracking_error_position, max_tracking_error_orientation`` and more)."""
    from ..online.joint_filter import execute
    progress(f"executing on {robot.name} (joint-space filter)")
    t0 = time.perf_counter()
    ex = execute(robot, traj, limits=limits)
    section = {"frame": robot.frame, **ex.to_dict()["robot"], "seconds": time.perf_counter() - t0}
    progress(f"executed in {section['seconds']:.2f} s: {section['joint_velocity_violations']} joint-velocity and "
             f"{section['joint_position_violations']} joint-position violation(s), tracking error "
             f"{1e3 * section['max_tracking_error_position']:.3g} mm")
    return ex, section



def write_report(report: dict, path) -> None:
    """Write ``report`` as JSON atomically (non-finite numbers become null)."""
    atomic_write_json(path, _jsonable(report))
