"""A cdmp.Sequence executed with the arm in the planner's loop (issue #22 remainder).

The reach of "pan2stove" to where the pour starts, then "pouring" (RoboTasks9 demo 0 each, in
the Panda's base frame as recorded), on the Panda of example-robot-data. Every bound is checked
on the emitted samples alone, across the switch: the joint positions' finite differences (joint
velocity, acceleration; at rest before the first step), the joint limits, and the emitted poses'
differences (:func:`conftest.pose_differences`); the emitted pose is FK of the emitted joints.
"""

import dataclasses
import json

import numpy as np
import pytest

import cdmp
from cdmp import quaternion as Q
from cdmp.app import cli
from cdmp.online.robot import Robot
from cdmp.online.robot_planner import RobotPlanner
from cdmp.online.sequence import REST_SPEED

from conftest import ROOT, assert_solve_refuses, pose_differences, position_only_pair, robotasks_path

DT = 0.001
EPS = np.finfo(float).eps
REL = 1e-9                       # relative tolerance of every bound (rounding, not slack)
FK_TOL = 1e-9                    # m, rad: the reference is FK(q)
GOAL_TOL, GOAL_ANGLE_TOL = 1e-3, 1e-3
#: the Cartesian bounds of tests/test_sequence.py and a joint acceleration bound that binds at the switch
LIMITS = cdmp.Limits(linear_velocity=0.25, angular_velocity=1.0, linear_acceleration=1.0,
                     angular_acceleration=5.0, linear_jerk=20.0, angular_jerk=100.0, joint_acceleration=0.5)
GOAL_VELOCITY, GOAL_MOTION = np.array([0.0, 0.015, 0.0]), 6.0
PROBLEM = ROOT / "problems" / "panda_reach_pour_sequence.toml"


@pytest.fixture(scope="module")
def models():
    return [cdmp.fit(cdmp.Demonstration.from_robotasks(robotasks_path(t), index=0), n_basis=20)
            for t in ("pan2stove", "pouring")]


@pytest.fixture(scope="module")
def panda():
    return Robot.load("panda")


def goals_of(models):
    reach, pour = models
    return [(pour.start_position, pour.start_orientation), (pour.goal_position, pour.goal_orientation)]


def run(models, robot, limits=LIMITS, seconds=22.0, goal_velocity=GOAL_VELOCITY, dt=DT, goal_motion=GOAL_MOTION,
        **kw):
    """The sequence with the arm in the loop; the intermediate goal moves (given to step with its
    velocity) while segment 0 runs. Arrays of the emitted samples, the goals given, the planner."""
    goals = goals_of(models)
    planner = cdmp.Planner(cdmp.Sequence(models, goals, **kw), limits=limits, dt=dt, robot=robot)
    planner.reset(models[0].start_position, models[0].start_orientation)
    refs, G = [], []
    for k in range(int(round(seconds / dt))):
        if planner.segment == 0:
            t = k * dt
            g = goals[0][0] + goal_velocity * min(t, goal_motion)
            refs.append(planner.step(g, goals[0][1], goal_velocity=goal_velocity if t < goal_motion else np.zeros(3)))
        else:
            g = goals[1][0]
            refs.append(planner.step())
        G.append(g)
    out = {k: np.array([getattr(r, k) for r in refs]) for k in (
        "position", "orientation", "velocity", "angular_velocity", "joint_position", "joint_velocity", "segment",
        "feasible")}
    out["q"] = np.vstack([out["joint_position"], planner.joint_position[None]])
    return out, np.array(G), planner


def rounding(X, order, dt=DT):
    return 4.0 * 2 ** order * EPS * max(1.0, np.abs(X).max()) / dt ** order


