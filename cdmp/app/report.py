"""Solving a problem: the fit -> plan -> certify (-> robot) stages and the ``report.json`` they produce.

:func:`solve` runs the stages on a :class:`cdmp.app.problem.Problem` and returns the report
(a JSON-able dict with the keys of DESIGN §4 and more); :func:`write_report` stores it atomically.
Each stage is a plain function in its own module, so a caller (or the command line) can run one
alone; they are re-exported here:

``fit_stage(problem, demo) -> (model, section)``: :mod:`cdmp.app.fit_stage`
    :func:`cdmp.fit` with ``[dmp]`` and ``[fit]``; the section holds the method, the reproduction
    RMSE (the model replayed with the demonstration's own start, goal and tau, against the
    demonstration: metres and radians) and the time.
``plan_stage(model, problem, limits, planner=None) -> (trajectory, section)``: :mod:`cdmp.app.plan_stage`
    The task of ``[task]`` planned by ``planner(model, problem, limits) -> Trajectory``
    (default :func:`planner_planner`: :class:`cdmp.Planner` with the safety filter of
    ``task.filter``), then measured (:mod:`cdmp.app.metrics`): final errors to the (moving) goal,
    peak speeds, samples that break a limit.
``certify_stage(model, problem, limits, envelope, trajectory, certifier=None) -> section``
    (:mod:`cdmp.app.certify_stage`):
    ``certifier(model, limits, envelope, problem=..., trajectory=...)`` (default
    :func:`library_certifier`: :func:`cdmp.certify` of the task and envelope with the task's
    filter, plus the unfiltered DMP's certificate under ``dmp``).
``robot_stage(robot, problem, trajectory, limits) -> (execution, section)``: :mod:`cdmp.app.robot_stage`
    With ``[robot]`` the default planner runs the arm in its loop (``planner_planner(...,
    robot=robot)``) and this stage measures the joint reference; a trajectory without one (e.g.
    ``planner=rollout_planner``) is executed offline through the joint-space filter.

Other planners and certifiers are passed to :func:`solve` (``planner=``, ``certifier=``), e.g.
``solve(problem, out, planner=rollout_planner, certifier=nominal_rollout_check)`` for the
open-loop rollout and the nominal-plan check.
"""

from __future__ import annotations

import functools
import os
import time
import warnings
from collections.abc import Callable

import numpy as np

from .. import __version__
from ..errors import CdmpWarning
from ..io import atomic_write_json, check_output_dir, jsonable, staged_dir
from ..model.primitive import CompositeDMP
from ..model.trajectory import Trajectory
from .certify_stage import (
    CertifierFunction,
    certificate_section,
    certify_stage,
    library_certifier,
    nominal_rollout_check,
)
from .fit_stage import fit_stage
from .metrics import (
    GOAL_ORIENTATION_TOLERANCE,
    GOAL_POSITION_TOLERANCE,
    LIMIT_TOLERANCE,
    reproduction_error,
    trajectory_metrics,
)
from .plan_stage import PlannerFunction, plan_stage, planner_planner, rollout_planner
from .plot import plot_execution, save_report_figures
from .problem import Problem, no_progress
from .robot_stage import load_robot, robot_stage, write_joint_trajectory
from .sanity import unit_warnings
from .viewer import write_view

__all__ = ["solve", "write_report", "fit_stage", "plan_stage", "certify_stage", "robot_stage", "load_robot",
           "rollout_planner", "planner_planner", "nominal_rollout_check", "library_certifier",
           "certificate_section", "trajectory_metrics", "reproduction_error",
           "GOAL_POSITION_TOLERANCE", "GOAL_ORIENTATION_TOLERANCE", "LIMIT_TOLERANCE"]



