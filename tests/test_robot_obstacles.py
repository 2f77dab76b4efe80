"""Obstacles with the arm in the planner's loop (``cdmp.Planner(model, robot=robot, obstacles=...)``).

A real demonstration (RoboTasks9 ``bottle2shelf``, demo 0, laid on a 3 s grid) placed at the
Panda's home pose. Everything is checked on the emitted samples alone, with this file's own
geometry: the clearance of every emitted pose (= FK of the emitted joint positions, checked) to
every shape where the shape is at that step, the joint bounds on the emitted joint positions'
finite differences, and the Cartesian bounds on the emitted poses' differences
(``tests/test_robot_loop.violations``).
"""

import functools
import warnings

import numpy as np
import pytest
from test_robot_loop import FK_TOL, TRIAL_DT, fk_mismatch, run as run_goals, seeded_trials, trial_models, violations

import cdmp
from cdmp.app.certify_obstacles import add_obstacle_verdicts
from cdmp.app.plan_stage import plan_stage, planner_planner
from cdmp.app.problem import load_problem
from cdmp.app.robot_stage import load_robot
from cdmp.online.robot import Robot, place_demonstration
from cdmp.online.robot_obstacles import KEEP_OUT_AIM, ObstacleJointStage

from conftest import robotasks_path

DT = 0.001
#: m: an emitted pose this far inside a shape counts as inside (rounding of FK and of the checks)
CLEAR_TOL = 1e-12
GOAL_TOL = 1e-3
RADIUS = 0.04
SPEED_ONLY = cdmp.Limits(linear_velocity=0.25, angular_velocity=1.0)
ACCEL = cdmp.Limits(linear_velocity=0.25, angular_velocity=1.0, linear_acceleration=1.0, angular_acceleration=4.0)
#: a joint acceleration bound that binds on this task (peak |q''| of the ACCEL run ~3-6 rad/s²)
JOINT_ACCEL = cdmp.Limits(linear_velocity=0.25, angular_velocity=1.0, linear_acceleration=1.0,
                          angular_acceleration=4.0, joint_acceleration=2.0)


@pytest.fixture(scope="module")
def panda():
    return Robot.load("panda")


@pytest.fixture(scope="module")
def task(panda):
    """``(model, path point at the middle of the way, path tangent there, its time)``."""
    d = cdmp.Demonstration.from_robotasks(robotasks_path("bottle2shelf"), 0)
    d = cdmp.Demonstration(d.t * (3.0 / d.duration), d.position, d.orientation)
    model = cdmp.fit(place_demonstration(d, panda, anchor="start", orientation="keep"), n_basis=20)
    ref = model.rollout(dt=DT, duration=model.tau_d)
    mid = 0.5 * (model.start_position + model.goal_position)
    i = int(np.argmin(np.linalg.norm(ref.position - mid, axis=1)))
    return model, ref.position[i], ref.velocity[i] / np.linalg.norm(ref.velocity[i]), i * DT


def clearance(shape, P):
    """Clearance (m) of the poses ``P`` (T, 3), emitted at steps 0..T-1, to ``shape`` moving on."""
    t = np.arange(P.shape[0])[:, None] * DT
    if isinstance(shape, cdmp.Sphere):
        return np.linalg.norm(P - (shape.center + t * shape.velocity), axis=1) - shape.radius - shape.margin
    assert isinstance(shape, cdmp.HalfSpace)
    return shape.offset + (t * shape.velocity) @ shape.normal - P @ shape.normal - shape.margin