def check_bounds(r, robot, limits, dt=DT):
    """Every joint and Cartesian bound on the emitted samples; the per-step norms."""
    rounding_ = lambda X, order: rounding(X, order, dt)  # noqa: E731
    q = r["q"]
    qd = np.diff(q, axis=0) / dt
    qdd = np.diff(np.vstack([np.zeros(robot.n), qd]), axis=0) / dt
    assert (np.abs(qd) <= robot.velocity_limits * (1 + REL) + rounding_(q, 1)).all()
    assert all(robot.within_limits(x) for x in q)
    a_j = limits.joint_acceleration_array(robot.n)
    if a_j is not None:
        assert (np.abs(qdd) <= a_j * (1 + REL) + rounding_(q, 2)).all(), np.abs(qdd).max()
    P, O = r["position"], r["orientation"]
    Pf, Of = robot.forward_kinematics_path(r["joint_position"])
    assert np.abs(Pf - P).max() <= FK_TOL and Q.angle_between(Of, O).max() <= FK_TOL
    gap = np.linalg.norm(P[1:] - (P[:-1] + dt * r["velocity"][:-1]), axis=1)
    assert gap.max() <= 1e-12 * limits.linear_velocity * dt + 2 * EPS * np.abs(P).max(), gap.max()
    names = {"linear": ("linear_velocity", "linear_acceleration", "linear_jerk"),
             "angular": ("angular_velocity", "angular_acceleration", "angular_jerk")}
    norms = {"joint_acceleration": np.abs(qdd).max(axis=1)}
    for part, series in pose_differences(P, O, dt).items():
        for order, (name, s) in enumerate(zip(names[part], series), start=1):
            n = np.linalg.norm(s, axis=1)
            norms[name] = n
            bound = getattr(limits, name)
            if bound is not None:
                slack = rounding_(P, order) * (1.0 if part == "linear" else 4.0)
                assert n.max() <= bound * (1 + REL) + slack, (name, n.max())
    return norms


def test_sequence_with_the_arm_in_the_loop_keeps_every_bound_across_the_switch(models, panda):
    """Static intermediate goal, the Cartesian velocity, acceleration and jerk bounds and a joint
    acceleration bound that binds at the switch."""
    r, G, planner = run(models, panda, goal_velocity=np.zeros(3))
    seg = r["segment"]
    assert len(planner.switches) == 1 and isinstance(planner.segments[1], RobotPlanner)
    ks = int(np.flatnonzero(seg == 1)[0])
    assert np.all(seg[:ks] == 0) and planner.switches[0]["t"] == pytest.approx(ks * DT)
    # one arm: the segment that took over drives the joint stage the first one drove, from its state
    assert planner.segments[1].joint_stage is planner.segments[0].joint_stage
    sw = planner.switches[0]
    np.testing.assert_array_equal(sw["joint_position"], r["joint_position"][ks])
    np.testing.assert_array_equal(sw["joint_velocity"], r["joint_velocity"][ks - 1])
    norms = check_bounds(r, panda, LIMITS)
    # the joint acceleration bound binds at the switch: the first steps of the new segment are
    # limited against the joint velocity the previous one left (starting the joints from rest
    # would break it, as would starting the Cartesian filter from rest the acceleration bound)
    a_sw = norms["joint_acceleration"][ks - 2:ks + 3]
    assert a_sw.max() >= 0.5 * (1 - 1e-6), a_sw
    assert norms["linear_acceleration"][ks - 2:ks + 2].max() <= LIMITS.linear_acceleration * (1 + REL) + 1e-6
    # no stop at the intermediate goal: the arm passes it moving
    speed = np.linalg.norm(np.diff(r["position"], axis=0), axis=1) / DT
    assert sw["speed"] > 10 * REST_SPEED and speed[ks - 50:ks + 50].min() > 10 * REST_SPEED
    assert speed[ks - 1000:ks + 1000].min() > REST_SPEED
    # ... within the switch radius of its goal
    assert np.linalg.norm(r["position"][ks] - G[ks - 1]) <= planner.sequence.switch_radius[0]
    # the final goal reached within 1 mm (and 1e-3 rad)
    final = goals_of(models)[1]
    assert np.linalg.norm(r["position"][-1] - final[0]) <= GOAL_TOL
    assert Q.angle_between(r["orientation"][-1], final[1]) <= GOAL_ANGLE_TOL
    assert planner.joint_infeasible_steps == 0 and planner.joint_position.shape == (7,)
    assert planner.joint_stage.n_steps == len(seg)          # one stage stepped through both segments


def test_moving_goal_and_a_joint_velocity_limit_binding_in_both_segments(models, panda):
    """The intermediate goal moving (1.5 cm/s for 6 s) and the last joint held at its velocity
    limit (0.06 rad/s) in both segments, no jerk bound: no joint or Cartesian bound is exceeded,
    the intermediate goal (where it was at the switch) is passed within the radius, the final goal
    is reached."""
    limits = cdmp.Limits(linear_velocity=0.25, angular_velocity=1.0, linear_acceleration=1.0,
                         angular_acceleration=5.0, joint_acceleration=0.5)
    vl = panda.velocity_limits.copy()
    vl[6] = 0.06
    slow = panda.with_limits(velocity_limits=vl)
    r, G, planner = run(models, slow, limits, seconds=26.0)
    ks = int(np.flatnonzero(r["segment"] == 1)[0])
    check_bounds(r, slow, limits)
    r0 = planner.sequence.switch_radius[0]
    assert np.linalg.norm(r["position"][ks] - G[ks - 1]) <= r0 < np.linalg.norm(G[ks - 1] - G[0])
    assert planner.switches[0]["speed"] > 10 * REST_SPEED
    binding = np.abs(np.diff(r["q"][:, 6])) / DT >= vl[6] * (1 - 1e-9)
    assert binding[:ks].sum() > 100 and binding[ks:].sum() > 100, (binding[:ks].sum(), binding[ks:].sum())
    assert np.linalg.norm(r["position"][-1] - goals_of(models)[1][0]) <= GOAL_TOL


