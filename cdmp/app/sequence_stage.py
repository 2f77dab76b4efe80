"""Problem files with a sequence of primitives: the ``[[sequence]]`` tables, and ``cdmp solve`` of them.

A sequence problem has one ``[[sequence]]`` table per primitive, in execution order, instead of
``[demo]``; the other sections (``[dmp]``, ``[fit]``, ``[limits]``, ``[task]``) are shared::

    [[sequence]]
    demo = {file = "${CDMP_DATA}/robotasks9/pan2stove.npy", index = 0, duration = 10.0}
    goal_position = [0.408, 0.102, 0.332]      # the intermediate goal (default: the demonstration's)
    goal_orientation = [-0.47, -0.50, -0.52, 0.51]
    goal_velocity = [0.0, 0.02, 0.0]           # optional: it moves (m/s) ...
    goal_motion_duration = 2.0                 # ... for 2 s from the start of the plan, then stops
    stop = false                               # true: wait at rest at this goal
    switch_radius = 0.02                       # m: the next primitive takes over this close ...
    switch_angle = 0.1                         # rad: ... and within this angle
    time_scale = 1.0                           # κ of this primitive (default: task.time_scale)

``demo`` takes the keys of ``[demo]`` (``file``/``builtin``/``lasa``, ``index``,
``position_scale``, ``duration``, ``window``; several demonstrations of one skill with
``indices = [...]`` or ``files = [...]``, fitted together as for one primitive,
:mod:`cdmp.app.multi_demo`). ``[task]`` keeps ``start_position``, ``start_orientation``,
``start_velocity``, ``start_angular_velocity``, ``time_scale``, ``duration``, ``dt``, ``filter``;
its goal keys are refused (each segment has its own). The first segment's
demonstration stands for the problem's ``[demo]`` wherever one demonstration is read (``cdmp
check``, unit warnings). See ``docs/sequence.md`` and ``problems/README.md``.

A ``[robot]`` table beside the ``[[sequence]]`` tables runs the sequence with the arm in the
planner's loop (:mod:`cdmp.app.sequence_robot`: the demonstrations and goals in the robot's base
frame, the arm starting at rest at the inverse kinematics of the start pose); the report then has
the ``robot`` section of :func:`cdmp.app.robot_stage.robot_stage` and each switch's joint state.

:func:`check_sequence` validates the tables (:func:`cdmp.app.problem.problem_from_dict` calls it);
:func:`solve_sequence` fits every segment, plans the whole motion with
:class:`cdmp.online.sequence.SequencePlanner` and writes the report: the usual ``fit``, ``plan``
and ``certificate`` sections for the whole motion plus a ``sequence`` list, one entry per segment.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import os
import time
import warnings
from collections.abc import Callable

import numpy as np

from .. import __version__, quaternion as Q
from ..errors import CdmpError, CdmpWarning, ProblemError, one_line
from ..io import check_output_dir, staged_dir
from ..online.sequence import SWITCH_ANGLE, SWITCH_RADIUS, Sequence, SequencePlanner
from .multi_demo import MULTI_FIT_KEYS, is_multi
from .obstacle_tables import ROBOT_OBSTACLES_NOTE
from .schema import SCHEMA, FieldError, boolean, num, quaternion, vec3
from .sequence_robot import check_goals, check_sequence_robot, switch_joint_entries

__all__ = ["check_sequence", "solve_sequence", "plan_sequence", "segment_problem", "sequence_lines", "SEGMENT_SCHEMA",
           "SWITCH_WINDOW", "MAX_SEGMENTS", "SEQUENCE_TASK_KEYS"]

#: key -> validator of one ``[[sequence]]`` table (``demo``: an inline table with the keys of ``[demo]``).
SEGMENT_SCHEMA = {
    "goal_position": vec3, "goal_orientation": quaternion, "goal_velocity": vec3, "goal_angular_velocity": vec3,
    "goal_motion_duration": num(nonneg=True, unit="s"), "stop": boolean, "time_scale": num(positive=True),
    "switch_radius": num(positive=True, unit="m"), "switch_angle": num(positive=True, unit="rad"),
}
#: ``[task]`` keys a sequence problem takes (the goals are per segment).
SEQUENCE_TASK_KEYS = ("start_position", "start_orientation", "start_velocity", "start_angular_velocity",
                      "time_scale", "duration", "dt", "filter")
#: s: the report's peak accelerations "at the switch" are over this long either side of it.
SWITCH_WINDOW = 0.1
#: Most ``[[sequence]]`` tables a problem may have.
MAX_SEGMENTS = 32
#: Sections a sequence problem does not take (yet), and why.
_REFUSED = {"demo": "give each segment's demonstration in its [[sequence]] table (demo = {file = ..., index = ...})",
            "envelope": "not supported with [[sequence]] yet (each segment is certified at its executed task)"}


def _err(source: str, fld: str, msg: str) -> ProblemError:
    return ProblemError(one_line(f"{source}: {fld}: {msg}"))


def _near(key: str, valid) -> str:
    near = difflib.get_close_matches(key, list(valid), n=1, cutoff=0.5)
    return f"; did you mean {near[0]!r}?" if near else f"; valid: {', '.join(sorted(valid))}"


# =========================================================================== validation
def check_sequence(data: dict, source: str, base_dir: str | None) -> tuple[dict, list[dict]]:
    """The ``sequence`` entry of a problem table (an array of tables), validated.

    Returns ``(data, segments)``: the problem table without ``sequence`` and with ``[demo]`` set to
    the first segment's demonstration, and the validated segments (dicts; ``demo`` a dict of
    validated ``[demo]`` values). Errors are :class:`ProblemError` naming ``sequence[i].key``.
    """
    from .problem import _check_demo  # (problem.py imports this module lazily)
    value = data.get("sequence")
    if isinstance(value, dict):
        raise _err(source, "sequence", "must be an array of tables: write [[sequence]] (double brackets) "
                   "once per primitive, not [sequence]")
    if not isinstance(value, list) or not value or not all(isinstance(t, dict) for t in value):
        raise _err(source, "sequence", f"must be an array of tables ([[sequence]] demo = {{...}}), got {value!r:.60}")
    if len(value) > MAX_SEGMENTS:
        raise _err(source, "sequence", f"{len(value)} segments; at most {MAX_SEGMENTS}")
    for k, why in _REFUSED.items():
        if k in data:
            raise _err(source, f"[{k}]", f"with [[sequence]]: {why}")
    check_sequence_robot(data, source)
    task = data.get("task", {})
    if isinstance(task, dict):
        for k in task:
            if k not in SEQUENCE_TASK_KEYS and k in SCHEMA["task"]:
                raise _err(source, f"task.{k}", "not with [[sequence]]: give each segment's goal in its "
                           "[[sequence]] table (goal_position, goal_orientation, goal_velocity, ...)")
    base = os.path.abspath(base_dir or os.getcwd())
    segs = []
    for i, table in enumerate(value):
        fld = f"sequence[{i}]"
        seg = {}
        for k, v in table.items():
            if k == "demo":
                seg["demo"] = _check_segment_demo(v, f"{fld}.demo", source, base, _check_demo)
            elif k not in SEGMENT_SCHEMA:
                raise _err(source, f"{fld}.{k}", f"unknown key{_near(k, ['demo', *SEGMENT_SCHEMA])}")
            else:
                try:
                    seg[k] = SEGMENT_SCHEMA[k](v)
                except FieldError as e:
                    raise _err(source, f"{fld}.{k}", str(e)) from None
        if "demo" not in seg:
            raise _err(source, f"{fld}.demo", "missing; give the segment's demonstration, e.g. "
                       "demo = {file = \"${CDMP_DATA}/robotasks9/pouring.npy\", index = 0}")
        if "goal_motion_duration" in seg and not ("goal_velocity" in seg or "goal_angular_velocity" in seg):
            raise _err(source, f"{fld}.goal_motion_duration", "given without goal_velocity or "
                       "goal_angular_velocity; the goal does not move")
        segs.append(seg)
    out = {k: v for k, v in data.items() if k != "sequence"}
    out["demo"] = dict(value[0]["demo"])
    return out, segs


def _check_segment_demo(v, fld: str, source: str, base: str, check_demo) -> dict:
    if not isinstance(v, dict):
        raise _err(source, fld, f"must be an inline table like {{file = \"demo.npy\", index = 0}}, got {v!r:.60}")
    spec, demo = SCHEMA["demo"], {}
    for k, x in v.items():
        if k not in spec:
            raise _err(source, f"{fld}.{k}", f"unknown key{_near(k, spec)}")
        try:
            demo[k] = spec[k](x)
        except FieldError as e:
            raise _err(source, f"{fld}.{k}", str(e)) from None
    # the [demo] rules (one source, the file exists, keys that fit it), errors named after this field
    check_demo(demo, base, lambda f, msg: _err(source, fld + f[len("demo"):], msg))
    return demo


def sequence_lines(entries) -> list[str]:
    """What ``cdmp solve`` prints per segment of a ``[[sequence]]`` report (nothing without)."""
    from .cli_output import fmt
    out = []
    for e in entries or ():
        sw = e.get("switch_time")
        out.append(f"  segment {e['index']}: fit RMSE {fmt(e['fit']['rmse_position'], 'mm', 1e3)}, came within "
                   f"{fmt(e.get('pass_distance'), 'mm', 1e3)} of its goal"
                   + ("" if sw is None else f"; switch at {sw:.3f} s, {fmt(e['switch_speed'], 'm/s')}, peak |a| "
                      f"{fmt(e['peak_linear_acceleration_at_switch'], 'm/s^2')} within {SWITCH_WINDOW:g} s"))
    return out


# =========================================================================== fitting and planning
def segment_problem(problem, i: int, task: dict | None = None):
    """The single-primitive :class:`~cdmp.app.problem.Problem` of segment ``i`` (its demonstration,
    the shared ``[dmp]``, ``[fit]``, ``[limits]``, and ``task``): for fitting and certifying it.
    A segment with several demonstrations (``demo.indices`` / ``demo.files``) is then fitted as
    the single-primitive path fits ``[demo] indices`` (:func:`cdmp.app.fit_stage.fit_stage`:
    ``cdmp.fit`` of all of them, aligned; its nominal task their mean); ``[fit] align`` and
    ``max_misalignment`` apply to such segments only."""
    seg = problem.sequence[i]
    t = {"time_scale": seg.get("time_scale", problem.task.get("time_scale", 1.0))}
    t.update(task or {})
    fit = problem.fit
    if not is_multi(seg["demo"]):            # [fit] align / max_misalignment: the segments with several
        fit = {k: v for k, v in fit.items() if k not in MULTI_FIT_KEYS}
    return dataclasses.replace(problem, demo=seg["demo"], task=t, envelope=None, sequence=[], fit=fit)


@contextlib.contextmanager
def _segment_errors(source: str, i: int):
    """A :class:`ProblemError` of segment ``i``'s own problem names ``sequence[i].demo...``, not ``demo...``
    (e.g. an index of ``demo.indices`` beyond the file, found when the demonstrations are read)."""
    try:
        yield
    except ProblemError as e:
        head = f"{source}: demo"
        msg = str(e)
        if not msg.startswith(head):
            raise
        raise ProblemError(f"{source}: sequence[{i}].demo{msg[len(head):]}") from e


def _goal_schedules(models, problem, t: np.ndarray, dt: float) -> list[np.ndarray]:
    """Per segment, its goal inputs (n_goal, T) over the plan's time (a goal moves from t = 0)."""
    out = []
    for m, seg in zip(models, problem.sequence):
        ori = m.has_orientation
        g0 = seg.get("goal_position", m.goal_position)
        q0 = seg.get("goal_orientation", m.goal_orientation) if ori else None
        gv = seg.get("goal_velocity", np.zeros(3))
        wg = seg.get("goal_angular_velocity", np.zeros(3)) if ori else None
        out.append(m.goal_sequence(t, np.asarray(g0, float), q0, np.asarray(gv, float), wg,
                                   seg.get("goal_motion_duration"), dt))
    return out


