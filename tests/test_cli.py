"""The ``cdmp`` command: solve (default and every problem file), subcommands, exit codes, errors."""

import functools
import json
import os
import pathlib
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import cdmp
from cdmp.app import cli, report
from cdmp.app.problem import builtin_problem
from cdmp.model.trajectory import Trajectory

ROOT = pathlib.Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"
DESIGN_KEYS = {"fit": ["method", "rmse_position", "rmse_orientation", "seconds"],
               "plan": ["final_position_error", "final_orientation_error", "max_linear_speed",
                        "max_angular_speed", "limit_violations"],
               "certificate": ["holds", "method", "margin"]}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run(*argv):
    """``cdmp ARGV`` in a subprocess, from the repository root (so ``import cdmp`` is this tree)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "cdmp", *map(str, argv)], capture_output=True,
                          text=True, env=env, timeout=300)


def main(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_nontrivial_png(path):
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, path
    assert len(data) > 15_000, path                     # a drawn figure, not an empty canvas
    import matplotlib.image as mpimg
    img = mpimg.imread(str(path))
    assert img.shape[0] > 200 and img.shape[1] > 200
    rgb = img[..., :3]
    ink = (rgb.min(axis=2) < 0.5).mean()                # fraction of dark (drawn) pixels
    colour = (rgb.max(axis=2) - rgb.min(axis=2) > 0.3).mean()   # coloured curves
    assert 0.005 < ink < 0.6 and colour > 0.001, (path, ink, colour)


def check_report(report, out_dir):
    for sec, keys in DESIGN_KEYS.items():
        for k in keys:
            assert k in report[sec], f"{sec}.{k}"
    assert report["figures"], "no figures"
    for name in report["figures"]:
        assert_nontrivial_png(out_dir / name)
    stored = json.loads((out_dir / "report.json").read_text())
    assert stored == {k: v for k, v in json.loads(json.dumps(report)).items() if k != "report"}


# --------------------------------------------------------------------------- must show 1
def test_solve_without_argument_reaches_moving_goal(tmp_path):
    r = run("solve", "--out", tmp_path, "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    check_report(report, tmp_path)
    plan = report["plan"]
    assert report["problem"]["demo"] == {"builtin": "paper_fig7"}
    assert plan["final_position_error"] <= 1e-3 and plan["final_orientation_error"] <= 1e-3
    assert plan["limit_violations"] == 0 and plan["goal_reached"]
    assert report["certificate"]["holds"] is True
    # the goal really moved (the task is a moving-goal one) and the plan ends at the moved goal
    task = report["problem"]["task"]
    g_end = np.add(task["goal_position"], np.multiply(task["goal_velocity"], task["goal_motion_duration"]))
    model = cdmp.CompositeDMP.load(tmp_path / "model.json")
    assert np.linalg.norm(g_end - model.goal_position) > 0.05


# --------------------------------------------------------------------------- must show 2
FAST = {  # fast settings for the test suite (the files themselves stay as documented)
    "robotasks_pouring_safe.toml": ["task.dt=0.002"],
    "panda_reach_pour_sequence.toml": ["certify.effort=0.1"],   # (its certificate is robotasks_reach_pour_sequence's)
}


@pytest.mark.parametrize("file", sorted(p.name for p in PROBLEMS.glob("*.toml")))
def test_every_problem_file_solves(tmp_path, capsys, file):
    sets = list(FAST.get(file, []))
    argv = ["solve", PROBLEMS / file, "--out", tmp_path, "--save-trajectory"]
    for s in sets:
        argv += ["--set", s]
    code, out, err = main(capsys, *argv)
    assert code == 0, err
    report = json.loads((tmp_path / "report.json").read_text())
    check_report(report, tmp_path)
    # the report tells the truth about the trajectory it planned
    tr = Trajectory.from_csv(tmp_path / "trajectory.csv")
    plan = report["plan"]
    assert plan["max_linear_speed"] == pytest.approx(tr.speed.max(), rel=1e-6)
    assert plan["final_position_error"] == pytest.approx(
        np.linalg.norm(tr.position[-1] - tr.goal_position[-1]), rel=1e-6, abs=1e-10)
    if tr.orientation is not None:
        assert plan["max_angular_speed"] == pytest.approx(tr.angular_speed.max(), rel=1e-6)
    bound = report["certificate"].get("bounds", {}).get("linear_velocity")
    if bound is not None:
        assert plan["violations"]["linear_velocity"] == int(np.sum(tr.speed > bound * (1 + 1e-9)))
    assert plan["limit_violations"] == 0 and report["certificate"]["holds"]
    if report["fit"]["method"] == "nlp":       # the constrained fit's bounds bind (issue #20)
        fit = report["fit"]
        assert fit["solver"]["position"]["status"] != "no active bound"
        for k in ("linear_velocity", "angular_velocity"):
            assert fit["peak_nominal_lstsq"][k] > report["problem"]["limits"][k] >= fit["peak_envelope"][k]
    if "robot" in report:                      # issue 6: the execution on the arm, in report.json
        rob = report["robot"]
        for k in ("name", "joint_velocity_violations", "joint_position_violations",
                  "peak_joint_velocity_ratio", "max_tracking_error_position",
                  "max_tracking_error_orientation"):
            assert k in rob, k
        assert rob["joint_velocity_violations"] == 0 and rob["joint_position_violations"] == 0
        assert rob["cartesian_violations"] == 0
        assert max(rob["peak_joint_velocity_ratio"]) <= 1.0
        assert rob["max_tracking_error_position"] <= 1e-3 and rob["max_tracking_error_orientation"] <= 1e-2
        assert rob["final_position_error"] <= 1e-3
        assert "robot.png" in report["figures"]


def test_tight_limit_is_reported_and_strict_fails(tmp_path, capsys):
    """Without the safety filter a tight limit is broken, reported, and --strict fails."""
    code, out, err = main(capsys, "solve", "--out", tmp_path, "--no-plots", "--json",
                          "--set", "limits.linear_velocity=0.1", "--set", 'task.filter="none"', "--strict")
    assert code == 1 and "breaks a limit" in err
    report = json.loads(out)
    assert report["plan"]["limit_violations"] > 0
    assert report["certificate"]["holds"] is False
    # margin = 1 - peak/limit over the envelope, which contains the planned task
    assert report["certificate"]["margin"]["linear_velocity"] <= 1 - report["plan"]["max_linear_speed"] / 0.1 + 1e-9


def test_tight_limit_is_kept_by_the_qp_filter(tmp_path, capsys):
    """With the planner's QP filter (the default) the same tight limit holds at every step."""
    code, out, err = main(capsys, "solve", "--out", tmp_path, "--no-plots", "--json",
                          "--set", "limits.linear_velocity=0.1", "--strict")
    report = json.loads(out)
    assert report["plan"]["method"] == "planner"
    assert report["plan"]["limit_violations"] == 0
    assert report["plan"]["max_linear_speed"] <= 0.1 * (1 + 1e-9)
    assert report["plan"]["final_position_error"] < 1e-3


