"""Issue #15: the arm inside the planner's loop (``cdmp.Planner(model, ..., robot=robot)``).

Every bound is checked on the emitted samples alone: the finite differences of the joint
positions (velocity, acceleration; at rest before the first step) and of the emitted poses
(:func:`conftest.pose_differences`), with the rounding allowance of a difference of positions.
"""

import json

import numpy as np
import pytest

import cdmp
from cdmp import quaternion as Q
from cdmp.app.plan_stage import planner_planner
from cdmp.app.problem import load_problem
from cdmp.app.robot_stage import load_robot, robot_stage, write_joint_trajectory
from cdmp.online.robot import Robot, place_demonstration
from cdmp.online.robot_planner import RobotPlanner

from conftest import ROOT, pose_differences, robotasks_path

DT = 0.001
EPS = np.finfo(float).eps
REL = 1e-9                   # relative tolerance of every bound (rounding, not slack)
FK_TOL = 1e-9                # m: the reference is FK(q)
GOAL_TOL = 1e-3              # m: goal reached
END_DEVIATION = 1e-6         # m: the executed pose vs the DMP's at the end
CONVEYOR = np.array([0.05, 0.0, 0.0])     # m/s, for 2 s
LIMITS = cdmp.Limits(linear_velocity=0.25, angular_velocity=1.0, linear_acceleration=1.0,
                     angular_acceleration=4.0)
#: never violated: the joint bounds and the Cartesian speed bounds
HARD = ("joint_velocity", "joint_position", "joint_acceleration", "linear_velocity", "angular_velocity")
PLACEMENT = {"panda": ("start", "keep"), "ur5": ("middle", "home")}   # as in tests/test_robot.py


@pytest.fixture(scope="module")
def robots():
    return {n: Robot.load(n) for n in ("panda", "ur5")}


@pytest.fixture(scope="module")
def pouring():
    return cdmp.Demonstration.from_robotasks(robotasks_path("pouring"), index=0)


def placed_model(demo, robot, n_basis=30):
    anchor, ori = PLACEMENT[robot.name]
    return cdmp.fit(place_demonstration(demo, robot, anchor=anchor, orientation=ori), n_basis=n_basis)


# --------------------------------------------------------------------------- running and checking
def run(model, robot, limits, U, dt=DT, q0=None, **kw):
    """Step a robot planner through the goal columns ``U``; the samples as arrays."""
    planner = cdmp.Planner(model, limits=limits, dt=dt, filter="qp", robot=robot, **kw)
    if q0 is None:
        planner.reset(model.start_position, model.start_orientation)
    else:
        planner.reset(joint_position=q0)
    G = model.structure.goal
    refs, dev = [], []
    for k in range(U.shape[1]):
        u = G.split(U[:, k])
        refs.append(planner.step(u["position"], u["orientation"], goal_velocity=u["velocity"],
                                 goal_angular_velocity=u["angular_velocity"]))
        dev.append(planner.deviation)
    out = {k: np.array([getattr(r, k) for r in refs]) for k in (
        "position", "orientation", "velocity", "angular_velocity", "joint_position", "joint_velocity",
        "blocked", "feasible")}
    out["q"] = np.vstack([out["joint_position"], planner.joint_position[None]])   # + the final q
    out["deviation"] = np.array(dev)
    out["planner"] = planner
    out["goal"] = U[G["position"], -1]
    return out


def rounding(X, dt, order):
    """Allowance for an order-``order`` difference of values near ``|X|``."""
    return 4.0 * 2 ** order * EPS * max(1.0, np.abs(X).max()) / dt ** order