def run(model, robot, limits, obstacles, seconds=None, joint_rows=True):
    planner = cdmp.Planner(model, limits=limits, dt=DT, robot=robot, obstacles=obstacles)
    planner.reset(model.start_position, model.start_orientation)
    if not joint_rows:                 # the Cartesian obstacle stage alone (what the rows add)
        planner.joint_stage.keep_out = None
    g, qg = model.goal_position, model.goal_orientation
    refs = [planner.step(g, qg) for _ in range(int(round((seconds or model.tau_d + 2.0) / DT)))]
    out = {k: np.array([getattr(r, k) for r in refs]) for k in (
        "position", "orientation", "joint_position", "joint_velocity", "feasible", "obstacle_clearance")}
    out["q"] = np.vstack([out["joint_position"], planner.joint_position[None]])
    out["planner"], out["goal"] = planner, g
    out["clearance"] = np.min([clearance(s, out["position"]) for s in obstacles], axis=0)
    return out


def assert_kept_out_and_bounded(r, robot, limits, reach=True):
    """Clearance >= 0 at every emitted pose, every joint and Cartesian bound on the emitted samples,
    no step reported, the emitted pose FK of the emitted joints, the goal reached."""
    assert r["clearance"].min() >= -CLEAR_TOL, r["clearance"].min()
    # the planner's own report is the clearance of FK(q) to the shapes as given
    np.testing.assert_allclose(r["obstacle_clearance"], r["clearance"], atol=1e-9)
    v = violations(r, robot, limits)
    assert sum(v.values()) == 0, v
    assert r["feasible"].all(), np.flatnonzero(~r["feasible"])[:10]
    ep, eo = fk_mismatch(r, robot)
    assert ep <= FK_TOL and eo <= FK_TOL
    js = r["planner"].joint_stage
    assert js.n_keep_out == 0 and js.n_unsafe == 0
    if reach:
        assert np.linalg.norm(r["position"][-1] - r["goal"]) <= GOAL_TOL


@pytest.mark.parametrize("limits", [SPEED_ONLY, ACCEL, JOINT_ACCEL], ids=["speed", "accel", "joint_accel"])
def test_static_sphere_on_the_path(panda, task, limits):
    """A sphere centred on the unobstructed path: the arm goes around it, nothing violated, goal reached."""
    model, pm, _, _ = task
    shapes = [cdmp.Sphere(pm, RADIUS)]
    r = run(model, panda, limits, shapes)
    assert_kept_out_and_bounded(r, panda, limits)
    assert r["planner"].obstacle_filter.qp_steps > 0 and r["planner"].joint_stage.n_row_steps > 0
    assert r["clearance"].min() < 0.05              # it passed the sphere close by (0.02 mm, 21 mm, 44 mm)
    if limits.joint_acceleration is not None:       # the joint acceleration bound did bind
        qdd = np.diff(np.vstack([np.zeros(panda.n), r["joint_velocity"]]), axis=0) / DT
        assert (np.abs(qdd) >= 2.0 * (1 - 1e-9)).any(axis=1).sum() > 50


