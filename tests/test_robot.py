"""cdmp.robot and cdmp.joint_filter: kinematics against independent checks, the joint-space QP
against its optimality conditions and bounds, and real RoboTasks9 executions on a Panda and a UR5.
"""

import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import cdmp
from cdmp import quaternion as Q
from cdmp.online.dense_qp import box_qp, sphere_directions
from cdmp.online.execution import VIOLATION_TOL, execute
from cdmp.online.joint_filter import JointFilter
from cdmp.online.robot import Robot, example_robot_data_dir, place_demonstration

from conftest import robotasks_path

POURING = robotasks_path("pouring")

DT = 0.001
LIMITS = cdmp.Limits(linear_velocity=0.25, angular_velocity=1.0)   # collaborative-operation speed
TRACK_POS = 1e-3      # m, tracking error bound while no limit is active
TRACK_ORI = 1e-2      # rad
GOAL_POS = 1e-3       # m, goal reached after it stops
GOAL_ORI = 1e-2       # rad
FD_STEP = 1e-6
FD_TOL = 1e-7


@pytest.fixture(scope="module")
def panda():
    return Robot.load("panda")


@pytest.fixture(scope="module")
def ur5():
    return Robot.load("ur5")


def random_q(robot, rng, margin=0.1):
    lo = np.maximum(robot.lower, -np.pi) + margin
    hi = np.minimum(robot.upper, np.pi) - margin
    return lo + (hi - lo) * rng.random(robot.n)


# ---------------------------------------------------------------------------- model loading

def _urdf_limits(path, joint_names):
    root = ET.parse(path).getroot()
    lim = {j.get("name"): j.find("limit") for j in root.findall("joint")}
    return (np.array([float(lim[n].get("lower")) for n in joint_names]),
            np.array([float(lim[n].get("upper")) for n in joint_names]),
            np.array([float(lim[n].get("velocity")) for n in joint_names]))


@pytest.mark.parametrize("name, n, frame, urdf", [
    ("panda", 7, "panda_hand_tcp", "panda_description/urdf/panda.urdf"),
    ("ur5", 6, "tool0", "ur_description/urdf/ur5_robot.urdf")])
def test_load_reads_urdf_limits(name, n, frame, urdf):
    r = Robot.load(name)
    assert r.n == n and r.frame == frame and r.name == name
    lo, hi, vel = _urdf_limits(os.path.join(example_robot_data_dir(), urdf), r.joint_names)
    np.testing.assert_array_equal(r.lower, lo)
    np.testing.assert_array_equal(r.upper, hi)
    np.testing.assert_array_equal(r.velocity_limits, vel)
    assert r.within_limits(r.home)


def test_limits_override_and_bad_inputs(panda):
    r = Robot.load("panda", velocity_limits=1.0)
    np.testing.assert_array_equal(r.velocity_limits, np.ones(7))
    r2 = panda.with_limits(velocity_limits=np.arange(1, 8))
    np.testing.assert_array_equal(r2.velocity_limits, np.arange(1, 8))
    np.testing.assert_array_equal(r2.lower, panda.lower)
    with pytest.raises(cdmp.InvalidParameterError, match="unknown robot"):
        Robot.load("nao")
    with pytest.raises(cdmp.InvalidParameterError, match="no frame"):
        Robot.load("panda", frame="gripper_that_is_not_there")
    with pytest.raises(cdmp.InvalidParameterError, match="velocity_limits"):
        Robot.load("panda", velocity_limits=[1.0, 2.0])
    with pytest.raises(cdmp.InvalidParameterError, match="> 0"):
        Robot.load("panda", velocity_limits=0.0)
    with pytest.raises(cdmp.ModelFileError, match="no such URDF"):
        Robot.from_urdf("/nonexistent/arm.urdf")
    with pytest.raises(cdmp.InvalidInputError):
        panda.forward_kinematics(np.zeros(3))


def test_from_urdf_other_frame_matches_placement(panda):
    path = os.path.join(example_robot_data_dir(), "panda_description/urdf/panda.urdf")
    r = Robot.from_urdf(path, "panda_link8",
                        locked_joints={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0})
    assert r.n == 7 and r.name == "panda"
    # the TCP sits 0.1034 m along the hand's z axis, which is link8 rotated about z (URDF)
    q = panda.home + 0.2
    p8, R8 = r.placement(q)
    pt, Rt = panda.placement(q)
    np.testing.assert_allclose(pt, p8 + R8 @ np.array([0, 0, 0.1034]), atol=1e-12)
    np.testing.assert_allclose(R8[:, 2], Rt[:, 2], atol=1e-12)