def plan_sequence(models, problem, limits, robot=None) -> tuple:
    """Step :class:`SequencePlanner` through the task: ``(trajectory, segment (T,) ints, planner, U)``
    with ``U`` the per-segment goal schedules; the trajectory's goal is the active segment's.
    ``robot``: the arm in the loop (every segment's goal checked reachable first; the trajectory
    then holds the joint reference, as ``planner_planner(..., robot=robot)``'s does)."""
    from .plan_stage import JointColumns, PlannedTrajectory
    task, segs = problem.task, problem.sequence
    dt = task.get("dt", 0.001)
    ori = models[0].has_orientation
    kap = [s.get("time_scale", task.get("time_scale", 1.0)) for s in segs]
    dur = task.get("duration", 1.5 * sum(k * m.tau_d for k, m in zip(kap, models))
                   + max((s.get("goal_motion_duration", 0.0) for s in segs), default=0.0))
    t = np.arange(int(round(dur / dt)) + 1) * dt
    if t.shape[0] > 2_000_000:
        raise problem.error("task.dt", f"duration/dt = {t.shape[0]:.3g} samples are too many; raise dt or "
                            "shorten task.duration")
    U = _goal_schedules(models, problem, t, dt)
    seq = Sequence(models, [(u[m.structure.goal["position"], 0],
                             u[m.structure.goal["orientation"], 0] if ori else None) for m, u in zip(models, U)],
                   stop=[s.get("stop", False) for s in segs], time_scale=kap,
                   switch_radius=[s.get("switch_radius", SWITCH_RADIUS) for s in segs],
                   switch_angle=[s.get("switch_angle", SWITCH_ANGLE) for s in segs])
    filt = task.get("filter", "qp")
    shapes = problem.make_obstacles() if filt != "none" else []   # (else measured only)
    if robot is not None:
        check_goals(robot, models, U)
        if shapes:
            warnings.warn(ROBOT_OBSTACLES_NOTE.format(source=problem.source), CdmpWarning, stacklevel=2)
    planner = SequencePlanner(seq, limits=limits, dt=dt, filter=filt, time_scale=task.get("time_scale", 1.0),
                              obstacles=shapes or None, robot=robot)
    m0 = models[0]
    planner.reset(task.get("start_position", m0.start_position),
                  task.get("start_orientation", m0.start_orientation) if ori else None,
                  task.get("start_velocity"), task.get("start_angular_velocity") if ori else None)
    n = t.shape[0]
    r = {k: np.empty((n, 3)) for k in ("position", "velocity", "goal_position")}
    r.update(tau=np.empty(n), phase=np.empty(n), segment=np.empty(n, int), feasible=np.ones(n, bool),
             blocked=np.zeros(n, bool))
    if ori:
        r.update(orientation=np.empty((n, 4)), angular_velocity=np.empty((n, 3)), goal_orientation=np.empty((n, 4)))
    joints = None if robot is None else JointColumns(n, robot.n)
    for k in range(n):
        i = planner.segment
        G = models[i].structure.goal
        u = U[i][:, k]
        if joints is not None:
            joints.start()
        ref = planner.step(u[G["position"]], u[G["orientation"]] if ori else None, u[G["velocity"]],
                           u[G["angular_velocity"]] if ori else None)
        if joints is not None:
            joints.record(k, ref, planner)
        r["position"][k], r["velocity"][k], r["goal_position"][k] = ref.position, ref.velocity, u[G["position"]]
        r["tau"][k], r["phase"][k], r["segment"][k], r["feasible"][k] = ref.tau, ref.phase, i, ref.feasible
        r["blocked"][k] = ref.blocked
        if ori:
            r["orientation"][k], r["angular_velocity"][k] = ref.orientation, ref.angular_velocity
            r["goal_orientation"][k] = u[G["orientation"]]
    grad = lambda a: np.gradient(a, dt, axis=0)  # noqa: E731  (as plan_stage.planner_planner)
    traj = PlannedTrajectory(t=t, position=r["position"], velocity=r["velocity"], acceleration=grad(r["velocity"]),
                             orientation=r.get("orientation"), angular_velocity=r.get("angular_velocity"),
                             angular_acceleration=grad(r["angular_velocity"]) if ori else None,
                             tau=r["tau"], phase=r["phase"], goal_position=r["goal_position"],
                             goal_orientation=r.get("goal_orientation"), blocked=r["blocked"],
                             feasible=r["feasible"], obstacles_enforced=bool(shapes),
                             **({} if joints is None else joints.fields(planner)))
    return traj, r["segment"], planner, U