def test_position_only_sequence_with_the_arm_holds_the_tool_orientation(panda):
    """Position-only models with the arm: the tool keeps the start orientation through the switch
    (the held rotation is carried over), the linear bounds hold on the emitted positions."""
    lin = cdmp.Limits(linear_velocity=0.25, linear_acceleration=1.0, linear_jerk=20.0)
    ms, seq = position_only_pair()
    p = cdmp.Planner(seq, limits=lin, dt=DT, robot=panda)
    q0 = panda.inverse_kinematics(ms[0].start_position, None, q0=panda.home)
    p.reset(joint_position=q0)
    refs = [p.step() for _ in range(int(6.0 / DT))]
    assert len(p.switches) == 1 and refs[-1].segment == 1 and refs[0].orientation is None
    q = np.array([x.joint_position for x in refs])
    P, O = panda.forward_kinematics_path(q)
    np.testing.assert_allclose(P, np.array([x.position for x in refs]), atol=FK_TOL)
    assert Q.angle_between(O, O[0]).max() < 1e-6
    for order, (s, name) in enumerate(zip(pose_differences(P, None, DT)["linear"],
                                          ("linear_velocity", "linear_acceleration", "linear_jerk")), start=1):
        assert np.linalg.norm(s, axis=1).max() <= getattr(lin, name) * (1 + REL) + rounding(P, order), name


def test_bad_robot_sequences_are_refused(models, panda):
    seq = cdmp.Sequence(models, goals_of(models))
    with pytest.raises(cdmp.InvalidParameterError, match="only with robot="):
        cdmp.Planner(seq, limits=LIMITS, damping=1e-4)
    with pytest.raises(cdmp.InvalidParameterError, match="unknown argument"):
        cdmp.Planner(seq, limits=LIMITS, robot=panda, dampin=1e-4)
    with pytest.raises(cdmp.InvalidParameterError, match="obstacles need a safety filter"):
        cdmp.Planner(seq, limits=LIMITS, filter="none", robot=panda, obstacles=[cdmp.Sphere([1, 1, 1], 0.1)])
    p = cdmp.Planner(seq, limits=LIMITS, dt=DT, robot=panda)
    with pytest.raises(cdmp.InvalidInputError, match="starts at rest"):
        p.reset(models[0].start_position, models[0].start_orientation, velocity=[0.1, 0.0, 0.0])
    with pytest.raises(cdmp.InvalidInputError, match="only with robot"):
        cdmp.Planner(seq, limits=LIMITS, dt=DT).reset(models[0].start_position, joint_position=panda.home)
    # take_over refuses an arm constrained otherwise
    a = cdmp.Planner(models[0], limits=LIMITS, dt=DT, robot=panda)
    b = cdmp.Planner(models[1], limits=cdmp.Limits(0.1, 1.0), dt=DT, robot=panda)
    a.reset(models[0].start_position, models[0].start_orientation)
    a.step(models[0].goal_position, models[0].goal_orientation)
    with pytest.raises(cdmp.InvalidParameterError, match="constrained differently"):
        b.take_over(a)
    # what take_over carries: the arm (the joint stage itself), the executed pose, twist and twist
    # difference (the jerk filter's state: with a jerk bound that binds at a switch its loss breaks
    # the bound, docs/sequence.md)
    for _ in range(300):
        a.step(models[0].goal_position, models[0].goal_orientation)
    c = cdmp.Planner(models[1], limits=LIMITS, dt=DT, robot=panda)
    c.take_over(a)
    assert c.joint_stage is a.joint_stage and np.any(a._dprev != 0.0) and np.any(a._prev != 0.0)
    for name in ("_pose", "_prev", "_dprev"):
        np.testing.assert_array_equal(getattr(c, name), getattr(a, name))
    q0, xp = a.joint_stage.q.copy(), a.joint_stage.x_prev.copy()
    ref = c.step(models[1].goal_position, models[1].goal_orientation)
    np.testing.assert_array_equal(ref.joint_position, q0)       # the first step starts where a left the arm
    assert np.abs(ref.joint_velocity - xp).max() <= 0.5 * DT * (1 + REL)      # joint_acceleration = 0.5