def _write_files(report: dict, out_dir: str, problem: Problem, model: CompositeDMP, traj: Trajectory,
                 demo, limits, *, execution, robot, plots: bool, save_model: bool,
                 save_trajectory: bool, progress: Callable[[str], None]) -> None:
    """``model.json``, ``trajectory.csv`` and the figures into ``out_dir``; listed in the report."""
    os.makedirs(out_dir, exist_ok=True)
    if save_model:
        model.save(os.path.join(out_dir, "model.json"))
        report["files"].append("model.json")
    if save_trajectory:
        traj.to_csv(os.path.join(out_dir, "trajectory.csv"))
        report["files"].append("trajectory.csv")
        if getattr(traj, "joint_position", None) is not None:     # [robot]: what a driver needs
            write_joint_trajectory(traj, os.path.join(out_dir, "joint_trajectory.csv"),
                                   os.path.join(out_dir, "joint_trajectory.json"))
            report["files"] += ["joint_trajectory.csv", "joint_trajectory.json"]
    if not plots:
        return
    progress("drawing figures")
    shapes = problem.make_obstacles()
    report["figures"] = save_report_figures(traj, demo, limits, out_dir, title=problem.name, obstacles=shapes,
                                            time_scale=float(problem.task.get("time_scale", 1.0)))
    if execution is not None:
        plot_execution(execution, traj.goal_position, os.path.join(out_dir, "robot.png"),
                       title=f"{problem.name}: {robot.name}")
        report["figures"].append("robot.png")
    progress("writing view.html (interactive 3-D, self-contained)")
    arm = None
    if execution is not None and robot is not None:
        from .viewer import ANIMATION_FRAMES, arm_points
        arm = arm_points(robot, execution.q[np.linspace(0, len(execution.q) - 1, ANIMATION_FRAMES).astype(int)])
    write_view(os.path.join(out_dir, "view.html"), traj, demo, shapes, arm, title=problem.name)
    report["files"].append("view.html")


def solve(problem: Problem, out_dir: str | os.PathLike | None = None, *, plots: bool = True,
          planner: PlannerFunction | None = None, certifier: CertifierFunction | None = None,
          progress: Callable[[str], None] = no_progress, save_model: bool = True,
          save_trajectory: bool = False) -> dict:
    """Fit, plan and certify ``problem``; write ``report.json`` and figures into ``out_dir``.

    Parameters
    ----------
    problem : cdmp.app.problem.Problem
    out_dir : folder for ``report.json``, ``model.json``, PNG figures (None: write nothing)
    plots : draw the figures (needs matplotlib)
    planner, certifier : stage functions (default :func:`planner_planner`, :func:`library_certifier`)
    progress : callable taking one-line progress messages
    save_model, save_trajectory : also write ``model.json`` / ``trajectory.csv`` (with ``[robot]``
        also ``joint_trajectory.csv`` and ``joint_trajectory.json``, a ROS ``JointTrajectory``)

    Returns
    -------
    The report (dict): ``cdmp_version, problem, demo, fit, plan, certificate, figures, files,
    seconds`` (and ``robot`` with ``[robot]``; ``sequence`` with ``[[sequence]]``:
    :func:`cdmp.app.sequence_stage.solve_sequence`).
    """
    if problem.sequence:                     # [[sequence]]: one report for the chained primitives
        from .sequence_stage import solve_sequence
        return solve_sequence(problem, out_dir, plots=plots, planner=planner, certifier=certifier,
                              progress=progress, save_model=save_model, save_trajectory=save_trajectory)
    t0 = time.perf_counter()
    if out_dir is not None:
        check_output_dir(out_dir)            # before any work
    demo = problem.load_demonstration()
    limits = problem.make_limits()
    envelope = problem.make_envelope()
    for w in unit_warnings(demo, limits):
        warnings.warn(w, CdmpWarning, stacklevel=2)
    robot = None
    if problem.robot is not None:
        robot, demo = load_robot(problem, demo)
    model, fit_sec = fit_stage(problem, demo, progress)
    if robot is not None and planner is None:        # the arm in the planner's loop
        planner = functools.partial(planner_planner, robot=robot)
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
    if out_dir is None:
        report["seconds"] = time.perf_counter() - t0
        return report
    with staged_dir(out_dir) as tmp:         # all or nothing: report.json with its files
        _write_files(report, tmp, problem, model, traj, demo, limits, execution=execution,
                     robot=robot, plots=plots,
                     save_model=save_model, save_trajectory=save_trajectory, progress=progress)
        report["seconds"] = time.perf_counter() - t0
        write_report(report, os.path.join(tmp, "report.json"))
    return report


def write_report(report: dict, path: str | os.PathLike) -> None:
    """Write ``report`` as JSON atomically (non-finite numbers become null)."""
    atomic_write_json(path, jsonable(report))