def _emitted_differences(traj, dt: float) -> dict[str, np.ndarray | None]:
    """Per sample, the norms of the first and second differences (/dt, /dt²) of the emitted
    positions and rotation vectors (at rest before the first sample): what a position-controlled
    arm reads. Keys ``v, a`` (linear) and ``w, alpha`` (angular; None without orientation)."""
    def norms(d):                                     # d[k]: the step into sample k (0 before the start)
        v = np.vstack([np.zeros(3), d / dt])
        return np.linalg.norm(v[1:], axis=1), np.linalg.norm(np.diff(v, axis=0), axis=1) / dt
    out = dict(zip(("v", "a"), norms(np.diff(np.vstack([traj.position[:1], traj.position]), axis=0))))
    out["w"] = out["alpha"] = None
    if traj.orientation is not None:
        q = traj.orientation
        out["w"], out["alpha"] = norms(np.vstack([np.zeros(3), Q.log_error(q[1:], q[:-1])]))
    return out


def _segment_entries(problem, models, fits, traj, seg, planner, U, robot=None) -> list[dict]:
    """The report's ``sequence`` list (see :func:`solve_sequence`)."""
    dt = float(traj.t[1] - traj.t[0]) if traj.t.shape[0] > 1 else problem.task.get("dt", 0.001)
    e = _emitted_differences(traj, dt)
    starts = {s["segment"]: s for s in planner.switches}
    out = []
    for i, (m, fit) in enumerate(zip(models, fits)):
        G = m.structure.goal
        gp = U[i][G["position"]].T
        run = np.flatnonzero(seg >= i)
        entry = {"index": i, "demo": dict(problem.sequence[i]["demo"]), "stop": planner.sequence.stop[i],
                 "time_scale": planner._kappa(i), "goal_position": gp[0].tolist(),
                 "fit": {k: fit[k] for k in ("method", "rmse_position", "rmse_orientation", "seconds", "n_basis",
                                            "n_demonstrations")},
                 "start_time": float(starts[i]["t"]) if i in starts else (0.0 if i == 0 else None)}
        if m.has_orientation:
            entry["goal_orientation"] = U[i][G["orientation"], 0].tolist()
        if run.size:
            d = np.linalg.norm(traj.position[run] - gp[run], axis=1)
            entry["pass_distance"] = float(d.min())
            if m.has_orientation:
                entry["pass_angle"] = float(Q.angle_between(traj.orientation[run], U[i][G["orientation"]].T[run]).min())
        nxt = starts.get(i + 1)
        entry["switch_time"] = None if nxt is None else float(nxt["t"])
        if nxt is not None:
            peak = lambda key, w: None if e[key] is None else float(e[key][w].max())  # noqa: E731
            k = int(round(nxt["t"] / dt))
            win = slice(max(k - int(round(SWITCH_WINDOW / dt)), 0), k + int(round(SWITCH_WINDOW / dt)) + 1)
            entry.update(switch_distance=nxt["distance"], switch_angle=nxt["angle"] if m.has_orientation else None,
                         switch_speed=nxt["speed"], switch_angular_speed=nxt["angular_speed"],
                         peak_linear_speed_at_switch=peak("v", win), peak_angular_speed_at_switch=peak("w", win),
                         peak_linear_acceleration_at_switch=peak("a", win),
                         peak_angular_acceleration_at_switch=peak("alpha", win))
            if robot is not None:
                entry.update(switch_joint_entries(traj, nxt, win, dt, robot))
        out.append(entry)
    return out


