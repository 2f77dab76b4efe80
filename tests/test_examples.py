"""The paper's Figs. 4, 6 and 7: the example scripts run and draw, and their numbers hold.

The numbers (issue item 3) are recomputed here through the library, from the same problem files:
tau rises while the goal moves away from the start and settles once it stops (Fig. 4); with twice
the execution time the angular-velocity peak halves within 2 % (Fig. 6); the orientation error to
the moving goal ends below 1e-3 rad (Fig. 7).
"""

import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

import cdmp
from cdmp.app.problem import load_problem

ROOT = pathlib.Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"
EXPECTED = {
    "paper_fig4.py": ["paper_fig4_path.png", "paper_fig4_axes.png", "paper_fig4_tau.png"],
    "paper_fig6.py": ["paper_fig6_orientation.png", "paper_fig6_angular_velocity.png"],
    "paper_fig7.py": ["paper_fig7_path.png", "paper_fig7_position.png",
                      "paper_fig7_orientation_error.png", "paper_fig7_tau.png"],
    "paper_fig7_obstacle.py": ["paper_fig7_obstacle_path.png", "paper_fig7_obstacle_clearance.png"],
    "panda_conveyor.py": ["panda_conveyor.png", "panda_conveyor_joint_limit.png"],        # (shared data)
}


@pytest.mark.parametrize("script", sorted(EXPECTED))
def test_example_runs_and_draws(tmp_path, script):
    if script == "panda_conveyor.py" and cdmp.io.data_dir(required=False) is None:
        pytest.skip("the RoboTasks9 data is not found (set CDMP_DATA)")
    env = dict(os.environ, CDMP_EXAMPLES_OUT=str(tmp_path),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, str(ROOT / "examples" / script)], capture_output=True,
                       text=True, env=env, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1].startswith("ok")
    for name in EXPECTED[script]:
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, name


def test_example_scripts_follow_the_conventions():
    for script in EXPECTED:
        text = (ROOT / "examples" / script).read_text()
        assert text.startswith('"""') and "argparse" not in text
        assert "assert " in text.split("# --- self-check")[-1]


def _solve(file, preset="cdmp"):
    problem = load_problem(PROBLEMS / file)
    demo = problem.load_demonstration()
    model = cdmp.fit(demo, preset=preset, **problem.dmp_params())
    return problem, demo, model


@pytest.mark.parametrize("preset", ["paper", "cdmp"])
def test_fig4_tau_rises_while_goal_moves_away_then_settles(preset):
    """With the paper's preset tau settles 0.5 s after the goal stops; with the goal filter
    (cdmp's preset) once the filtered goal has settled too (poles at -a_g/(kappa tau_d))."""
    problem, demo, model = _solve("paper_fig4_moving_goal.toml", preset)
    traj = model.rollout(**problem.rollout_kwargs(model))
    t_stop = problem.task["goal_motion_duration"]
    p0 = demo.position[0]
    dist = np.linalg.norm(traj.goal_position - p0, axis=1)
    moving = traj.t < t_stop
    assert np.all(np.diff(dist[moving]) > 0)                   # B -> C is away from the start A
    tau_dot = np.gradient(traj.tau, traj.t)
    assert tau_dot[(traj.t > 0.01) & (traj.t < t_stop - 0.01)].min() > 0
    settle = 0.5 + (0.0 if preset == "paper" else 25.0 * model.tau_d / model.params.goal_filter)
    after = traj.t > t_stop + settle
    assert after.sum() > 100 and np.abs(tau_dot[after]).max() < 1e-6
    # settles at tau_a of eq. 21 for the final goal C (kappa = 1)
    C = traj.goal_position[-1]
    tau_a = model.tau_d * np.linalg.norm(C - p0) / np.linalg.norm(model.goal_position - p0)
    assert traj.tau[-1] == pytest.approx(tau_a, rel=1e-6)
    assert traj.final_position_error() < 1e-3
    # and the goal really ended at C = B + v T
    np.testing.assert_allclose(C, np.asarray(problem.task["goal_position"])
                               + np.asarray(problem.task["goal_velocity"]) * t_stop, atol=1e-12)


def test_fig4_goal_moving_towards_start_lowers_tau():
    """The converse: a goal moving back towards the start makes tau fall (not a constant bias)."""
    problem, demo, model = _solve("paper_fig4_moving_goal.toml")
    kw = problem.rollout_kwargs(model)
    d = model.goal_position - demo.position[0]
    kw["goal_velocity"] = -0.05 * d / np.linalg.norm(d)      # 0.05 m/s straight back
    traj = model.rollout(**kw)
    tau_dot = np.gradient(traj.tau, traj.t)
    assert tau_dot[(traj.t > 0.01) & (traj.t < problem.task["goal_motion_duration"] - 0.01)].max() < 0
    assert traj.tau[-1] < traj.tau[0]


def test_fig6_double_execution_time_halves_angular_velocity_peak():
    problem, demo, model = _solve("paper_fig6_orientation_time_scaling.toml")
    kw = problem.rollout_kwargs(model)
    kappa = kw["time_scale"]
    assert kappa == 2.0
    slow = model.rollout(**kw)
    normal = model.rollout(**{**kw, "time_scale": 1.0, "duration": kw["duration"] / kappa})
    ratio = slow.angular_speed.max() / normal.angular_speed.max()
    assert ratio == pytest.approx(0.5, rel=0.02)
    # same orientation path: q_2(2t) = q_1(t)
    n = min(len(normal.t), len(slow.t[::2]))
    assert cdmp.quaternion.angle_between(slow.orientation[::2][:n], normal.orientation[:n]).max() < 1e-3
    # the x1 replay reproduces the demonstration's angular-velocity peak
    assert normal.angular_speed.max() == pytest.approx(
        np.linalg.norm(demo.angular_velocity, axis=1).max(), rel=0.02)


def test_fig7_reaches_moving_goal_in_position_and_orientation():
    problem, demo, model = _solve("paper_fig7_composite_moving_goal.toml")
    traj = model.rollout(**problem.rollout_kwargs(model))
    limits = problem.make_limits()
    eo = cdmp.quaternion.angle_between(traj.orientation, traj.goal_orientation)
    assert eo[0] > 0.5                                       # starts far from the goal
    assert eo[-1] <= 1e-3 and traj.final_position_error() <= 1e-3
    # the goal orientation rotated by |omega_g| T about z while it moved
    wg = np.asarray(problem.task["goal_angular_velocity"])
    turned = cdmp.quaternion.angle_between(traj.goal_orientation[-1], traj.goal_orientation[0])
    assert turned == pytest.approx(np.linalg.norm(wg) * problem.task["goal_motion_duration"], rel=1e-6)
    assert traj.speed.max() <= limits.linear_velocity
    assert traj.angular_speed.max() <= limits.angular_velocity