def violations(r, robot, limits, dt=DT):
    """Samples beyond each bound, read from the emitted joint positions and poses."""
    q = r["q"]
    qd = np.diff(q, axis=0) / dt
    out = {"joint_velocity": int(np.count_nonzero(np.abs(qd) > robot.velocity_limits * (1 + REL)
                                                  + rounding(q, dt, 1)))}
    span = robot.upper - robot.lower
    out["joint_position"] = int(np.count_nonzero((q < robot.lower - REL * span) | (q > robot.upper + REL * span)))
    a_j = limits.joint_acceleration_array(robot.n)
    out["joint_acceleration"] = 0
    if a_j is not None:
        qdd = np.diff(np.vstack([np.zeros(robot.n), qd]), axis=0) / dt
        out["joint_acceleration"] = int(np.count_nonzero(np.abs(qdd) > a_j * (1 + REL) + rounding(q, dt, 2)))
    P, O = r["position"], r["orientation"]
    diffs = pose_differences(P, O, dt)
    names = {"linear": ("linear_velocity", "linear_acceleration", "linear_jerk"),
             "angular": ("angular_velocity", "angular_acceleration", "angular_jerk")}
    for part, series in diffs.items():
        for order, (name, s) in enumerate(zip(names[part], series), start=1):
            bound = getattr(limits, name)
            if bound is not None:
                slack = rounding(P, dt, order) * (1.0 if part == "linear" else 4.0)
                out[name] = int(np.count_nonzero(np.linalg.norm(s, axis=1) > bound * (1 + REL) + slack))
    return out


def fk_mismatch(r, robot):
    """``(m, rad)``: the emitted poses against FK of the emitted joint positions."""
    P, O = robot.forward_kinematics_path(r["joint_position"])
    return (float(np.linalg.norm(P - r["position"], axis=1).max()),
            float(Q.angle_between(O, r["orientation"]).max()))


def conveyor_goals(model, duration=20.0, dt=DT):
    t = np.arange(int(round(duration / dt))) * dt
    return model.goal_sequence(t, model.goal_position, model.goal_orientation, CONVEYOR, np.zeros(3), 2.0, dt)


def assert_safe(r, robot, limits, allow_reported=False):
    """Nothing violated; with ``allow_reported`` a Cartesian acceleration bound may give way on the
    steps the planner reported infeasible (a conflict with the joint bounds), the rest never."""
    v = violations(r, robot, limits)
    hard = sum(n for k, n in v.items() if k in HARD)
    soft = sum(v.values()) - hard
    assert hard == 0 and soft <= (np.count_nonzero(~r["feasible"]) if allow_reported else 0), v
    assert np.isfinite(r["q"]).all() and np.isfinite(r["position"]).all()
    ep, eo = fk_mismatch(r, robot)
    assert ep <= FK_TOL and eo <= FK_TOL, (ep, eo)


# --------------------------------------------------------------------------- issue item 1
@pytest.fixture(scope="module")
def free_runs(robots, pouring):
    out = {}
    for name, robot in robots.items():
        model = placed_model(pouring, robot)
        U = conveyor_goals(model)
        out[name] = (model, U, run(model, robot, LIMITS, U))
    return out


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_joint_velocity_limit_at_half_binds_nothing_violated_no_jump(name, robots, free_runs):
    """Item 1: the joint that the plan drives fastest, limited to half of that: the limit binds
    for > 100 steps, nothing is violated, the reference is FK(q), the goal is reached with the
    executed pose on the DMP's at the end, and the acceleration bound holds through the release."""
    robot = robots[name]
    model, U, free = free_runs[name]
    assert_safe(free, robot, LIMITS)
    ratio = np.abs(free["joint_velocity"]).max(axis=0) / robot.velocity_limits
    j = int(np.argmax(ratio))
    vl = robot.velocity_limits.copy()
    vl[j] = 0.5 * ratio[j] * robot.velocity_limits[j]
    slow = robot.with_limits(velocity_limits=vl)
    r = run(model, slow, LIMITS, U, q0=free["q"][0])
    assert_safe(r, slow, LIMITS)
    binding = np.abs(r["joint_velocity"][:, j]) >= vl[j] * (1 - 1e-9)
    assert binding.sum() > 100, binding.sum()
    assert r["feasible"].all() and r["planner"].joint_infeasible_steps == 0
    assert np.linalg.norm(r["position"][-1] - r["goal"]) <= GOAL_TOL
    assert r["deviation"][-1][0] <= END_DEVIATION and r["deviation"][-1][1] <= END_DEVIATION
    # no jump and no catching up at the release: after the last binding step the executed pose
    # stays on the DMP's, and the emitted acceleration never exceeds the unconstrained plan's
    # peak by more than the bound allows (the bound itself is checked in assert_safe)
    k_rel = int(np.nonzero(binding)[0][-1])
    assert r["deviation"][k_rel + 2:, 0].max() <= END_DEVIATION
    acc = np.linalg.norm(np.diff(r["position"], 2, axis=0), axis=1) / DT ** 2
    window = acc[max(k_rel - 50, 0):k_rel + 50]
    assert window.max() <= LIMITS.linear_acceleration * (1 + REL) + rounding(r["position"], DT, 2)