def _certificate(problem, models, limits, planner, U, certifier, progress) -> dict:
    """Each segment certified at its executed task (from the pose at which it took over); combined."""
    from .certify_stage import certify_stage
    starts = {s["segment"]: s for s in planner.switches}
    certs = []
    for i, m in enumerate(models):
        G = m.structure.goal
        task = {"dt": planner.dt, "filter": planner.filter, "goal_position": U[i][G["position"], 0]}
        if m.has_orientation:
            task["goal_orientation"] = U[i][G["orientation"], 0]
        if i in starts:
            task["start_position"] = starts[i]["position"]
        elif i == 0 and "start_position" in problem.task:
            task["start_position"] = problem.task["start_position"]
        seg = problem.sequence[i]
        for k in ("goal_velocity", "goal_motion_duration"):
            if k in seg:
                task[k] = seg[k]
        certs.append(certify_stage(m, segment_problem(problem, i, task), limits, None, None, certifier, progress))
    keys = {k for c in certs for k in (c.get("margin") or {})}
    margin = {k: min(c["margin"][k] for c in certs if k in (c.get("margin") or {})) for k in sorted(keys)}
    return {"holds": all(c["holds"] for c in certs), "method": certs[0].get("method"), "margin": margin,
            "verdict": certs[0].get("verdict"), "bounds": limits.to_dict(), "segments": certs,
            "seconds": sum(c.get("seconds", 0.0) for c in certs),
            "note": "each segment certified at its executed task (from the pose at which it took over); across "
                    "the switches the bounds hold because the filter carries the executed twist and its "
                    "difference into the next segment (docs/sequence.md)"}