# --------------------------------------------------------------------------- must show 4
def _fig7_problem(tmp_path, extra="", demo='builtin = "paper_fig7"'):
    p = tmp_path / "bad.toml"
    p.write_text(f"[demo]\n{demo}\n[task]\nduration = 5.0\n{extra}")
    return p


BAD_PROBLEMS = [
    ("missing demo file", dict(demo='file = "nowhere/demo.csv"'), "demo.file"),
    ("wrong shapes", dict(extra="goal_position = [0.5, 0.1]\n"), "task.goal_position"),
    ("wrong demo shape", dict(demo='file = "bad.npy"'), "demo.file"),
    ("unknown key", dict(extra="goal_postion = [0.5, 0.1, 0.3]\n"), "task.goal_postion"),
    ("negative dt", dict(extra="dt = -0.001\n"), "task.dt"),
    ("non-unit quaternion goal", dict(extra="goal_orientation = [1.0, 1.0, 0.0, 0.0]\n"),
     "task.goal_orientation"),
]


@pytest.mark.parametrize("what,kw,field", BAD_PROBLEMS, ids=[b[0] for b in BAD_PROBLEMS])
def test_bad_problem_exits_1_with_one_line(tmp_path, capsys, what, kw, field):
    np.save(tmp_path / "bad.npy", np.zeros((3, 50, 5)))
    code, out, err = main(capsys, "solve", _fig7_problem(tmp_path, **kw), "--out", tmp_path / "o")
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cdmp: error:") and field in lines[0], err
    assert "Traceback" not in err and out == ""
    assert not (tmp_path / "o" / "report.json").exists()