# ---------------------------------------------------------------------------- kinematics

@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_fk_quaternion_is_wxyz_of_the_rotation(name):
    r = Robot.load(name)
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = random_q(r, rng)
        p, o = r.forward_kinematics(q)
        p2, R = r.placement(q)
        np.testing.assert_allclose(p, p2)
        np.testing.assert_allclose(Q.to_matrix(o), R, atol=1e-12)   # wxyz, not xyzw
        np.testing.assert_allclose(np.linalg.norm(o), 1.0, atol=1e-12)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_jacobian_is_world_twist_at_frame_origin(name):
    """Central differences of FK: dp/dq_i = J[:3, i], log(q(+)q(-)^-1)/(2h) = J[3:, i]."""
    r = Robot.load(name)
    rng = np.random.default_rng(2)
    for _ in range(3):
        q = random_q(r, rng)
        J = r.jacobian(q)
        assert J.shape == (6, r.n)
        for i in range(r.n):
            e = np.zeros(r.n)
            e[i] = FD_STEP
            pp, op = r.forward_kinematics(q + e)
            pm, om = r.forward_kinematics(q - e)
            np.testing.assert_allclose((pp - pm) / (2 * FD_STEP), J[:3, i], atol=FD_TOL)
            np.testing.assert_allclose(Q.log_error(op, om) / (2 * FD_STEP), J[3:, i], atol=FD_TOL)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_column_bounds_hold_at_every_configuration_and_set_the_braking_rates(name):
    """``column_bounds`` bounds every Jacobian column's linear and angular norm (1000 seeded
    configurations), and the braking rates keep each joint's own Cartesian effect within the
    Cartesian acceleration bounds."""
    from cdmp.online.robot_functions import braking_rates
    r = Robot.load(name)
    lin, ang = r.column_bounds()
    rng = np.random.default_rng(7)
    peak = np.zeros((2, r.n))
    for _ in range(1000):
        J = r.jacobian(random_q(r, rng))
        peak = np.maximum(peak, [np.linalg.norm(J[:3], axis=0), np.linalg.norm(J[3:], axis=0)])
    assert (peak[0] <= lin * (1 + 1e-12)).all() and (peak[1] <= ang * (1 + 1e-12)).all(), (peak, lin, ang)
    lim = cdmp.Limits(linear_velocity=0.25, linear_acceleration=1.5, angular_acceleration=4.0, joint_acceleration=20.0)
    b = braking_rates(r, lim)
    assert (b > 0).all() and (b <= 20.0).all()
    assert (b * lin <= 1.5 * (1 + 1e-12)).all() and (b * ang <= 4.0 * (1 + 1e-12)).all()
    assert np.isclose(b, np.minimum.reduce([np.full(r.n, 20.0), 1.5 / lin, 4.0 / ang])).all()
    assert braking_rates(r, cdmp.Limits(linear_velocity=0.25)) is None


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_ik_round_trip(name):
    r = Robot.load(name)
    rng = np.random.default_rng(3)
    for _ in range(3):
        q_true = random_q(r, rng, margin=0.3)
        p, o = r.forward_kinematics(q_true)
        q = r.inverse_kinematics(p, o)
        assert r.within_limits(q)
        p2, o2 = r.forward_kinematics(q)
        assert np.linalg.norm(p2 - p) < 1e-6 and Q.angle_between(o2, o) < 1e-6
    qp = r.inverse_kinematics(p + 0.01)            # position only
    assert np.linalg.norm(r.forward_kinematics(qp)[0] - p - 0.01) < 1e-6


def test_unreachable_says_by_how_far(panda):
    target = np.array([2.0, 0.0, 0.3])             # the Panda reaches ~0.86 m from its shoulder
    with pytest.raises(cdmp.UnreachableError, match="mm") as ei:
        panda.inverse_kinematics(target, restarts=3)
    shoulder = np.array([0.0, 0.0, 0.333])
    # the miss is at least the distance beyond a 1 m sphere around the shoulder
    assert ei.value.distance > np.linalg.norm(target - shoulder) - 1.0
    assert ei.value.distance < np.linalg.norm(target - shoulder)