# --------------------------------------------------------------------------- issue item 2
def halfway_limit(robot, q, j):
    """``robot`` with joint ``j``'s limit halfway along the plan's larger excursion of it (from
    ``q[0]``): ``(robot, lower, upper)``."""
    exc_up, exc_dn = q[:, j].max() - q[0, j], q[0, j] - q[:, j].min()
    lo, hi = robot.lower.copy(), robot.upper.copy()
    if exc_up >= exc_dn:
        hi[j] = q[0, j] + 0.5 * exc_up
    else:
        lo[j] = q[0, j] - 0.5 * exc_dn
    return robot.with_limits(lower=lo, upper=hi), lo, hi


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_joint_position_limit_is_not_crossed(name, robots, free_runs):
    """Item 2: an upper/lower limit halfway along the largest joint excursion of the plan: never
    crossed (the arm brakes within Limits(joint_acceleration)), and the goal is reached or the
    planner reports the arm as blocked."""
    robot = robots[name]
    model, U, free = free_runs[name]
    q = free["q"]
    exc_up, exc_dn = q.max(0) - q[0], q[0] - q.min(0)
    j = int(np.argmax(np.maximum(exc_up, exc_dn)))
    tight, lo, hi = halfway_limit(robot, q, j)
    limits = cdmp.Limits(linear_velocity=0.25, angular_velocity=1.0, joint_acceleration=10.0)
    r = run(model, tight, limits, U, q0=q[0])
    assert_safe(r, tight, limits)
    crossed_free = (q[:, j] > hi[j]).any() or (q[:, j] < lo[j]).any()
    assert crossed_free                                   # the plan alone would cross it
    assert (r["q"][:, j] <= hi[j]).all() and (r["q"][:, j] >= lo[j]).all()
    at_limit = np.minimum(np.abs(r["q"][:, j] - hi[j]), np.abs(r["q"][:, j] - lo[j])) < 1e-6
    assert at_limit.any()                                 # it did hold the arm back
    reached = np.linalg.norm(r["position"][-1] - r["goal"]) <= GOAL_TOL
    assert reached or r["blocked"][-1]


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_joint_position_limits_keep_the_cartesian_acceleration_bounds(name, robots, free_runs):
    """Item 2 with the Cartesian acceleration bounds (1 m/s², 4 rad/s²) and no joint acceleration
    bound: for every joint that the plan moves by > 0.05 rad, a limit halfway along its excursion.
    The braking bound (a joint decelerates for its limit at a rate whose Cartesian effect is within
    those bounds) keeps every bound on every sample, no step is reported, the limit is not crossed."""
    robot = robots[name]
    model, U, free = free_runs[name]
    q = free["q"]
    exc_up, exc_dn = q.max(0) - q[0], q[0] - q.min(0)
    tested = 0
    for j in np.nonzero(np.maximum(exc_up, exc_dn) > 0.05)[0]:
        tight, lo, hi = halfway_limit(robot, q, j)
        r = run(model, tight, LIMITS, U[:, :8000], q0=q[0])
        assert_safe(r, tight, LIMITS)
        assert r["feasible"].all(), (j, np.count_nonzero(~r["feasible"]))
        assert (r["q"][:, j] <= hi[j]).all() and (r["q"][:, j] >= lo[j]).all()
        tested += 1
    assert tested >= 4, tested