def test_bad_problem_in_a_real_process_has_no_traceback(tmp_path):
    r = run("solve", _fig7_problem(tmp_path, "dt = -0.001\n"), "--out", tmp_path / "o")
    assert r.returncode == 1
    assert r.stderr.strip().count("\n") == 0 and "task.dt" in r.stderr and "Traceback" not in r.stderr


def test_debug_shows_traceback(tmp_path, capsys):
    code, _, err = main(capsys, "solve", _fig7_problem(tmp_path, "dt = -0.001\n"), "--debug")
    assert code == 1 and "Traceback" in err and "ProblemError" in err


def test_missing_problem_file(tmp_path, capsys):
    code, _, err = main(capsys, "solve", tmp_path / "none.toml")
    assert code == 1 and "no such problem file" in err


# --------------------------------------------------------------------------- usage, version, output
@pytest.mark.parametrize("argv", [["solve", "--bogus"], ["plan"], ["frobnicate"], [],
                                  ["solve", "--builtin", "paper_fig9"]])
def test_usage_errors_exit_2(capsys, argv):
    code, _, err = main(capsys, *argv)
    assert code == 2 and "usage" in err


def test_cli_import_loads_no_heavy_optional_module():
    """The command line imports its stages at the top; none of them loads OSQP, Pinocchio,
    matplotlib or scipy.sparse until it is used."""
    code = ("import sys, cdmp.app.cli; heavy = [m for m in ('osqp', 'pinocchio', 'matplotlib', 'scipy.sparse') "
            "if m in sys.modules]; print(heavy); sys.exit(bool(heavy))")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


def test_version_and_help(capsys):
    code, out, _ = main(capsys, "--version")
    assert code == 0 and out.strip() == f"cdmp {cdmp.__version__}"
    code, out, _ = main(capsys, "--help")
    assert code == 0 and all(c in out for c in ("solve", "fit", "plan", "certify", "plot", "exit status"))
    code, out, _ = main(capsys, "solve", "--help")
    assert code == 0 and "--out" in out and "PROBLEM" in out


def test_quiet_prints_nothing(tmp_path, capsys):
    code, out, err = main(capsys, "solve", "--builtin", "paper_fig4", "--out", tmp_path, "--no-plots",
                          "--quiet")
    assert code == 0 and out == "" and err == ""
    assert (tmp_path / "report.json").exists()


def test_human_output_and_progress(tmp_path, capsys):
    code, out, err = main(capsys, "solve", "--builtin", "paper_fig4", "--out", tmp_path, "--no-plots")
    assert code == 0
    assert "goal reached" in out and "certify  holds: linear_velocity by construction (filter)" in out
    assert "unfiltered DMP over the envelope" in out
    assert "fitting" in err and "planning" in err


# --------------------------------------------------------------------------- subcommands chain
def test_fit_plan_certify_plot_chain(tmp_path, capsys):
    prob = PROBLEMS / "paper_fig7_composite_moving_goal.toml"
    model, traj, cert = tmp_path / "m.json", tmp_path / "t.csv", tmp_path / "c.json"
    code, out, err = main(capsys, "fit", prob, "--out", model, "--json")
    assert code == 0, err
    fit = json.loads(out)["fit"]
    m = cdmp.CompositeDMP.load(model)
    assert m.params.n_basis == 20 and m.has_orientation and fit["method"] == "lstsq"

    code, out, err = main(capsys, "plan", model, prob, "--out", traj, "--json", "--set", "task.dt=0.002")
    assert code == 0, err
    plan = json.loads(out)["plan"]
    tr = Trajectory.from_csv(traj)
    assert tr.t[1] - tr.t[0] == pytest.approx(0.002)
    assert plan["final_position_error"] < 1e-3 and plan["max_linear_speed"] == pytest.approx(tr.speed.max())
    # same model + same task through the library gives the same trajectory
    problem = cdmp.app.problem.load_problem(prob, ["task.dt=0.002"])
    ref = cdmp.app.plan_stage.planner_planner(m, problem, problem.make_limits())
    np.testing.assert_allclose(tr.position, ref.position, atol=1e-9)
    np.testing.assert_allclose(tr.orientation, ref.orientation, atol=1e-9)

    code, out, err = main(capsys, "certify", model, prob, "--out", cert)
    assert code == 0, err
    c = json.loads(cert.read_text())
    # the task's qp filter: the executed velocities are bounded by construction ...
    every = {f"{p}_{q}" for p in ("linear", "angular") for q in ("velocity", "acceleration", "jerk")}
    assert c["holds"] is True and c["method"] == {n: "filter" for n in every}
    assert set(c["margin"]) == every
    # ... and the unfiltered DMP's own certificate over the envelope (all but the jerk bounds,
    # which only the filter enforces) is reported beside it
    assert set(c["dmp"]["method"]) == {n for n in every if not n.endswith("jerk")}
    assert c["dmp"]["method"]["angular_velocity"] in ("search", "sampling")

    code, out, err = main(capsys, "plot", traj, "--problem", prob, "--out", tmp_path / "fig")
    assert code == 0, err
    pngs = sorted((tmp_path / "fig").glob("*.png"))
    assert len(pngs) == 5
    for p in pngs:
        assert_nontrivial_png(p)