def test_execute_rejects_unreachable_goal_and_bad_inputs(panda, tmp_path):
    p0, o0 = panda.forward_kinematics(panda.home)
    t = np.arange(0, 0.01 + DT / 2, DT)
    T = t.size
    ref = cdmp.Trajectory(t=t, position=np.tile(p0, (T, 1)), velocity=np.zeros((T, 3)),
                          acceleration=np.zeros((T, 3)), orientation=np.tile(o0, (T, 1)),
                          angular_velocity=np.zeros((T, 3)), angular_acceleration=np.zeros((T, 3)),
                          tau=np.ones(T), phase=np.ones(T), goal_position=np.tile([3.0, 0, 0], (T, 1)),
                          goal_orientation=np.tile(o0, (T, 1)))
    with pytest.raises(cdmp.UnreachableError, match="goal pose"):
        execute(panda, ref, limits=LIMITS)
    far = cdmp.Trajectory(**{**ref.__dict__, "position": ref.position + [2.0, 0.0, 0.0]})
    with pytest.raises(cdmp.UnreachableError, match="start pose") as ei:
        execute(panda, far, check_goal=False)
    assert ei.value.distance > 0.5
    with pytest.raises(cdmp.InvalidParameterError, match="spacing"):
        execute(panda, ref, dt=0.002, check_goal=False)
    with pytest.raises(cdmp.InvalidInputError, match="outside the joint limits"):
        execute(panda, ref, q0=panda.upper + 0.1, check_goal=False)
    rep = execute(panda, ref, q0=panda.home, check_goal=False)        # standing still is fine
    assert rep.tracking_error_position.max() < 1e-9 and np.abs(rep.qdot).max() < 1e-9
    from cdmp.app.plot import plot_execution
    png = tmp_path / "run.png"
    plot_execution(rep, ref.goal_position, png)
    assert png.stat().st_size > 10_000


# ---------------------------------------------------------------------------- the QP

def _objective(f, J, t, q, x):
    r = J @ x - t
    return float(r @ (f.w * r) + f.damping * np.sum((x - f.k_post * (f.home - q)) ** 2))


def test_sphere_directions_outer_polytope():
    """13 unit directions, none repeated up to sign, covering the sphere: every unit vector is
    within the covering angle (about 28°) of one of them, max_k |d_k . u| >= 0.88, so the slab
    polytope {|d_k . v| <= r} contains the ball of radius r and lies inside the ball of radius
    r / 0.88 = 1.14 r."""
    D = sphere_directions()
    assert D.shape == (13, 3)
    np.testing.assert_allclose(np.linalg.norm(D, axis=1), 1.0)
    G = np.abs(D @ D.T) - np.eye(13)
    assert G.max() < 1 - 1e-6                          # no direction repeated (up to sign)
    u = np.random.default_rng(0).standard_normal((20000, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    cover = np.abs(u @ D.T).max(axis=1)
    assert 0.88 <= cover.min() < 0.9                   # the covering angle is real (not 0)


def test_unconstrained_step_tracks_twist_exactly(panda):
    """Inactive bounds: the step is the unconstrained optimum (zero gradient), J q' = twist up to
    O(damping), and OSQP (every step through the QP) returns the same point."""
    rng = np.random.default_rng(4)
    q = panda.home + 0.1 * rng.standard_normal(7)
    tw = np.array([0.05, -0.02, 0.03, 0.1, -0.2, 0.05])
    tiny = JointFilter(panda, DT, LIMITS, posture_gain=0.0, damping=1e-10)
    np.testing.assert_allclose(panda.jacobian(q) @ tiny.step(q, tw), tw, atol=1e-7)
    f = JointFilter(panda, DT, LIMITS)
    x = f.step(q, tw)
    assert not f.info.active
    J = panda.jacobian(q)
    grad = J.T @ (f.w * (J @ x - tw)) + f.damping * (x - f.k_post * (f.home - q))
    assert np.abs(grad).max() < 1e-12
    g = JointFilter(panda, DT, LIMITS, fast_path=False)
    np.testing.assert_allclose(g.step(q, tw), x, atol=1e-5)


def test_box_constrained_step_is_bounded_least_squares_optimum(panda):
    """Only joint bounds active: both solution paths (active-set box QP, OSQP) agree with
    SciPy's bounded least squares (BVLS) of the same problem."""
    from scipy.optimize import lsq_linear
    slow = panda.with_limits(velocity_limits=0.2)
    f = JointFilter(slow, DT, None)
    g = JointFilter(slow, DT, None, fast_path=False)
    rng = np.random.default_rng(5)
    for _ in range(5):
        q = slow.home + 0.2 * rng.standard_normal(7)
        tw = rng.standard_normal(6) * 0.5
        x = f.step(q, tw)
        assert f.info.active and f.info.status == "box"
        J = slow.jacobian(q)
        lb, ub = f.bounds(q)
        sw, sl = np.sqrt(f.w), np.sqrt(f.damping)
        A = np.vstack([sw[:, None] * J, sl * np.eye(7)])
        b = np.concatenate([sw * tw, sl * f.k_post * (f.home - q)])
        ref = lsq_linear(A, b, bounds=(lb, ub), tol=1e-12, method="bvls").x
        np.testing.assert_allclose(x, ref, atol=1e-9)
        np.testing.assert_allclose(g.step(q, tw), ref, atol=1e-4)
        assert g.info.status == "solved"


@settings(max_examples=100, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 9))
def test_box_qp_meets_kkt(seed, n):
    """Random positive definite QPs with random boxes (containing 0): box_qp returns the point
    that satisfies the KKT conditions, the same as BVLS."""
    from scipy.optimize import lsq_linear
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n + 3, n))
    H = M.T @ M + 1e-3 * np.eye(n)
    g = rng.standard_normal(n) * 3
    lb, ub = -rng.random(n), rng.random(n)
    x = box_qp(H, g, lb, ub)
    assert x is not None
    assert (x >= lb).all() and (x <= ub).all()
    grad = H @ x - g
    free = (x > lb + 1e-9) & (x < ub - 1e-9)
    assert np.abs(grad[free]).max(initial=0) < 1e-8
    assert (grad[x <= lb + 1e-9] >= -1e-8).all() and (grad[x >= ub - 1e-9] <= 1e-8).all()
    L = np.linalg.cholesky(H)                      # 1/2 x'Hx - g'x = 1/2 |L'x - L^-1 g|^2 + c
    ref = lsq_linear(L.T, np.linalg.solve(L, g), bounds=(lb, ub), method="bvls", tol=1e-12).x
    np.testing.assert_allclose(x, ref, atol=1e-7)


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**31 - 1), scale=st.floats(1e-3, 20.0),
       v_max=st.floats(0.01, 1.0), w_max=st.floats(0.05, 3.0), robot=st.sampled_from(["panda", "ur5"]))