@pytest.mark.parametrize("speed", [0.05, 0.1])
@pytest.mark.parametrize("limits", [ACCEL, JOINT_ACCEL], ids=["accel", "joint_accel"])
def test_sphere_moving_across_the_path(panda, task, speed, limits):
    """A sphere crossing the path sideways, timed to be where the unobstructed arm is at that time."""
    model, pm, _, _ = task
    free = run(model, panda, limits, [cdmp.HalfSpace([0, 0, 1.0], 10.0)])   # (a far plane: no effect)
    k = int(np.argmin(np.linalg.norm(free["position"] - pm, axis=1)))
    tangent = free["position"][k + 1] - free["position"][k]
    side = np.cross(tangent, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    shapes = [cdmp.Sphere(free["position"][k] - side * speed * k * DT, 0.03, velocity=side * speed)]
    assert clearance(shapes[0], free["position"]).min() < -0.02   # unobstructed, the arm would hit it
    r = run(model, panda, limits, shapes)
    assert_kept_out_and_bounded(r, panda, limits)


def test_joint_velocity_limit_binding_while_passing(panda, task):
    """The joint the arm drives fastest past the sphere, limited to half of that: the limit binds
    next to the sphere (the joint QP cannot give the Cartesian stage's twist), nothing violated."""
    model, pm, _, _ = task
    shapes = [cdmp.Sphere(pm, RADIUS)]
    r0 = run(model, panda, ACCEL, shapes)
    near = r0["clearance"] < 0.03
    peak = np.abs(r0["joint_velocity"][near]).max(axis=0)
    j = int(np.argmax(peak / panda.velocity_limits))
    vl = panda.velocity_limits.copy()
    vl[j] = 0.5 * peak[j]
    robot = panda.with_limits(velocity_limits=vl)
    for limits in (SPEED_ONLY, ACCEL):
        r = run(model, robot, limits, shapes)
        binding = np.abs(r["joint_velocity"][:, j]) >= vl[j] * (1 - 1e-9)
        assert (binding & (r["clearance"] < 0.03)).sum() > 100
        assert_kept_out_and_bounded(r, robot, limits)


def test_the_joint_rows_keep_out_where_the_cartesian_stage_alone_does_not(panda, task):
    """A ceiling the unobstructed path rises through; Panda joint 4's velocity limit at half of what
    sliding along it needs. The Cartesian stage alone lets FK(q) through the ceiling (the joint
    QP's least-squares twist leaves it); with the rows on the executed secant it stays below."""
    model, _, _, _ = task
    ref = model.rollout(dt=DT, duration=model.tau_d)
    top, ends = ref.position[:, 2].max(), max(model.start_position[2], model.goal_position[2])
    shapes = [cdmp.HalfSpace([0.0, 0.0, 1.0], 0.5 * (top + ends))]
    r0 = run(model, panda, SPEED_ONLY, shapes)
    peak = np.abs(r0["joint_velocity"][r0["clearance"] < 0.002]).max(axis=0)
    vl = panda.velocity_limits.copy()
    vl[3] = 0.5 * peak[3]
    robot = panda.with_limits(velocity_limits=vl)
    alone = run(model, robot, SPEED_ONLY, shapes, joint_rows=False)
    assert alone["clearance"].min() < -1e-7                       # measured -2.5e-6 m
    r = run(model, robot, SPEED_ONLY, shapes)
    assert_kept_out_and_bounded(r, robot, SPEED_ONLY)
    assert r["planner"].joint_stage.n_segment > 0                  # the rows decided some steps


#: seeded trials here (benchmark-sized runs: 100 trials, ~90 s, docs/robot.md)
TRIALS = 12


def sphere_trials(robots, models, n):
    """The seeded trials of tests/test_robot_loop.py item 3, each with a 2-5 cm sphere on its
    unobstructed path (a third of them moving across it at 2-8 cm/s, timed to meet the arm); also run
    by ``benchmarks/bench_robot_obstacles.py --trials``. Yields ``(i, model, robot, limits, U, kw,
    shape)``; trials whose start is within 5 mm of their sphere are skipped."""
    rng = np.random.default_rng(7)
    for i, model, robot, limits, U, kw in seeded_trials(robots, models, n):
        P = run_goals(model, robot, limits, U, dt=TRIAL_DT, **kw)["position"]
        k = int(rng.integers(len(P) // 4, len(P) // 2))
        r_s = rng.uniform(0.02, 0.05)
        if rng.random() < 0.3:
            side = np.cross(P[k + 1] - P[k], rng.normal(size=3))
            u = side / np.linalg.norm(side) * rng.uniform(0.02, 0.08)
            shape = cdmp.Sphere(P[k] - u * k * TRIAL_DT, r_s, velocity=u)
        else:
            shape = cdmp.Sphere(P[k] + rng.uniform(-0.5, 0.5, 3) * r_s, r_s)
        if clearance(shape, P[:1]).min() > 0.005:
            yield i, model, robot, limits, U, kw, shape


def check_sphere_trial(model, robot, limits, U, kw, shape):
    """One trial with its sphere: ``(smallest clearance (m), violations per bound, reported steps,
    keep-out fallbacks, final distance to the goal (m), the run)``."""
    r = run_goals(model, robot, limits, U, dt=TRIAL_DT, obstacles=[shape], **kw)
    t = np.arange(len(r["position"]))[:, None] * TRIAL_DT
    c = np.linalg.norm(r["position"] - (shape.center + t * shape.velocity), axis=1) - shape.radius
    return (float(c.min()), violations(r, robot, limits, TRIAL_DT), int(np.count_nonzero(~r["feasible"])),
            r["planner"].joint_stage.n_keep_out, float(np.linalg.norm(r["position"][-1] - r["goal"])), r)


def test_seeded_trials_with_a_sphere_on_the_path(panda):
    """:func:`sphere_trials` (both arms, three demos, random Cartesian, joint velocity and joint
    acceleration limits, moving goals): no emitted pose inside, 0 samples over any bound, no step
    reported, no keep-out fallback. (Trials 4 and 11 -- a joint acceleration bound without a
    Cartesian one -- entered the sphere before the barrier horizon followed the joints' braking time.)"""
    robots = {"panda": panda, "ur5": Robot.load("ur5")}
    done = 0
    for i, model, robot, limits, U, kw, shape in sphere_trials(robots, trial_models(robots), TRIALS):
        c, v, reported, fallbacks, _, _ = check_sphere_trial(model, robot, limits, U, kw, shape)
        assert c >= -CLEAR_TOL, (i, c)
        assert sum(v.values()) == 0 and reported == 0 and fallbacks == 0, (i, v, reported, fallbacks)
        done += 1
    assert done >= TRIALS - 3


def test_sequence_with_robot_hands_the_shapes_over(panda, task):
    """There and back (two primitives) past a sphere moving slowly: the second segment takes the
    shapes where they are (``ObstacleSet.follow``) and adopts the arm; kept out on both."""
    model, pm, _, _ = task
    d = cdmp.Demonstration.from_robotasks(robotasks_path("bottle2shelf"), 0)
    d = place_demonstration(cdmp.Demonstration(d.t * (3.0 / d.duration), d.position, d.orientation), panda,
                            anchor="start", orientation="keep")
    back = cdmp.fit(cdmp.Demonstration(d.t, d.position[::-1], d.orientation[::-1]), n_basis=20)
    shapes = [cdmp.Sphere(pm, RADIUS, velocity=[0.0, 0.0, 0.002])]
    seq = cdmp.Sequence([model, back], [(model.goal_position, model.goal_orientation),
                                        (back.goal_position, back.goal_orientation)], stop=[True, True])
    planner = cdmp.Planner(seq, limits=ACCEL, dt=DT, robot=panda, obstacles=shapes)
    planner.reset(model.start_position, model.start_orientation)
    refs = [planner.step() for _ in range(9000)]
    assert len(planner.switches) == 1
    first, second = planner.segments
    assert second.joint_stage is first.joint_stage and isinstance(second.joint_stage, ObstacleJointStage)
    assert second.joint_stage.keep_out is second.obstacle_filter
    assert second.obstacle_filter.set.elapsed == pytest.approx(9000 * DT, abs=1e-9)
    r = {k: np.array([getattr(x, k) for x in refs]) for k in ("position", "orientation", "joint_position",
                                                              "feasible")}
    r["q"] = np.vstack([r["joint_position"], planner.segments[1].joint_position[None]])
    c = clearance(shapes[0], r["position"])
    assert c.min() >= -CLEAR_TOL and c[:3000].min() < 0.03 and c[4000:].min() < 0.03   # passed it twice
    assert sum(violations(r, panda, ACCEL).values()) == 0 and r["feasible"].all()
    assert np.linalg.norm(r["position"][-1] - back.goal_position) <= GOAL_TOL


def test_refusals_and_a_shape_set_onto_the_tool(panda, task):
    model, pm, _, _ = task
    with pytest.raises(cdmp.InvalidParameterError, match="obstacles need a safety filter: use filter='qp'"):
        cdmp.Planner(model, limits=ACCEL, dt=DT, filter="none", robot=panda, obstacles=[cdmp.Sphere(pm, RADIUS)])
    p = cdmp.Planner(model, limits=ACCEL, dt=DT, robot=panda, obstacles=[cdmp.Sphere(model.start_position, 0.01)])
    with pytest.raises(cdmp.InvalidInputError, match="inside obstacles.0. .* move the start or the obstacle"):
        p.reset(model.start_position, model.start_orientation)
    # within the Cartesian stage's aim (1e-6 m) outside a shape: a start, not an error
    p.set_obstacles([cdmp.Sphere(model.start_position + [0, 0, 0.01 + 0.5 * KEEP_OUT_AIM], 0.01)])
    p.reset(model.start_position, model.start_orientation)
    # a shape set onto the moving tool mid-run: no error, never NaN, the joint bounds kept, reported
    p = cdmp.Planner(model, limits=ACCEL, dt=DT, robot=panda, obstacles=[])
    p.reset(model.start_position, model.start_orientation)
    for _ in range(800):
        ref = p.step(model.goal_position, model.goal_orientation)
    p.set_obstacles([cdmp.Sphere(ref.position + 0.001 * ref.velocity / np.linalg.norm(ref.velocity), 0.005)])
    refs = [p.step(model.goal_position, model.goal_orientation) for _ in range(300)]
    assert np.isfinite([x.joint_position for x in refs]).all()
    assert not all(x.feasible for x in refs) and p.joint_stage.n_keep_out > 0


def test_problem_file_with_robot_avoids_the_obstacles(tmp_path, panda, task):
    """``[[obstacles]]`` with ``[robot]``: avoided (not only measured), the report's obstacle keys
    measured on FK of the emitted joints, and the warning says what is not checked (the links)."""
    _, pm, _, _ = task
    text = f"""
[demo]
file = "${{CDMP_DATA}}/robotasks9/bottle2shelf.npy"
index = 0
position_scale = 0.01
duration = 3.0
[dmp]
n_basis = 20
[limits]
linear_velocity = 0.25
angular_velocity = 1.0
linear_acceleration = 1.0
angular_acceleration = 4.0
[task]
duration = 5.0
dt = 0.001
[robot]
name = "panda"
place = "start"
[[obstacles]]
shape = "sphere"
center = {pm.tolist()}
radius = {RADIUS}
"""
    path = tmp_path / "robot_obstacle.toml"
    path.write_text(text)
    problem = load_problem(path)
    robot, demo = load_robot(problem, problem.load_demonstration())
    model = cdmp.fit(demo, n_basis=20)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        traj, sec = plan_stage(model, problem, problem.make_limits(),
                               planner=functools.partial(planner_planner, robot=robot))
    notes = [str(w.message) for w in caught if issubclass(w.category, cdmp.CdmpWarning)]
    assert any("not from the arm's links" in n for n in notes) and not any("measured only" in n for n in notes)
    assert sec["obstacles_enforced"] and sec["obstacle_violations"] == 0 and sec["blocked_steps"] == 0
    c = clearance(cdmp.Sphere(pm, RADIUS), robot.forward_kinematics_path(traj.joint_position)[0])
    assert sec["min_obstacle_distance"] == pytest.approx(c.min(), abs=1e-9) and 0 <= c.min() < 0.03
    assert sec["final_position_error"] <= GOAL_TOL
    # the certificate's obstacle verdict says what the loop guarantees: by construction for static
    # shapes without a joint acceleration bound, checked per step (not certified) with one
    sphere = [cdmp.Sphere(pm, RADIUS)]
    by = add_obstacle_verdicts({"holds": True}, model, ACCEL, sphere, "qp", None, {}, robot=True)
    per = add_obstacle_verdicts({"holds": True}, model, JOINT_ACCEL, sphere, "qp", None, {}, robot=True)
    assert by["verdict"]["obstacles"] == "by construction" and by["holds"] and "FK(q" in by["statements"]["obstacles"]
    assert per["verdict"]["obstacles"] == "checked per step" and not per["holds"]