def test_plan_with_command_line_task(tmp_path, capsys):
    model = tmp_path / "m.json"
    assert main(capsys, "fit", "--builtin", "paper_fig4", "--out", model)[0] == 0
    code, out, err = main(capsys, "plan", model, "--goal-position", "0.6", "0.1", "0.3", "--time-scale", "2",
                          "--dt", "0.002", "--duration", "15", "--out", tmp_path / "t.csv", "--json")
    assert code == 0, err
    tr = Trajectory.from_csv(tmp_path / "t.csv")
    np.testing.assert_allclose(tr.goal_position[-1], [0.6, 0.1, 0.3])
    # static goal: tau = tau_a = kappa tau_d min(1, |g - p0| / |g_d - p0d|) throughout (the default
    # tau_reference="initial"; this goal is farther than the demonstrated one, so tau = kappa tau_d)
    m = cdmp.CompositeDMP.load(model)
    ratio = np.linalg.norm([0.6, 0.1, 0.3] - m.start_position) / np.linalg.norm(
        m.goal_position - m.start_position)
    assert m.params.tau_reference == "initial" and ratio > 1.05
    np.testing.assert_allclose(tr.tau, 2 * m.tau_d * min(1.0, ratio), rtol=1e-9)
    assert json.loads(out)["plan"]["final_position_error"] < 1e-3


def test_certify_without_limits_is_an_error(tmp_path, capsys):
    model = tmp_path / "m.json"
    assert main(capsys, "fit", "--builtin", "paper_fig4", "--out", model)[0] == 0
    code, _, err = main(capsys, "certify", model)
    assert code == 1 and "limits" in err


@pytest.mark.parametrize("content", ["{not json", '{"format": "cdmp.CompositeDMP", "version": 99}', ""])
def test_bad_model_file_exits_1(tmp_path, capsys, content):
    (tmp_path / "m.json").write_text(content)
    code, out, err = main(capsys, "plan", tmp_path / "m.json")
    assert code == 1 and len(err.strip().splitlines()) == 1 and "m.json" in err