def test_step_always_within_every_bound(seed, scale, v_max, w_max, robot):
    """Any twist, any configuration (also near a joint limit): q' is finite, inside the
    velocity box, keeps q inside the position limits after the step, meets both Cartesian
    bounds exactly, and is never worse than standing still."""
    r = Robot.load(robot) if robot == "ur5" else _PANDA
    rng = np.random.default_rng(seed)
    q = random_q(r, rng, margin=0.0)
    j = rng.integers(r.n)
    q[j] = r.upper[j] - 1e-4 * rng.random() if rng.random() < 0.5 else q[j]   # right at a limit
    f = JointFilter(r, DT, cdmp.Limits(v_max, w_max))
    tw = rng.standard_normal(6) * scale
    pose = (r.forward_kinematics(q)[0] + rng.standard_normal(3) * 0.01, Q.normalize(rng.standard_normal(4)))
    x = f.step(q, tw, pose)
    assert np.isfinite(x).all()
    assert (np.abs(x) <= r.velocity_limits * (1 + 1e-12)).all()
    qn = q + x * DT
    assert (qn <= r.upper + 1e-12).all() and (qn >= r.lower - 1e-12).all()
    J = r.jacobian(q)
    assert np.linalg.norm(J[:3] @ x) <= v_max * (1 + 1e-12)
    assert np.linalg.norm(J[3:] @ x) <= w_max * (1 + 1e-12)
    p, R, _ = r.kinematics(q)
    t = f.command(p, R, tw, pose)
    assert _objective(f, J, t, q, x) <= _objective(f, J, t, q, np.zeros(r.n)) * (1 + 1e-6) + 1e-12


_PANDA = Robot.load("panda")