def solve_sequence(problem, out_dir=None, *, plots: bool = True, planner=None, certifier=None,
                   progress: Callable[[str], None] | None = None, save_model: bool = True,
                   save_trajectory: bool = False) -> dict:
    """:func:`cdmp.app.report.solve` of a ``[[sequence]]`` problem.

    The report has the usual ``fit`` (the worst segment's RMSE, the summed time), ``plan`` (the
    whole motion, measured as :func:`cdmp.app.metrics.trajectory_metrics` against the active
    segment's goal) and ``certificate`` (every segment's, under ``segments``) sections, and
    ``sequence``: per segment ``fit``, ``goal_position``, ``pass_distance`` (m, the closest the
    emitted poses came to its goal from its start on; the last segment: to the final goal),
    ``pass_angle``, ``start_time``, ``switch_time`` (s, or None), ``switch_distance``,
    ``switch_speed``, ``switch_angular_speed`` (the twist handed over) and
    ``peak_{linear,angular}_{speed,acceleration}_at_switch`` (the emitted poses' first and second
    differences within :data:`SWITCH_WINDOW` s of the switch). Files: ``model_<i>.json``.

    With ``[robot]`` (:mod:`cdmp.app.sequence_robot`): the arm in the loop through every switch,
    the report's ``robot`` section (:func:`cdmp.app.robot_stage.robot_stage`: joint violations
    read from the joint reference, FK mismatch, ...), per switch ``switch_joint_position``,
    ``switch_joint_velocity``, ``peak_joint_velocity_ratio_at_switch``,
    ``peak_joint_acceleration_at_switch``; files ``joint_trajectory.csv`` / ``.json`` (with
    ``save_trajectory``), figure ``robot.png`` and the arm in ``view.html``.
    """
    from .fit_stage import fit_stage
    from .metrics import trajectory_metrics
    from .obstacle_tables import obstacle_metrics
    from .plot import save_report_figures
    from .report import write_report
    from .robot_stage import load_robot, robot_stage, write_joint_trajectory
    from .sanity import unit_warnings
    progress = progress or (lambda _m: None)
    if planner is not None:
        raise ProblemError(f"{problem.source}: a [[sequence]] problem is planned by the sequence planner; "
                           "a planner= stage function is not supported")
    t0 = time.perf_counter()
    if out_dir is not None:
        check_output_dir(out_dir)
    limits = problem.make_limits()
    models, fits, demos = [], [], []
    for i in range(len(problem.sequence)):
        sp = segment_problem(problem, i)
        with _segment_errors(problem.source, i):
            demo = sp.load_demonstration()
        for w in unit_warnings(demo, limits):
            warnings.warn(f"sequence[{i}]: {w}", CdmpWarning, stacklevel=2)
        progress(f"segment {i}:")
        with _segment_errors(problem.source, i):
            model, sec = fit_stage(sp, demo, progress)
        models.append(model)
        fits.append(sec)
        demos.append(demo)
    try:
        Sequence(models, [(m.goal_position, m.goal_orientation) for m in models])
    except CdmpError as e:
        raise problem.error("sequence", str(e)) from e
    robot = None if problem.robot is None else load_robot(problem, demos[0])[0]   # (placement: refused)
    progress(f"planning the sequence of {len(models)} primitives"
             + ("" if robot is None else f" with {robot.name} in the loop"))
    tp = time.perf_counter()
    traj, seg, pl, U = plan_sequence(models, problem, limits, robot)
    plan = {"method": "sequence", **trajectory_metrics(traj, limits), "seconds": time.perf_counter() - tp,
            "filter": pl.filter, "switch_times": [s["t"] for s in pl.switches]}
    plan.update(obstacle_metrics(problem.make_obstacles(), traj.t - traj.t[0], traj.position, traj.blocked,
                                 traj.feasible, traj.obstacles_enforced))
    if len(pl.switches) < len(models) - 1:
        warnings.warn(f"{problem.source}: sequence[{len(pl.switches) + 1}] never started within task.duration = "
                      f"{traj.t[-1]:g} s (segment {len(pl.switches)} did not come within its switch radius); "
                      "raise task.duration or the segment's switch_radius / switch_angle", CdmpWarning, stacklevel=2)
    progress(f"planned: {len(pl.switches)} switch(es), final error {plan['final_position_error'] * 1e3:.3g} mm, "
             f"{plan['limit_violations']} limit violation(s)")
    cert = _certificate(problem, models, limits, pl, U, certifier, progress)
    fit = {"method": fits[0]["method"], "n_basis": fits[0]["n_basis"],
           "rmse_position": max(f["rmse_position"] for f in fits),
           "rmse_orientation": (None if fits[0]["rmse_orientation"] is None
                                else max(f["rmse_orientation"] for f in fits)),
           "seconds": sum(f["seconds"] for f in fits), "n_segments": len(fits),
           "note": "rmse_*: the worst segment's (each segment's under sequence[i].fit)"}
    d0 = demos[0]
    report = {"cdmp_version": __version__, "problem": problem.to_dict(),
              "demo": {"n_samples": d0.n_samples, "duration": d0.duration, "has_orientation": d0.has_orientation,
                       "quaternion_sign_flips": d0.n_flips, "note": "the first segment's demonstration"},
              "fit": fit, "plan": plan, "certificate": cert,
              "sequence": _segment_entries(problem, models, fits, traj, seg, pl, U, robot), "figures": [], "files": []}
    execution = None
    if robot is not None:
        execution, report["robot"] = robot_stage(robot, problem, traj, limits, progress)
    if out_dir is None:
        report["seconds"] = time.perf_counter() - t0
        return report
    with staged_dir(out_dir) as tmp:
        os.makedirs(tmp, exist_ok=True)
        if save_model:
            for i, m in enumerate(models):
                m.save(os.path.join(tmp, f"model_{i}.json"))
                report["files"].append(f"model_{i}.json")
        if save_trajectory:
            traj.to_csv(os.path.join(tmp, "trajectory.csv"))
            report["files"].append("trajectory.csv")
            if robot is not None:                 # what a driver needs, as for one primitive
                write_joint_trajectory(traj, os.path.join(tmp, "joint_trajectory.csv"),
                                       os.path.join(tmp, "joint_trajectory.json"))
                report["files"] += ["joint_trajectory.csv", "joint_trajectory.json"]
        if plots:
            progress("drawing figures")
            report["figures"] = save_report_figures(traj, None, limits, tmp, title=problem.name,
                                                    obstacles=problem.make_obstacles())
            from .viewer import write_view
            arm = None
            if execution is not None:
                from .plot import plot_execution
                from .viewer import ANIMATION_FRAMES, arm_points
                plot_execution(execution, traj.goal_position, os.path.join(tmp, "robot.png"),
                               title=f"{problem.name}: {robot.name}")
                report["figures"].append("robot.png")
                arm = arm_points(robot, execution.q[np.linspace(0, len(execution.q) - 1, ANIMATION_FRAMES).astype(int)])
            progress("writing view.html (interactive 3-D, self-contained)")
            write_view(os.path.join(tmp, "view.html"), traj, arm=arm, title=problem.name)
            report["files"].append("view.html")
        report["seconds"] = time.perf_counter() - t0
        write_report(report, os.path.join(tmp, "report.json"))
    return report
