"""The ``cdmp`` command: solve problem files, fit, plan, certify and plot.

Run ``cdmp --help`` or ``cdmp COMMAND --help``. Exit status:

====  =====================================================================
0     success
1     bad input (problem, model or data file; parameter) or infeasible task;
      with ``--strict`` also a plan that breaks a limit, misses the goal or
      whose certificate does not hold
2     usage error (unknown option, missing argument)
3     internal error (a bug: please report it with the ``--debug`` traceback)
130   interrupted (Ctrl-C)
====  =====================================================================

Errors are one line on stderr (``cdmp: error: ...``); ``--debug`` adds the traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import traceback
import warnings
from collections.abc import Sequence

from .. import __version__
from ..errors import CdmpError, CdmpWarning, ProblemError, one_line
from ..io import atomic_write_json, check_output_file, jsonable
from ..model.primitive import MODEL_MARKER, CompositeDMP
from ..model.trajectory import TRAJECTORY_MARKER, Trajectory
from ..progress import COMPILING, set_listener
from . import batch
from .builtin import DEFAULT_PROBLEM, PROBLEMS, problem_dict
from .bundled import bundled_problem_path, cmd_problems
from .certify_stage import certify_stage
from .cli_output import Output, _Failed, _Usage, cert_lines, default_output, fmt, plan_lines, shown, verdicts
from .fit_stage import fit_stage
from .obstacle_tables import check_obstacle_task
from .plan_stage import plan_stage
from .plot import save_report_figures
from .problem import (
    Problem,
    apply_overrides,
    builtin_problem,
    load_problem,
    problem_from_dict,
    read_problem_data,
)
from .report import solve
from .sanity import demo_summary, summary_lines, unit_warnings
from .schema import ORIENTATION_TASK_FIELDS
from .sequence_stage import segment_problem, sequence_lines
from .viewer import write_view

__all__ = ["main", "build_parser", "EXIT_OK", "EXIT_INPUT", "EXIT_USAGE", "EXIT_INTERNAL"]

EXIT_OK, EXIT_INPUT, EXIT_USAGE, EXIT_INTERNAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 130

_EPILOG = """\
examples:
  cdmp solve                                   the paper's Fig. 7 composite moving-goal case
  cdmp solve problems/paper_fig4_moving_goal.toml --out out/fig4
  cdmp solve P.toml --set task.dt=0.005 --set fit.method=gd
  cdmp fit P.toml --out model.json
  cdmp plan model.json P.toml --out trajectory.csv
  cdmp certify model.json P.toml --out certificate.json
  cdmp plot trajectory.csv --problem P.toml --out figures/
  cdmp check P.toml
  cdmp problems                                the bundled problem files
  cdmp problems copy paper_fig4_moving_goal .  write one out, to edit
  cdmp batch P.toml --demos data/*.npy --out out/batch --sweep task.time_scale=1.0,1.5

exit status: 0 ok, 1 bad input or infeasible (and, with --strict, a failed check),
2 usage, 3 internal error (rerun with --debug for the traceback).
The problem file format: README.md beside the bundled problems ('cdmp problems' prints where).
"""


def _problem(args) -> Problem:
    sets = getattr(args, "set", None) or []
    if getattr(args, "problem", None) and getattr(args, "builtin", None):
        raise _Usage("give a PROBLEM file or --builtin, not both")
    if getattr(args, "problem", None):
        return _named_problem(args.problem, sets)
    return builtin_problem(getattr(args, "builtin", None), sets)


def _named_problem(name: str, sets=None) -> Problem:
    path = _problem_source(name)
    return builtin_problem(name, sets) if path is None else load_problem(path, sets)


def _problem_source(name: str) -> str | None:
    """The file of a PROBLEM argument: a path, else a bundled problem's by name (``cdmp solve
    paper_fig4_moving_goal``); None for a built-in problem's name as the output prints it
    (``builtin:paper_fig7``)."""
    if os.path.exists(name) or os.sep in name or "/" in name:
        return name
    if name in PROBLEMS:
        return None
    try:
        return str(bundled_problem_path(name))
    except CdmpError as e:             # neither: say what exists (and the nearest name)
        raise ProblemError(f"{name}: no such problem file; {e} Built-in: {', '.join(PROBLEMS)}") from None


def _strict(args, plan=None, cert=None):
    if not getattr(args, "strict", False):
        return
    why = []
    if plan is not None and plan["limit_violations"]:
        why.append(f"the plan breaks a limit at {plan['limit_violations']} sample(s)")
    if plan is not None and plan.get("obstacle_violations"):
        why.append(f"the plan enters an obstacle at {plan['obstacle_violations']} sample(s)")
    if plan is not None and not plan["goal_reached"]:
        why.append("the plan does not reach the goal (1 mm / 1e-3 rad)")
    if cert is not None and not cert["holds"]:
        why.append(f"the certificate does not hold ({verdicts(cert)})")
    if why:
        raise _Failed("; ".join(why))


# =========================================================================== commands
def cmd_solve(args: argparse.Namespace, out: Output) -> None:
    problem = _problem(args)
    out_dir = args.out or default_output(problem.name)
    report = solve(problem, out_dir, plots=not args.no_plots, progress=out.progress,
                   save_trajectory=args.save_trajectory)
    fit, plan, cert = report["fit"], report["plan"], report["certificate"]
    lines = [f"{problem.name} ({problem.source})",
             f"  fit      {fit['method']}, N = {fit['n_basis']}: reproduction RMSE "
             f"{fmt(fit['rmse_position'], 'mm', 1e3)}"
             + ("" if fit["rmse_orientation"] is None else f" / {fmt(fit['rmse_orientation'], 'rad')}")
             + f" ({fit['seconds']:.2f} s)",
             *plan_lines(plan), *cert_lines(cert), *sequence_lines(report.get("sequence")),
             f"  wrote    {shown(os.path.join(out_dir, 'report.json'))}"
             + (f" and {len(report['figures'])} figure(s)" if report["figures"] else "")]
    out.result({"report": os.path.join(out_dir, "report.json"), **report}, lines)
    _strict(args, plan, cert)


def _single(problem: Problem, command: str) -> Problem:
    """Refuse a ``[[sequence]]`` problem in a command that handles one primitive."""
    if problem.sequence:
        raise ProblemError(f"{problem.source}: sequence: 'cdmp {command}' handles one primitive; solve a "
                           "[[sequence]] problem whole with 'cdmp solve'")
    return problem


def cmd_fit(args: argparse.Namespace, out: Output) -> None:
    problem = _single(_problem(args), "fit")
    path = args.out or _default_file(problem.name, "model.json")
    check_output_file(path, MODEL_MARKER, "cdmp model file")        # before any work
    demo = problem.load_demonstration()
    model, sec = fit_stage(problem, demo, out.progress)
    model.save(path)
    out.result({"model": path, "fit": sec},
               [f"fitted {model!r}: reproduction RMSE {fmt(sec['rmse_position'], 'mm', 1e3)}"
                + ("" if sec["rmse_orientation"] is None else f" / {fmt(sec['rmse_orientation'], 'rad')}"),
                f"wrote {shown(path)}"])


def _default_file(name: str, file: str) -> str:
    """:func:`default_output` for a file, its folder created."""
    path = default_output(name, file)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    return path


def _plan_problem(args, model):
    """The problem of ``plan``/``certify``: a file, or the model's own task with CLI overrides."""
    sets = list(getattr(args, "set", None) or [])
    for opt, key in (("goal_position", "goal_position"), ("goal_velocity", "goal_velocity"),
                     ("goal_motion_duration", "goal_motion_duration"), ("time_scale", "time_scale"),
                     ("duration", "duration"), ("dt", "dt")):
        v = getattr(args, opt, None)
        if v is not None:
            sets.append(f"task.{key}={json.dumps(v)}")
    if args.problem:
        return _single(_named_problem(args.problem, sets), args.command)
    data = apply_overrides({"demo": {"builtin": "paper_fig7"}}, sets, "command line")
    return problem_from_dict(data, source="command line")


def _load_model(path) -> CompositeDMP:
    return CompositeDMP.load(path)


def cmd_plan(args: argparse.Namespace, out: Output) -> None:
    model = _load_model(args.model)
    problem = _plan_problem(args, model)
    path = args.out or _default_file(problem.name, "trajectory.csv")
    check_output_file(path, TRAJECTORY_MARKER, "cdmp trajectory file")   # before any work
    limits = problem.make_limits()
    traj, sec = plan_stage(model, problem, limits, progress=out.progress)
    traj.to_csv(path)
    out.result({"trajectory": path, "plan": sec}, plan_lines(sec) + [f"wrote {shown(path)}"])
    _strict(args, plan=sec)


def cmd_certify(args: argparse.Namespace, out: Output) -> None:
    model = _load_model(args.model)
    problem = _plan_problem(args, model)
    limits = problem.make_limits()
    if not limits.items():
        raise ProblemError(f"{problem.source}: limits: no [limits] given; there is nothing to certify "
                           "(add a [limits] section, e.g. linear_velocity = 0.25)")
    traj, _ = plan_stage(model, problem, limits, progress=out.progress)
    cert = certify_stage(model, problem, limits, problem.make_envelope(), traj, progress=out.progress)
    path = args.out or _default_file(problem.name, "certificate.json")
    atomic_write_json(path, jsonable(cert))
    out.result({"certificate_file": path, "certificate": cert}, cert_lines(cert) + [f"wrote {shown(path)}"])
    _strict(args, cert=cert)


def cmd_plot(args: argparse.Namespace, out: Output) -> None:
    traj = Trajectory.from_csv(args.trajectory)
    limits, demo, title = None, None, os.path.splitext(os.path.basename(args.trajectory))[0]
    obstacles, kappa = None, 1.0
    if args.problem:
        problem = _named_problem(args.problem)
        limits, demo, title = problem.make_limits(), problem.load_demonstration(), problem.name
        obstacles, kappa = problem.make_obstacles(), float(problem.task.get("time_scale", 1.0))
    out_dir = args.out or default_output(title, "figures")
    out.progress(f"drawing figures into {shown(out_dir)}")
    names = save_report_figures(traj, demo, limits, out_dir, title=title, obstacles=obstacles, time_scale=kappa)
    names.append(os.path.basename(write_view(os.path.join(out_dir, "view.html"), traj, demo, obstacles,
                                             title=title)))
    out.result({"figures": [os.path.join(out_dir, n) for n in names]},
               [f"wrote {shown(os.path.join(out_dir, n))}" for n in names])


def cmd_check(args: argparse.Namespace, out: Output) -> None:
    problem = _problem(args)
    demo = problem.load_demonstration()
    if not demo.has_orientation:
        bad = [k for k in ORIENTATION_TASK_FIELDS if k in problem.task]
        if bad:
            raise problem.error(f"task.{bad[0]}", "given, but the demonstration has no orientation; "
                                "remove it or use a demonstration with orientation")
    limits = problem.make_limits()
    problem.make_envelope()
    summary = demo_summary(demo)
    warns = unit_warnings(demo, limits)
    if problem.obstacles:
        summary["obstacles"], more = check_obstacle_task(problem, demo)
        warns += more
    if problem.sequence:                   # every segment's demonstration (the first one is [demo])
        for i in range(1, len(problem.sequence)):
            d = segment_problem(problem, i).load_demonstration()
            warns += [f"sequence[{i}]: {w}" for w in unit_warnings(d, limits)]
            summary.setdefault("sequence", []).append(demo_summary(d))
    lines = [f"{problem.source}: {'ok' if not warns else f'read, with {len(warns)} warning(s)'} ({demo!r})"
             + (f", {len(problem.sequence)} segments" if problem.sequence else ""),
             *summary_lines(summary)]
    if problem.obstacles:
        o = summary["obstacles"]
        lines.append(f"  obstacles {o['count']} ({', '.join(o['shapes'])}); clearance of the start "
                     f"{fmt(o['start_clearance'], 'mm', 1e3)}, of the final goal {fmt(o['goal_clearance'], 'mm', 1e3)}")
    out.result({"problem": problem.to_dict(), "demo": summary, "warnings": warns}, lines)
    for w in warns:
        warnings.warn(w, CdmpWarning, stacklevel=2)
    if warns and getattr(args, "strict", False):
        raise _Failed(f"{len(warns)} unit warning(s): {warns[0]}")


def _batch_template(args) -> tuple[dict, str | None, str]:
    """The template of ``batch`` (a file, a bundled or a built-in problem, with ``--set``), validated as is."""
    if args.problem and args.builtin:
        raise _Usage("give a PROBLEM file or --builtin, not both")
    path = _problem_source(args.problem) if args.problem else None
    if path is None:
        name = args.problem or args.builtin or DEFAULT_PROBLEM
        data, base, src = problem_dict(name), None, f"builtin:{name}"
    else:
        data, base, src = read_problem_data(path), os.path.dirname(os.path.abspath(path)), path
    data = apply_overrides(data, args.set, src)
    _single(problem_from_dict(data, source=src, base_dir=base), "batch")
    return data, base, src


def _batch_lines(summary: dict, out_dir: str) -> list[str]:
    lines = [f"batch: {summary['jobs']} job(s), {summary['done']} done, {summary['failed']} failed, "
             f"{summary['skipped']} skipped (already in results.jsonl)",
             f"  {'figure':32s} {'median':>12s} {'worst':>12s}"]
    for key, m in summary["metrics"].items():
        lines.append(f"  {key:32s} {fmt(m['median'], digits=4):>12s} {fmt(m['worst'], digits=4):>12s}")
    share = summary["certificate_holds"]
    lines.append(f"  {'certificate.holds (share)':32s} {fmt(share, digits=4):>12s}")
    lines.append(f"  wrote    {os.path.join(out_dir, batch.RESULTS_FILE)} and {batch.SUMMARY_FILE}")
    return lines


def cmd_batch(args: argparse.Namespace, out: Output) -> None:
    # the jobs' own nlp/certify milestones would flood the progress line: keep the compilations only
    set_listener(lambda msg: out.progress(msg) if msg.startswith(COMPILING) else None)
    template, base, src = _batch_template(args)
    sweeps = dict(batch.parse_sweep(item) for item in args.sweep or ())
    for key, values in sweeps.items():             # a bad swept key or value: exit 1 before any job
        for v in values:
            problem_from_dict(batch.job_problem_dict(template, {"set": {key: v}}), source=f"--sweep {key}",
                              base_dir=base)
    jobs = batch.jobs_from(template, args.demos, sweeps)
    if args.workers is not None and args.workers < 0:
        raise _Usage(f"--workers: must be >= 0, got {args.workers}")
    kw = dict(out_dir=args.out, resume=args.resume, figures=args.figures, progress=out.progress,
              base_dir=base, source=src)
    out.progress(f"{len(jobs)} job(s)")
    if args.workers == 0:
        rows = batch.run(template, jobs, None, **kw)
    else:
        with batch.local_client(args.workers, args.scheduler) as client:
            out.progress(f"Dask: {len(client.scheduler_info().get('workers', {}))} worker(s) at "
                         f"{client.scheduler.address}")
            rows = batch.run(template, jobs, client, **kw)
    with open(os.path.join(args.out, batch.SUMMARY_FILE)) as f:
        summary = json.load(f)
    out.result({"results": os.path.join(args.out, batch.RESULTS_FILE), "summary": summary,
                "rows": len(rows)}, _batch_lines(summary, args.out))


# =========================================================================== parser
def _common_options() -> argparse.ArgumentParser:
    """``--quiet``, ``--json``, ``--debug``: accepted before and after the command."""
    common = argparse.ArgumentParser(add_help=False)
    g = common.add_argument_group("output")
    g.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                   help="print nothing but errors")
    g.add_argument("--json", action="store_true", default=argparse.SUPPRESS,
                   help="print a machine-readable JSON summary on stdout")
    g.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                   help="show the full traceback on errors")
    return common


def _problem_args(sp: argparse.ArgumentParser, optional: bool = True) -> None:
    if optional:
        sp.add_argument("problem", nargs="?", metavar="PROBLEM",
                        help="problem file (TOML); default: the built-in paper Fig. 7 problem")
        sp.add_argument("--builtin", choices=list(PROBLEMS),
                        help="run this built-in problem instead of a file")
    sp.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                    help="override one problem field (TOML value), e.g. --set task.dt=0.005; "
                         "repeatable")


def _task_args(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("model", metavar="MODEL.json", help="a model written by 'cdmp fit'")
    sp.add_argument("problem", nargs="?", metavar="PROBLEM",
                    help="problem file for [task], [limits], [envelope] (default: the model's "
                         "own demonstrated task, no limits)")
    sp.add_argument("--goal-position", type=float, nargs=3, metavar=("X", "Y", "Z"),
                    help="goal position, m")
    sp.add_argument("--goal-velocity", type=float, nargs=3, metavar=("VX", "VY", "VZ"),
                    help="goal velocity while it moves, m/s")
    sp.add_argument("--goal-motion-duration", type=float, metavar="S", help="how long the goal moves, s")
    sp.add_argument("--time-scale", type=float, metavar="K", help="kappa (2 = twice as slow)")
    sp.add_argument("--duration", type=float, metavar="S", help="planned duration, s")
    sp.add_argument("--dt", type=float, metavar="S", help="time step, s")
    _problem_args(sp, optional=False)


def _add_commands(sub, common: argparse.ArgumentParser) -> None:
    def add(name, help_, func, **kw):
        sp = sub.add_parser(name, parents=[common], help=help_, description=help_,
                            formatter_class=argparse.RawDescriptionHelpFormatter, **kw)
        sp.set_defaults(func=func)
        return sp

    sp = add("solve", "fit, plan and certify a problem; write report.json and PNG figures",
             cmd_solve, epilog="Writes DIR/report.json, DIR/model.json and DIR/*.png.")
    _problem_args(sp)
    sp.add_argument("--out", "-o", metavar="DIR",
                    help="output folder (default: cdmp-output/<problem name>)")
    sp.add_argument("--no-plots", action="store_true", help="skip the figures")
    sp.add_argument("--save-trajectory", action="store_true",
                    help="also write DIR/trajectory.csv; with [robot] also DIR/joint_trajectory.csv (t, q, qd) "
                         "and DIR/joint_trajectory.json (a ROS JointTrajectory)")
    sp.add_argument("--strict", action="store_true",
                    help="exit 1 if the plan breaks a limit, misses the goal or is not certified")

    sp = add("fit", "fit the problem's demonstration; write the model (JSON)", cmd_fit)
    _problem_args(sp)
    sp.add_argument("--out", "-o", metavar="MODEL.json", help="model file (default: <name>.model.json)")

    sp = add("plan", "plan a task with a model; write the trajectory (CSV)", cmd_plan)
    _task_args(sp)
    sp.add_argument("--out", "-o", metavar="TRAJ.csv", help="trajectory file (default: trajectory.csv)")
    sp.add_argument("--strict", action="store_true", help="exit 1 if a limit breaks or the goal is missed")

    sp = add("certify", "check the velocity bounds of a model over the problem's task and envelope",
             cmd_certify)
    _task_args(sp)
    sp.add_argument("--out", "-o", metavar="CERT.json", help="certificate file (default: certificate.json)")
    sp.add_argument("--strict", action="store_true", help="exit 1 if the certificate does not hold")

    sp = add("plot", "draw the figures of a trajectory written by 'cdmp plan'", cmd_plot)
    sp.add_argument("trajectory", metavar="TRAJ.csv")
    sp.add_argument("--problem", metavar="PROBLEM", help="problem file: adds its limits and demonstration")
    sp.add_argument("--out", "-o", metavar="DIR", help="output folder (default: figures)")

    sp = add("batch", "run fit -> plan -> certify over many demonstrations and swept keys (Dask)",
             cmd_batch, epilog="Writes DIR/results.jsonl (one JSON line per job) and DIR/summary.json; "
                               "see docs/batch.md.")
    _problem_args(sp)
    sp.add_argument("--demos", nargs="+", required=True, metavar="FILE",
                    help="demonstrations: .csv, .npz, .npy (every demo of it), lasa:NAME[:INDEX]")
    sp.add_argument("--out", "-o", required=True, metavar="DIR", help="output folder")
    g = sp.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, metavar="N",
                   help="local Dask worker processes (default: the cores; 0: serially in this process)")
    g.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. tcp://host:8786")
    sp.add_argument("--sweep", action="append", metavar="SECTION.KEY=V1,V2,...",
                    help="values of a key (TOML), one job per combination; repeatable")
    sp.add_argument("--resume", action="store_true", help="skip the jobs already in DIR/results.jsonl")
    sp.add_argument("--figures", action="store_true", help="also write each job's figures into DIR/jobs/ID")

    sp = add("check", "validate a problem file and its demonstration without solving; print what was "
             "read and warn on implausible units", cmd_check)
    _problem_args(sp)
    sp.add_argument("--strict", action="store_true", help="exit 1 when a unit warning is printed")

    sp = add("problems", "list the bundled problem files, show one, or copy one out to edit", cmd_problems)
    sp.add_argument("action", nargs="?", choices=("list", "show", "copy"), help="default: list")
    sp.add_argument("name", nargs="?", metavar="NAME", help="a bundled problem (as listed)")
    sp.add_argument("folder", nargs="?", metavar="DIR", help="copy: the folder to write NAME.toml into")
    sp.add_argument("--force", action="store_true", help="copy: overwrite an existing file")


def build_parser() -> argparse.ArgumentParser:
    """The ``cdmp`` argument parser (commands ``solve, fit, plan, certify, plot, check, batch``)."""
    common = _common_options()
    p = argparse.ArgumentParser(
        prog="cdmp", parents=[common], formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Composite (position + orientation) dynamic movement primitives: fit one "
                    "demonstration, replay it toward new and moving goals within velocity limits.",
        epilog=_EPILOG)
    p.add_argument("--version", action="version", version=f"cdmp {__version__}")
    _add_commands(p.add_subparsers(dest="command", metavar="COMMAND"), common)
    return p


# =========================================================================== running

def _run(args: argparse.Namespace, out: Output) -> int:
    """Run the command of ``args``; map its outcome to an exit status with a one-line message."""
    debug = getattr(args, "debug", False)

    def show_warning(message, category, filename, lineno, file=None, line=None):
        if not out.quiet:
            print(f"cdmp: warning: {one_line(message)}", file=sys.stderr)

    def fail(code, msg):
        if debug:
            traceback.print_exc()
        print(f"cdmp: error: {one_line(msg)}", file=sys.stderr)
        return code

    with warnings.catch_warnings():
        warnings.showwarning = show_warning
        previous = set_listener(out.progress)   # C compilation, the nlp fit's and certification's milestones
        try:
            args.func(args, out)
        except _Usage as e:
            return fail(EXIT_USAGE, e)
        except CdmpError as e:  # bad input, an infeasible task, a failed --strict check
            return fail(EXIT_INPUT, e)
        except OSError as e:  # e.g. the output folder cannot be written
            return fail(EXIT_INPUT, f"{e.strerror or e}: {e.filename}" if e.filename else e)
        except KeyboardInterrupt:
            print("cdmp: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        except Exception as e:  # a bug: short message, traceback with --debug
            return fail(EXIT_INTERNAL, f"internal error: {type(e).__name__}: {e} "
                        "(rerun with --debug for the traceback and please report it)")
        finally:
            set_listener(previous)
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cdmp`` command; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse: --help / --version (0) or usage errors (2)
        return int(e.code or 0) if isinstance(e.code, int) else EXIT_USAGE
    if getattr(args, "command", None) is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    return _run(args, Output(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