def test_singular_configuration_degrades_gracefully(ur5):
    """UR5 at q = 0 is stretched out (shoulder, elbow and wrist singular): pushing outward along
    the singular direction gives finite, bounded joint velocities, no NaN, for many steps."""
    q = np.zeros(6)
    s = np.linalg.svd(ur5.jacobian(q), compute_uv=False)
    assert s[-1] < 1e-8                                  # truly singular
    f = JointFilter(ur5, DT, LIMITS)
    p0, o0 = ur5.forward_kinematics(q)
    out = p0 / np.linalg.norm(p0)
    for k in range(300):
        x = f.step(q, np.concatenate([out * 0.2, np.zeros(3)]), (p0 + out * 0.2 * k * DT, o0))
        assert np.isfinite(x).all() and (np.abs(x) <= ur5.velocity_limits * (1 + 1e-12)).all()
        q = q + x * DT
    assert np.isfinite(q).all() and ur5.within_limits(q)


def test_position_limit_holds_when_driven_into_it(panda):
    """Drive joint 4 (upper limit -0.0698 rad) into its limit: it stops there, never beyond."""
    q = panda.home.copy()
    q[3] = panda.upper[3] - 0.05
    f = JointFilter(panda, DT, None, gain_position=0.0, gain_orientation=0.0, posture_gain=0.0)
    qs = []
    for _ in range(200):
        push = panda.jacobian(q) @ np.eye(7)[3] * 2.0    # the twist of joint 4 at 2 rad/s
        x = f.step(q, push)
        q = q + x * DT
        qs.append(q[3])
    qs = np.array(qs)
    assert qs.max() <= panda.upper[3] + 1e-12
    assert qs[-1] > panda.upper[3] - 1e-6                # it got there (and stopped)


# ---------------------------------------------------------------------------- RoboTasks9 on arms

@pytest.fixture(scope="module")
def demo():
    return cdmp.Demonstration.from_robotasks(POURING, index=0)


CONVEYOR_SPEED = np.array([0.05, 0.0, 0.0])           # m/s along x
CONVEYOR_TIME = 2.0                                    # s, then the goal stops
DURATION = 20.0                                        # s: demo 10 s, goal moves 2 s, settling


def conveyor_run(robot, demo, anchor, orientation, limits=LIMITS, **kw):
    placed = place_demonstration(demo, robot, anchor=anchor, orientation=orientation)
    model = cdmp.fit(placed, n_basis=30)
    ref = model.rollout(goal_velocity=CONVEYOR_SPEED, goal_motion_duration=CONVEYOR_TIME,
                        duration=DURATION, dt=DT)
    # the goal moved along a line and then stopped, with the demonstrated final orientation
    np.testing.assert_allclose(ref.goal_position[-1] - placed.position[-1], CONVEYOR_SPEED * CONVEYOR_TIME)
    np.testing.assert_allclose(ref.goal_orientation[-1], placed.orientation[-1])
    rep = execute(robot, ref, limits=limits, **kw)
    return placed, ref, rep


def check_safe_and_tracked(rep, limits):
    assert rep.joint_velocity_violations == 0
    assert rep.joint_position_violations == 0
    assert rep.cartesian_violations == 0
    assert (np.abs(rep.qdot) <= rep.velocity_limits * (1 + VIOLATION_TOL)).all()
    assert rep.linear_speed.max() <= limits.linear_velocity * (1 + VIOLATION_TOL)
    assert rep.angular_speed.max() <= limits.angular_velocity * (1 + VIOLATION_TOL)
    assert rep.fallbacks == 0
    assert rep.final_position_error <= GOAL_POS
    assert rep.final_orientation_error <= GOAL_ORI


@pytest.fixture(scope="module")
def panda_run(demo, panda):
    return conveyor_run(panda, demo, "start", "keep")


def test_panda_pouring_toward_conveyor_goal(panda_run, panda, demo):
    """Issue item 1: pouring (placed at the Panda's home pose, orientations as recorded on a
    Panda) toward a goal on a conveyor: safe, tracked within 1 mm / 0.01 rad, goal reached."""
    placed, ref, rep = panda_run
    np.testing.assert_allclose(placed.position[0], panda.forward_kinematics(panda.home)[0], atol=1e-12)
    np.testing.assert_allclose(placed.orientation, demo.orientation)
    check_safe_and_tracked(rep, LIMITS)
    assert not rep.limit_active.any()                 # no bound active: the tracking bound applies
    ep, eo = rep.max_tracking_error()
    assert ep <= TRACK_POS and eo <= TRACK_ORI
    s = rep.summary()
    for k in ("robot.name", "robot.joint_velocity_violations", "robot.joint_position_violations",
              "robot.peak_joint_velocity_ratio", "robot.max_tracking_error_position",
              "robot.max_tracking_error_orientation"):
        assert k in s
    assert s["robot.name"] == "panda" and len(s["robot.peak_joint_velocity_ratio"]) == 7
    assert rep.to_dict()["robot"]["max_tracking_error_position"] == ep
    # the FK path really is the executed motion: the commanded twist integrates to it
    dp = np.diff(rep.position, axis=0) / DT
    assert np.max(np.linalg.norm(dp - rep.twist[:-1, :3], axis=1)) < 1e-3