def test_problem_file_runs_the_sequence_with_the_arm(tmp_path, capsys):
    """``[robot]`` beside ``[[sequence]]``: the report's robot section (joint violations read from
    the joint reference: 0), each switch's joint state, the joint trajectory files and robot.png;
    the written joint reference is the report's (FK = the written poses, the bounds on it hold)."""
    code = cli.main(["solve", str(PROBLEM), "--out", str(tmp_path), "--save-trajectory", "--quiet",
                     "--set", "certify.effort=0.1"])          # (the certificate is test_sequence.py's)
    assert code == 0, capsys.readouterr().err
    report = json.loads((tmp_path / "report.json").read_text())
    rob, plan, seq = report["robot"], report["plan"], report["sequence"]
    assert rob["in_loop"] and rob["name"] == "panda"
    for k in ("joint_velocity_violations", "joint_position_violations", "joint_acceleration_violations",
              "cartesian_violations"):
        assert rob[k] == 0, k
    assert rob["max_reference_fk_mismatch"] <= FK_TOL and plan["limit_violations"] == 0 and plan["goal_reached"]
    assert len(plan["switch_times"]) == 1 and seq[0]["switch_speed"] > 10 * REST_SPEED
    lim = report["problem"]["limits"]
    assert seq[0]["peak_joint_acceleration_at_switch"] <= lim["joint_acceleration"] * (1 + REL) + 1e-6
    assert "robot.png" in report["figures"]
    assert {"joint_trajectory.csv", "joint_trajectory.json"} <= set(report["files"])
    rows = np.loadtxt(tmp_path / "joint_trajectory.csv", delimiter=",", skiprows=1)
    dt = plan["dt"]
    ks = int(round(seq[0]["switch_time"] / dt))
    np.testing.assert_allclose(rows[ks, 1:8], seq[0]["switch_joint_position"], atol=0)
    qd = np.diff(rows[:, 1:8], axis=0) / dt
    qdd = np.diff(np.vstack([np.zeros(7), qd]), axis=0) / dt
    assert np.abs(qdd).max() <= lim["joint_acceleration"] * (1 + REL) + 4 * 4 * EPS / dt ** 2
    robot = Robot.load("panda")
    tr = cdmp.Trajectory.from_csv(tmp_path / "trajectory.csv")
    P, _ = robot.forward_kinematics_path(rows[:-1, 1:8])
    assert np.abs(P - tr.position).max() <= 1e-9


def test_bad_robot_sequence_problems_exit_1_with_one_line(tmp_path, capsys):
    text = PROBLEM.read_text()
    cases = {"place": (text.replace('name = "panda"', 'name = "panda"\nplace = "start"'), "robot.place"),
             "tool": (text.replace('name = "panda"', 'name = "panda"\ntool_orientation = "home"'),
                      "robot.tool_orientation"),
             "moving_start": (text.replace("dt = 0.002", "dt = 0.002\nstart_velocity = [0.1, 0, 0]"),
                              "task.start_velocity"),
             "far_goal": (text.replace("[0.360, -0.415, 0.254]", "[2.5, -0.415, 0.254]"), "sequence[1] goal pose")}
    assert_solve_refuses(cases, tmp_path, capsys, "--quiet")


def test_feasible_is_the_joint_stages_verdict_on_the_emitted_step(models, panda):
    """``ref.feasible`` with the arm in the loop says whether the emitted step met every bound (the
    joint stage's exact check). The settings of problems/panda_reach_pour_sequence.toml (dt = 2 ms,
    the intermediate goal moving 2 cm/s for 2 s, joint acceleration 2 rad/s², jerk bounds): the
    Cartesian filter's own flag (on its margin-shrunk radii, from the executed twist) fired on 190
    steps near the speed bound that met every bound; none is reported now, and every bound holds."""
    lim = dataclasses.replace(LIMITS, joint_acceleration=2.0)
    r, _, planner = run(models, panda, limits=lim, seconds=24.0, goal_velocity=np.array([0.0, 0.02, 0.0]),
                        dt=0.002, goal_motion=2.0)
    norms = check_bounds(r, panda, lim, dt=0.002)
    assert norms["linear_velocity"].max() >= 0.25 * (1 - 1e-4)         # the speed bound binds (to the margin)
    assert planner.joint_infeasible_steps == 0
    assert r["feasible"].all(), np.flatnonzero(~r["feasible"])[:5]