# --------------------------------------------------------------------------- issue item 3
TRIALS = 100
TRIAL_SEED = 2026
TASKS = ("pouring", "openbox", "bottle2shelf")
TRIAL_DT = 0.002
DEMO_SECONDS = 3.0            # the demonstrations laid on a 3 s grid: short trials, limits bind


def trial_models(robots):
    """The fitted models of the seeded trials, keyed ``(task, robot name)``."""
    out = {}
    for task in TASKS:
        d = cdmp.Demonstration.from_robotasks(robotasks_path(task), index=0)
        d = cdmp.Demonstration(d.t * (DEMO_SECONDS / d.duration), d.position, d.orientation)
        for name, robot in robots.items():
            out[task, name] = placed_model(d, robot, n_basis=20)
    return out


def seeded_trials(robots, models, n, seed=TRIAL_SEED):
    """The seeded trials of item 3 (also run by benchmarks/bench_robot_loop.py ``--trials``): yields
    ``(i, model, robot, limits, U, planner keywords)``; trial ``i`` is the same for every ``n > i``."""
    rng = np.random.default_rng(seed)
    for i in range(n):
        name = ("panda", "ur5")[i % 2]
        model = models[TASKS[(i // 2) % 3], name]
        robot = robots[name]
        robot = robot.with_limits(velocity_limits=robot.velocity_limits * rng.uniform(0.2, 1.0, robot.n))
        kw = dict(linear_velocity=rng.uniform(0.1, 0.3), angular_velocity=rng.uniform(0.5, 1.5))
        if rng.random() < 0.5:
            kw.update(linear_acceleration=rng.uniform(0.5, 3.0), angular_acceleration=rng.uniform(2.0, 10.0))
        if rng.random() < 0.5:
            kw["joint_acceleration"] = rng.uniform(2.0, 20.0)
        limits = cdmp.Limits(**kw)
        kappa = rng.uniform(0.7, 1.5)
        gv = rng.normal(size=3)
        gv *= rng.uniform(0.0, 0.1) / np.linalg.norm(gv)
        wg = rng.normal(size=3)
        wg *= rng.uniform(0.0, 0.2) / np.linalg.norm(wg)
        dur = kappa * model.tau_d + 2.0
        t = np.arange(int(round(dur / TRIAL_DT))) * TRIAL_DT
        g0 = model.goal_position + rng.uniform(-0.05, 0.05, 3)
        U = model.goal_sequence(t, g0, model.goal_orientation, gv, wg, rng.uniform(0.2, 1.0), TRIAL_DT)
        yield i, model, robot, limits, U, {"time_scale": kappa}


def check_trial(model, robot, limits, U, **planner_kw):
    """Run one trial: ``(violations per bound, reported steps, finite, FK mismatch (m, rad), the run)``."""
    r = run(model, robot, limits, U, dt=TRIAL_DT, **planner_kw)
    v = violations(r, robot, limits, TRIAL_DT)
    finite = all(np.isfinite(r[k]).all() for k in ("q", "position", "velocity", "angular_velocity"))
    return v, int(np.count_nonzero(~r["feasible"])), finite, fk_mismatch(r, robot), r


@pytest.fixture(scope="module")
def models(robots):
    return trial_models(robots)


def test_seeded_trials_moving_goals_never_violate(robots, models):
    """Item 3: 100 seeded trials on both arms: goal offsets, moving and turning goals, random
    Cartesian, joint velocity and joint acceleration limits: 0 samples over any bound (joint and
    Cartesian, speeds and accelerations), no step reported infeasible, finite outputs, the
    reference FK(q)."""
    active = 0
    for i, model, robot, limits, U, kw in seeded_trials(robots, models, TRIALS):
        v, n_reported, finite, (ep, eo), r = check_trial(model, robot, limits, U, **kw)
        assert sum(v.values()) == 0 and n_reported == 0, (i, robot.name, v, n_reported, limits)
        assert finite, i
        assert ep <= FK_TOL and eo <= FK_TOL, (i, ep, eo)
        active += r["planner"].joint_stage.n_active > 0
    assert active >= TRIALS // 4, active        # the joint stage did bind in many trials


# --------------------------------------------------------------------------- API, singularities, workspace
def test_planner_with_robot_is_a_planner_and_validates(robots, free_runs):
    robot = robots["panda"]
    model, _, free = free_runs["panda"]
    p = cdmp.Planner(model, limits=LIMITS, dt=DT, robot=robot)
    assert isinstance(p, RobotPlanner) and isinstance(p, cdmp.Planner)
    with pytest.raises(cdmp.InvalidInputError, match="away from the given start pose"):
        p.reset(model.start_position + 0.01, model.start_orientation, joint_position=free["q"][0])
    with pytest.raises(cdmp.InvalidInputError, match="outside the joint limits"):
        p.reset(joint_position=robot.upper + 0.1)
    with pytest.raises(cdmp.InvalidInputError, match="starts at rest"):
        p.reset(model.start_position, model.start_orientation, velocity=[0.1, 0, 0])
    with pytest.raises(cdmp.UnreachableError):
        p.reset(model.start_position + np.array([3.0, 0, 0]), model.start_orientation)
    with pytest.raises(cdmp.InvalidInputError, match="before step"):
        cdmp.Planner(model, limits=LIMITS, dt=DT, robot=robot).step(model.goal_position, model.goal_orientation)
    with pytest.raises(cdmp.InvalidParameterError, match="joint_acceleration has 3 entries"):
        cdmp.Planner(model, limits=cdmp.Limits(joint_acceleration=[1, 2, 3]), dt=DT, robot=robot)
    with pytest.raises(cdmp.InvalidParameterError, match="robot must be a cdmp.Robot"):
        RobotPlanner(model, limits=LIMITS, dt=DT, robot="panda")
    with pytest.raises(cdmp.InvalidParameterError, match="obstacles need a safety filter"):
        cdmp.Planner(model, limits=LIMITS, dt=DT, filter="none", robot=robot, obstacles=[cdmp.Sphere([1, 1, 1], 0.1)])
    with pytest.raises(cdmp.InvalidParameterError, match="joint_solver"):
        cdmp.Planner(model, limits=LIMITS, dt=DT, robot=robot, joint_solver="gurobi")
    # the default start is the IK of the pose (seeded at home), and the pose is then FK(q0) exactly
    p.reset(model.start_position, model.start_orientation)
    ref = p.step(model.goal_position, model.goal_orientation)
    pk, qk = robot.forward_kinematics(ref.joint_position)
    np.testing.assert_array_equal(ref.position, pk)
    assert np.linalg.norm(ref.position - model.start_position) <= 1e-6
    assert ref.joint_velocity.shape == (7,) and ref.joint_acceleration.shape == (7,)


def test_singular_start_and_goal_out_of_the_workspace_stay_safe(robots, free_runs):
    """The UR5 stretched out (q2 = 0: at the edge of its workspace) with a goal 1.5 m further out,
    then a goal that leaves the workspace mid-run: damped (no NaN), the joint and speed bounds
    hold (an acceleration bound gives way only on reported steps), and the planner reports the
    arm blocked."""
    ur5 = robots["ur5"]
    model, _, _ = free_runs["ur5"]
    q0 = np.array([0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0, 0.0])      # elbow straight: singular
    p0, o0 = ur5.forward_kinematics(q0)
    n = 3000
    U = model.goal_sequence(np.arange(n) * DT, p0 + np.array([0.0, 0.0, 1.5]), o0, np.zeros(3), np.zeros(3),
                            None, DT)
    r = run(model, ur5, LIMITS, U, q0=q0)
    assert_safe(r, ur5, LIMITS, allow_reported=True)
    assert r["planner"].blocked_steps > 0         # reported (the arm hovers near the singularity)
    # a reachable goal that then runs away at 0.5 m/s (leaves the workspace after ~2 s)
    model_p, Up, free = free_runs["panda"]
    panda = robots["panda"]
    t = np.arange(6000) * DT
    U = model_p.goal_sequence(t, model_p.goal_position, model_p.goal_orientation, np.array([0.5, 0.0, 0.0]),
                              np.zeros(3), 6.0, DT)
    r = run(model_p, panda, LIMITS, U, q0=free["q"][0])
    assert_safe(r, panda, LIMITS, allow_reported=True)
    assert r["planner"].blocked_steps > 0


def test_position_only_model_with_robot(robots, pouring):
    """A position-only model: the tool keeps its start orientation; bounds and FK hold."""
    robot = robots["panda"]
    d = place_demonstration(pouring, robot)
    model = cdmp.fit(cdmp.Demonstration(d.t, d.position), n_basis=20)
    planner = cdmp.Planner(model, limits=LIMITS, dt=DT, robot=robot)
    planner.reset(joint_position=robot.home)
    _, o0 = robot.forward_kinematics(robot.home)
    refs = [planner.step(model.goal_position) for _ in range(2000)]
    q = np.array([r.joint_position for r in refs])
    P, O = robot.forward_kinematics_path(q)
    np.testing.assert_allclose(P, np.array([r.position for r in refs]), atol=FK_TOL)
    assert Q.angle_between(O, o0).max() < 1e-6
    assert refs[0].orientation is None


# --------------------------------------------------------------------------- cdmp solve's robot stage and the export
def test_problem_with_robot_runs_the_loop_reports_and_exports(tmp_path):
    """``[robot]`` plans with the arm in the loop: the report section has its keys (and the new
    ones), and the joint trajectory is written as CSV and as a ROS JointTrajectory whose points are
    the planner's joint reference (their FK is the planned pose)."""
    problem = load_problem(ROOT / "problems" / "panda_conveyor.toml",
                           ["task.duration=4.0", "limits.joint_acceleration=[10, 10, 10, 10, 12, 12, 12]"])
    robot, demo = load_robot(problem, problem.load_demonstration())
    model = cdmp.fit(demo, n_basis=30)
    limits = problem.make_limits()
    traj = planner_planner(model, problem, limits, robot=robot)
    ex, sec = robot_stage(robot, problem, traj, limits)
    for k in ("name", "joint_velocity_violations", "joint_position_violations", "peak_joint_velocity_ratio",
              "max_tracking_error_position", "max_tracking_error_orientation", "cartesian_violations",
              "max_reference_fk_mismatch", "joint_acceleration_violations"):
        assert k in sec, k
    assert sec["in_loop"] and sec["mode"] == "loop"
    assert sec["joint_velocity_violations"] == sec["joint_position_violations"] == 0
    assert sec["joint_acceleration_violations"] == 0 and sec["cartesian_violations"] == 0
    assert sec["max_reference_fk_mismatch"] <= FK_TOL
    qdd = np.diff(np.vstack([np.zeros(robot.n), traj.joint_velocity]), axis=0) / problem.task["dt"]
    assert np.abs(qdd).max() <= 12 * (1 + REL) + rounding(traj.joint_position, problem.task["dt"], 2)
    csv_path, json_path = tmp_path / "j.csv", tmp_path / "j.json"
    write_joint_trajectory(traj, csv_path, json_path)
    rows = np.loadtxt(csv_path, delimiter=",", skiprows=1)
    header = csv_path.read_text().splitlines()[0].split(",")
    assert header == ["t"] + [f"q_{n}" for n in robot.joint_names] + [f"qd_{n}" for n in robot.joint_names]
    assert rows.shape == (traj.t.size + 1, 1 + 2 * robot.n)
    np.testing.assert_array_equal(rows[:-1, 1:1 + robot.n], traj.joint_position)
    np.testing.assert_array_equal(rows[-1, 1:1 + robot.n], traj.joint_position_end)
    msg = json.loads(json_path.read_text())
    assert msg["joint_names"] == robot.joint_names and len(msg["points"]) == rows.shape[0]
    k = 1234
    pt = msg["points"][k]
    assert pt["time_from_start"]["sec"] + 1e-9 * pt["time_from_start"]["nanosec"] == pytest.approx(rows[k, 0], abs=1e-9)
    p, _ = robot.forward_kinematics(pt["positions"])
    assert np.linalg.norm(p - traj.position[k]) <= FK_TOL
    np.testing.assert_array_equal(pt["velocities"], traj.joint_velocity[k])
    with pytest.raises(cdmp.InvalidInputError, match="no joint reference"):
        write_joint_trajectory(model.rollout(duration=1.0), tmp_path / "x.csv")


# --------------------------------------------------------------------------- the joint stage alone
@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_joint_stage_answer_is_inside_every_bound_or_reported(name, robots):
    """Seeded random states (configurations up to the joint limits, previous twists, targets up to
    3x the bounds, random Cartesian and joint acceleration bounds): the answer is finite and inside
    the joint box exactly; when the stage reports it feasible its exact secant (recomputed here from
    forward kinematics) meets every Cartesian ball; the speed balls hold whenever an anchor met them."""
    from cdmp.online.robot_step import JointStage
    robot = robots[name]
    rng = np.random.default_rng(15)
    dt = 0.002
    n_feasible = 0
    for case in range(150):
        lim = cdmp.Limits(linear_velocity=rng.uniform(0.1, 0.5), angular_velocity=rng.uniform(0.3, 2.0),
                          linear_acceleration=rng.uniform(0.5, 5.0), angular_acceleration=rng.uniform(2.0, 20.0),
                          joint_acceleration=rng.uniform(2.0, 30.0) if case % 2 else None)
        js = JointStage(robot, dt, lim, solver=("daqp", "proxqp", "segment")[case % 3])
        lo = np.maximum(robot.lower, -np.pi)
        hi = np.minimum(robot.upper, np.pi)
        q = lo + (hi - lo) * rng.uniform(0.0, 1.0, robot.n)
        at = rng.random(robot.n) < 0.2                  # some joints right at a limit
        q[at] = np.where(rng.random(robot.n) < 0.5, lo, hi)[at]
        # the previous step: joint velocities x_prev that brought the arm here, within every bound
        x_prev = rng.uniform(-0.5, 0.5, robot.n) * robot.velocity_limits
        x_prev[at] = 0.0
        q_prev = np.clip(q - dt * x_prev, robot.lower, robot.upper)
        x_prev = (q - q_prev) / dt
        pp, Rp = robot.placement(q_prev)
        pq, Rq = robot.placement(q)
        prev = np.concatenate([(pq - pp) / dt, Q.to_rotation_vector(
            Q.multiply(Q.from_matrix(Rq), Q.conjugate(Q.from_matrix(Rp)))) / dt])
        k = min(1.0, lim.linear_velocity / np.linalg.norm(prev[:3]), lim.angular_velocity / np.linalg.norm(prev[3:]))
        x_prev *= k                                     # (scaled into the speed bounds: approximately)
        prev *= k
        js.reset(q)
        js.x_prev = x_prev
        js.prev[:] = prev
        js.dprev[:] = 0.0
        t = prev + rng.normal(size=6) * np.repeat([lim.linear_velocity, lim.angular_velocity], 3) * rng.uniform(0, 3)
        x = js.step(t)
        lb, ub = js.bounds()
        assert np.isfinite(x).all()
        assert (x >= lb).all() and (x <= ub).all()
        assert robot.within_limits(js.q_next)
        p0, R0 = robot.placement(js.q)
        p1, R1 = robot.placement(js.q_next)
        v = (p1 - p0) / dt
        w = Q.to_rotation_vector(Q.multiply(Q.from_matrix(R1), Q.conjugate(Q.from_matrix(R0)))) / dt
        slack = 1e-9
        speed_ok = (np.linalg.norm(v) <= lim.linear_velocity * (1 + slack) and
                    np.linalg.norm(w) <= lim.angular_velocity * (1 + slack))
        acc_ok = (np.linalg.norm(v - prev[:3]) <= lim.linear_acceleration * dt * (1 + slack) + 1e-12 and
                  np.linalg.norm(w - prev[3:]) <= lim.angular_acceleration * dt * (1 + slack) + 1e-12)
        if js.info.feasible:
            n_feasible += 1
            assert speed_ok and acc_ok, (case, js.info)
    assert n_feasible >= 100, n_feasible