def test_ur5_pouring_toward_conveyor_goal(demo, ur5):
    """Issue item 2: the same on a UR5 (path midpoint at the UR5's home position; the tool frame
    rotated once so the motion starts at the home orientation, away from the wrist singularity)."""
    placed, ref, rep = conveyor_run(ur5, demo, "middle", "home")
    w_demo = demo.angular_velocity
    np.testing.assert_allclose(placed.angular_velocity, w_demo, atol=1e-9)   # same skill
    check_safe_and_tracked(rep, LIMITS)
    assert not rep.limit_active.any()
    ep, eo = rep.max_tracking_error()
    assert ep <= TRACK_POS and eo <= TRACK_ORI


def test_joint_velocity_limit_holds_and_arm_converges(panda_run, panda, demo):
    """Issue item 3: lower joint 5's velocity limit to half of what the plan needs: the limit
    holds at every step, the filter is active, and the arm still reaches the goal."""
    _, ref, free = panda_run
    j = int(np.argmax(free.peak_joint_velocity_ratio))
    need = free.peak_joint_velocity_ratio[j] * panda.velocity_limits[j]
    vl = panda.velocity_limits.copy()
    vl[j] = 0.5 * need
    slow = panda.with_limits(velocity_limits=vl)
    rep = execute(slow, ref, limits=LIMITS, q0=free.q[0])
    check_safe_and_tracked(rep, LIMITS)
    assert np.abs(rep.qdot[:, j]).max() <= vl[j] * (1 + VIOLATION_TOL)
    assert rep.peak_joint_velocity_ratio[j] > 1 - 1e-6    # the limit was reached ...
    assert rep.limit_active.sum() > 100                  # ... and binding for a while
    ep, eo = rep.max_tracking_error(when_free=True)
    assert ep <= TRACK_POS and eo <= TRACK_ORI


def test_cartesian_limit_below_plan_is_met_exactly_and_the_lag_decays_at_the_feedback_rate(panda_run, panda):
    """A Cartesian bound below the plan's peak speed, on a reference computed beforehand (the
    joint filter does not re-plan). What the filter does: while a bound is active the commanded
    twist sits exactly on it (the arm goes as fast as allowed, never faster); the commanded
    twist changes at each release no more than the reference's acceleration plus the feedback
    K (|v_ref| + v_max) allows (no jump); after each release the lag decays at least at the
    feedback rate K, so nothing winds up (the feedback is proportional, with no state)."""
    _, ref, free = panda_run
    lim = cdmp.Limits(linear_velocity=0.7 * ref.speed.max(), angular_velocity=0.7 * ref.angular_speed.max())
    f = JointFilter(panda, DT, lim)
    rep = execute(panda, ref, q0=free.q[0], joint_filter=f)
    check_safe_and_tracked(rep, lim)
    act = rep.limit_active
    assert act.sum() > 100
    at_v = np.abs(rep.linear_speed[act] - lim.linear_velocity) <= 1e-9 * lim.linear_velocity
    at_w = np.abs(rep.angular_speed[act] - lim.angular_velocity) <= 1e-9 * lim.angular_velocity
    assert (at_v | at_w).all()
    e = rep.tracking_error_position
    assert e.max() > 10 * TRACK_POS                                   # it did lag
    releases = np.nonzero(act[:-1] & ~act[1:])[0]
    starts = np.nonzero(~act[:-1] & act[1:])[0] + 1
    assert releases.size >= 1
    dtw = np.linalg.norm(np.diff(rep.twist[:, :3], axis=0), axis=1) / DT
    a_ref = np.linalg.norm(ref.acceleration, axis=1).max()
    assert dtw[releases].max() <= a_ref + f.k_p * (ref.speed.max() + lim.linear_velocity)
    for r in releases:
        later = starts[starts > r]
        seg = e[r:later[0] if later.size else e.size]
        decay = seg[0] * np.exp(-0.9 * f.k_p * DT * np.arange(seg.size)) + 0.2 * TRACK_POS
        assert (seg <= decay).all(), r
    assert e[-1] < TRACK_POS