def test_truncated_trajectory_file_exits_1(tmp_path, capsys):
    model, traj = tmp_path / "m.json", tmp_path / "t.csv"
    assert main(capsys, "fit", "--builtin", "paper_fig4", "--out", model)[0] == 0
    assert main(capsys, "plan", model, "--dt", "0.01", "--out", traj)[0] == 0
    text = traj.read_text()
    traj.write_text(text[: len(text) // 2 + 7])        # cut in the middle of a row
    code, _, err = main(capsys, "plot", traj, "--out", tmp_path / "f")
    assert code == 1 and "t.csv" in err and len(err.strip().splitlines()) == 1


def test_unwritable_output_exits_1(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, _, err = main(capsys, "solve", "--builtin", "paper_fig4", "--out", blocker / "sub", "--no-plots")
    assert code == 1 and "cdmp: error:" in err and "Traceback" not in err


def test_check_command(capsys):
    code, out, err = main(capsys, "check", PROBLEMS / "robotasks_pouring_safe.toml")
    assert code == 0 and "ok" in out and "1000 samples" in out
    assert "extents" in out and "peak speed" in out and "quaternions read as w, x, y, z" in out
    assert "warning" not in err


@pytest.mark.parametrize("file", sorted(PROBLEMS.glob("*.toml")), ids=lambda p: p.stem)
def test_check_warns_on_no_shipped_problem(capsys, file):
    code, out, err = main(capsys, "check", file, "--strict")
    assert code == 0 and "warning" not in err, err


def test_check_warns_on_millimetres_and_milli_unit_limits(capsys):
    pouring = PROBLEMS / "robotasks_pouring_safe.toml"
    # the file is in cm; a scale of 10 reads it as if in mm (positions 1000x too large)
    code, out, err = main(capsys, "check", pouring, "--set", "demo.position_scale=10")
    assert code == 0 and "read, with 1 warning(s)" in out
    assert "spans 554.1 m" in err and "position_scale = 0.001" in err
    code, _, err = main(capsys, "check", pouring, "--set", "limits.linear_velocity=250")
    assert code == 0 and "limits.linear_velocity = 250 m/s" in err and "Divide by 1000" in err
    code, _, err = main(capsys, "check", pouring, "--set", "limits.linear_velocity=250", "--strict")
    assert code == 1 and "unit warning" in err
    code, out, _ = main(capsys, "--json", "check", pouring, "--set", "limits.angular_velocity=2500")
    js = json.loads(out)
    assert code == 0 and len(js["warnings"]) == 1 and "angular_velocity" in js["warnings"][0]
    assert js["demo"]["peak_speed"] == pytest.approx(0.1943, abs=1e-4)


def test_solve_warns_on_implausible_units(tmp_path, capsys):
    code, _, err = main(capsys, "solve", "--out", tmp_path, "--no-plots",
                        "--set", "limits.linear_velocity=250")
    assert code == 0 and "cdmp: warning: limits.linear_velocity = 250 m/s" in err


def test_problem_and_builtin_together_is_usage_error(capsys):
    code, _, err = main(capsys, "solve", PROBLEMS / "paper_fig4_moving_goal.toml", "--builtin", "paper_fig7")
    assert code == 2 and "not both" in err




@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.one_of(st.text(max_size=400),
                 st.lists(st.lists(st.sampled_from(["0", "1.5", "nan", "-2", "x", ""]), max_size=25),
                          max_size=5).map(lambda rows: "t,x,y,z,vx,vy,vz,ax,ay,az,tau,phase,gx,gy,gz\n"
                                          + "\n".join(",".join(r) for r in rows))))
def test_fuzz_trajectory_loader_only_cdmp_errors(tmp_path, text):
    p = tmp_path / "t.csv"
    p.write_text(text, encoding="utf-8")
    try:
        Trajectory.from_csv(p)
    except cdmp.CdmpError as e:
        assert "\n" not in str(e)


# =========================================================================== pluggable stages
# The planner and certifier stages are plain functions passed to plan_stage/certify_stage/solve.
# These tests drive the adapters (report.planner_planner, report.library_certifier) with stand-ins
# of the DESIGN §3 API passed explicitly: a planner class built on the model's own compiled step
# function (no filter), and a certify function that records its calls.


class StepPlanner:
    """Stand-in for cdmp.Planner(model, limits, dt, filter, time_scale) with filter "none"."""

    def __init__(self, model, limits=None, dt=0.001, filter="qp", time_scale=1.0):
        self.model, self.dt = model, dt
        self.P = model.param_vector(time_scale=time_scale)
        self.step_fn = model.compiled("step")
        self.s = None

    def reset(self, position, orientation=None):
        st = self.model.structure
        self.pose = st.pose.pack(position=position, **({} if orientation is None else {"orientation": orientation}))
        self.twist = np.zeros(st.twist.size)                       # start at rest
        self.s = None

    def step(self, goal_position, goal_orientation=None, goal_velocity=None, goal_angular_velocity=None):
        st = self.model.structure
        ori = self.model.has_orientation
        u = st.goal.pack(position=goal_position, velocity=goal_velocity,
                         **({"orientation": goal_orientation, "angular_velocity": goal_angular_velocity}
                            if ori else {}))
        if self.s is None:
            (self.s,) = self.model.compiled("init_state")(self.pose, self.twist, u, self.P)
            self.s = self.s.ravel()
        s_next, y = self.step_fn(self.s, u, self.dt, self.P)
        y = st.output.split(y.ravel())
        self.s = s_next.ravel()
        return SimpleNamespace(position=y["position"], velocity=y["velocity"],
                               orientation=y["orientation"] if ori else None,
                               angular_velocity=y["angular_velocity"] if ori else None,
                               tau=float(y["tau"]), phase=float(y["phase"]))


@pytest.mark.parametrize("name", ["paper_fig7", "paper_fig4"])
def test_planner_adapter_reproduces_the_rollout(name):
    problem = builtin_problem(name, ["task.dt=0.002", "task.duration=6.0"])
    demo = problem.load_demonstration()
    model = cdmp.fit(demo, **problem.dmp_params())
    # the velocity limits only: the rollout's open-loop accelerations are not the planner's
    limits = cdmp.Limits(**{k: v for k, v in problem.make_limits().to_dict().items() if k.endswith("velocity")})
    stepped = functools.partial(report.planner_planner, planner_class=StepPlanner)
    a, sec_a = report.plan_stage(model, problem, limits, planner=stepped)
    b, sec_b = report.plan_stage(model, problem, limits, planner=report.rollout_planner)
    assert sec_a["method"] == "planner" and sec_b["method"] == "rollout"
    np.testing.assert_allclose(a.t, b.t)
    np.testing.assert_allclose(a.goal_position, b.goal_position, atol=1e-12)
    np.testing.assert_allclose(a.position, b.position, atol=1e-10)
    np.testing.assert_allclose(a.velocity, b.velocity, atol=1e-10)
    np.testing.assert_allclose(a.tau, b.tau, atol=1e-10)
    if model.has_orientation:
        np.testing.assert_allclose(a.orientation, b.orientation, atol=1e-10)
        np.testing.assert_allclose(a.angular_velocity, b.angular_velocity, atol=1e-10)
    for k in ("final_position_error", "max_linear_speed", "limit_violations"):
        assert sec_a[k] == pytest.approx(sec_b[k], abs=1e-9)


def test_default_planner_is_the_filtered_planner():
    """plan_stage without a planner steps cdmp.Planner with the task's filter (reported as such)."""
    problem = builtin_problem("paper_fig4", ["task.dt=0.005", "task.duration=5.0"])
    model = cdmp.fit(problem.load_demonstration(), **problem.dmp_params())
    _, sec = report.plan_stage(model, problem, problem.make_limits())
    assert sec["method"] == "planner" and sec["filter"] == "qp"


def test_library_certifier_adapter():
    """The adapter certifies the problem's task: nominal start/goal, dt, goal motion, and the
    filter; the goal speed of the envelope covers the task's moving goal."""
    seen = []

    def fake_certify(model, limits, envelope, **kw):
        seen.append(dict(limits=limits, envelope=envelope, **kw))
        return SimpleNamespace(holds=kw.get("filter") is not None, method="vertex-enumeration",
                               peak={"linear_velocity": 0.2}, margin={"linear_velocity": 0.05},
                               worst_case={"goal_position": [0, 0, 0]})

    problem = builtin_problem("paper_fig7", ["task.dt=0.005"])
    model = cdmp.fit(problem.load_demonstration(), **problem.dmp_params())
    limits, env = problem.make_limits(), problem.make_envelope()
    certifier = functools.partial(report.library_certifier, certify_fn=fake_certify)
    sec = report.certify_stage(model, problem, limits, env, None, certifier=certifier)
    assert sec["holds"] is True and sec["method"] == "vertex-enumeration"
    assert sec["margin"] == {"linear_velocity": 0.05} and "seconds" in sec
    assert sec["dmp"]["holds"] is False                 # the unfiltered certificate, beside it
    raw, filt = seen
    assert raw.get("filter") is None and filt["filter"] == problem.task.get("filter", "qp")
    # the filtered certificate gets every limit; the unfiltered one all but the jerk bounds,
    # which only the filter enforces
    assert filt["limits"] is limits
    assert raw["limits"].to_dict() == {k: v for k, v in limits.to_dict().items() if not k.endswith("_jerk")}
    for call in seen:
        assert call["dt"] == 0.005
        assert call["envelope"].goal_box is env.goal_box or np.allclose(call["envelope"].goal_box, env.goal_box)
        assert call["envelope"].goal_speed == pytest.approx(np.linalg.norm(problem.task["goal_velocity"]))
        assert np.allclose(call["nominal"]["goal_position"], problem.task["goal_position"])


def test_solve_takes_its_stages_explicitly(tmp_path):
    """solve(planner=, certifier=) uses the stages it is given, and says so in the report."""
    problem = builtin_problem("paper_fig4", ["task.dt=0.005", "task.duration=5.0"])
    rep = report.solve(problem, tmp_path, plots=False, planner=report.rollout_planner,
                       certifier=report.nominal_rollout_check)
    assert rep["plan"]["method"] == "rollout" and rep["plan"]["filter"].startswith("none")
    assert rep["certificate"]["method"] == "nominal-rollout-check"
    assert json.loads((tmp_path / "report.json").read_text())["plan"]["method"] == "rollout"


def test_nominal_check_needs_problem_or_trajectory():
    problem = builtin_problem("paper_fig4")
    model = cdmp.fit(problem.load_demonstration(), n_basis=6)
    with pytest.raises(cdmp.InvalidParameterError, match="problem or the trajectory"):
        report.nominal_rollout_check(model, problem.make_limits())


def test_nominal_check_margin_is_relative_like_the_certificate():
    problem = builtin_problem("paper_fig7", ["task.dt=0.002"])
    model = cdmp.fit(problem.load_demonstration(), **problem.dmp_params())
    limits = cdmp.Limits(linear_velocity=0.2, angular_velocity=1.0, linear_acceleration=5.0)
    traj = model.rollout(**problem.rollout_kwargs(model))
    c = report.nominal_rollout_check(model, limits, trajectory=traj)
    assert c["method"] == "nominal-rollout-check" and c["envelope_checked"] is False
    assert c["peak"]["linear_velocity"] == pytest.approx(traj.speed.max())
    assert c["margin"]["linear_velocity"] == pytest.approx(1.0 - traj.speed.max() / 0.2)
    assert c["peak"]["linear_acceleration"] == pytest.approx(np.linalg.norm(traj.acceleration, axis=1).max())
    assert c["holds"] is False and traj.speed.max() > 0.2       # this bound is broken
    m = report.trajectory_metrics(traj, limits)
    assert m["violations"]["linear_velocity"] == int(np.sum(traj.speed > 0.2 * (1 + 1e-9)))
    assert m["limit_violations"] >= m["violations"]["linear_velocity"]


def test_reproduction_error_is_small_and_detects_a_wrong_model():
    problem = builtin_problem("paper_fig7")
    demo = problem.load_demonstration()
    model = cdmp.fit(demo, **problem.dmp_params())
    rp, ro = report.reproduction_error(model, demo)
    assert rp < 1e-4 and ro < 1e-3
    model.weights_position = model.weights_position * 0.5     # a deliberately wrong model
    assert report.reproduction_error(model, demo)[0] > 10 * rp


def test_default_output_folder_is_safe(tmp_path, capsys, monkeypatch):
    p = tmp_path / "p.toml"
    p.write_text('name = "../../evil/name"\n[demo]\nbuiltin = "paper_fig4"\n[task]\ndt = 0.01\n')
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("CDMP_OUTPUT", str(tmp_path / "out"))
    code, _, err = main(capsys, "solve", p, "--no-plots", "--quiet")
    assert code == 0, err
    reports = list(tmp_path.rglob("report.json"))
    assert len(reports) == 1 and reports[0].parent.parent == tmp_path / "out"


def test_without_out_nothing_lands_in_the_current_folder(tmp_path, capsys, monkeypatch):
    """fit, plan, certify and plot without --out write under ~/cdmp-output/<name>/, printed with ~."""
    work, home = tmp_path / "work", tmp_path / "home"
    work.mkdir()
    home.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.delenv("CDMP_OUTPUT", raising=False)
    prob = tmp_path / "p.toml"
    prob.write_text('name = "q"\n[demo]\nbuiltin = "paper_fig4"\n[task]\ndt = 0.01\n'
                    '[limits]\nlinear_velocity = 0.5\n')
    code, out, err = main(capsys, "fit", prob)
    assert code == 0, err
    model = home / "cdmp-output" / "q" / "model.json"
    assert model.is_file() and "wrote ~/cdmp-output/q/model.json" in out
    code, out, err = main(capsys, "plan", model, prob)
    assert code == 0 and (home / "cdmp-output" / "q" / "trajectory.csv").is_file(), err
    code, out, err = main(capsys, "certify", model, prob)
    assert code == 0 and (home / "cdmp-output" / "q" / "certificate.json").is_file(), err
    code, out, err = main(capsys, "plot", home / "cdmp-output" / "q" / "trajectory.csv")
    assert code == 0 and (home / "cdmp-output" / "trajectory" / "figures" / "velocity.png").is_file(), err
    assert list(work.iterdir()) == []
