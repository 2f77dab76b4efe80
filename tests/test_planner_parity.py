"""The planner against the model and the rollout: the exact two-ball projection, the closed
forms the planner keeps (the twist at a new time scaling, the RK4 decay of τ) against the
model's own functions, and the planner equal to ``CompositeDMP.rollout`` when no limit acts.

Real demonstrations from $CDMP_DATA/robotasks9 on a 5 s grid, N = 20 (as tests/test_planner.py).
"""

from __future__ import annotations

import numpy as np
import pytest

import cdmp
from cdmp import quaternion as Q
from cdmp.online.filter import SafetyFilter, project_two_balls
from cdmp.online.planner import Planner
from cdmp.online.step_functions import rescaled_twist_function, rk4_decay

from conftest import goal_args, random_direction, robotasks_path

TASKS = ("openbox", "pouring", "bottle2shelf")
V_MAX, W_MAX = 0.25, 1.0
N_BASIS = 20
DEMO_DURATION = 5.0


@pytest.fixture(scope="module")
def models():
    demo = lambda name: cdmp.Demonstration.from_robotasks(robotasks_path(name), index=0,  # noqa: E731
                                                          duration=DEMO_DURATION)
    out = {name: cdmp.fit(demo(name), n_basis=N_BASIS) for name in TASKS}
    out["pouring_paper"] = cdmp.fit(demo("pouring"), n_basis=N_BASIS, preset="paper")
    return out




def arrays(refs, name):
    return np.array([getattr(r, name) for r in refs])


# --------------------------------------------------------------------------- the filter
def test_two_ball_projection_is_the_exact_projection():
    """Feasible to rounding and optimal: (v - p).(z - p) <= 0 for every z of the set."""
    rng = np.random.default_rng(1)
    cases = 0
    for _ in range(400):
        r1 = rng.uniform(0.05, 1.0)
        c = random_direction(rng) * rng.uniform(0, 1.0) * r1
        r2 = rng.uniform(0.01, 1.0)
        v = rng.normal(size=3) * rng.uniform(0.01, 3.0)
        p = project_two_balls(v, r1, c, r2)
        assert np.linalg.norm(p) <= r1 * (1 + 1e-12)
        assert np.linalg.norm(p - c) <= r2 * (1 + 1e-9)
        # sample the intersection (points of ball 2 that are in ball 1)
        z = c + rng.normal(size=(4000, 3))
        z = c + (z - c) / np.linalg.norm(z - c, axis=1)[:, None] * r2 * rng.random((4000, 1)) ** (1 / 3)
        z = z[np.linalg.norm(z, axis=1) <= r1]
        if len(z) == 0:
            continue
        cases += 1
        worst = np.max((z - p) @ (v - p))
        assert worst <= 1e-9 * (1 + np.linalg.norm(v - p)), worst
        # and no sampled point is closer than p
        assert np.min(np.linalg.norm(z - v, axis=1)) >= np.linalg.norm(p - v) - 1e-9
    assert cases > 300
    # a point inside both balls is returned unchanged, bit for bit
    v = np.array([0.01, -0.02, 0.03])
    assert np.array_equal(project_two_balls(v, 1.0, np.zeros(3), 1.0), v)


def test_velocity_only_projection_is_the_closed_form_scaling():
    rng = np.random.default_rng(2)
    f = SafetyFilter(cdmp.Limits(linear_velocity=V_MAX, angular_velocity=W_MAX), dt=0.001)
    for _ in range(200):
        v, w = rng.normal(size=3), rng.normal(size=3)
        ve, we, active, feasible = f.project(v, w)
        for a, b, m in ((v, ve, V_MAX), (w, we, W_MAX)):
            n = np.linalg.norm(a)
            expect = a if n <= m else a * (m / n)
            np.testing.assert_allclose(b, expect, rtol=1e-14, atol=1e-16)
            assert np.linalg.norm(b) <= m * (1 + 1e-15)
        assert active == (np.linalg.norm(v) > V_MAX or np.linalg.norm(w) > W_MAX)
        assert feasible


# --------------------------------------------------------------------------- parity with the model
def _states_along_a_motion(m, dt=0.002, n=600, every=100):
    """DMP states (and the goal, the parameters) along a planner run toward a moving, turning
    goal: the planner's copies of what the model's functions are evaluated at."""
    pl = Planner(m, None, dt=dt, filter="none", time_scale=0.8)
    pl.reset(m.start_position, m.start_orientation)
    g = m.goal_position + np.array([0.03, -0.02, 0.01])
    qg = Q.multiply(Q.from_rotation_vector(np.array([0.2, -0.1, 0.3])), m.goal_orientation)
    gd, wg = np.array([0.04, 0.01, -0.02]), np.array([0.1, -0.2, 0.15])
    U = m.goal_sequence(np.arange(n + 1) * dt, g, qg, gd, wg, n * dt, dt)
    P = m.param_vector(m.start_position, m.start_orientation, 0.8)
    out = []
    for k in range(n):
        pl.step(*goal_args(m, U, k))
        if k % every == every - 1:
            out.append((pl.state, U[:, k + 1].copy()))
    return out, P


def test_rescaled_twist_is_the_models_output_at_a_scaled_tau(models):
    """The planner's closed form of the twist at a new time scaling (affine in 1/τ) equals the
    model's own ``output`` evaluated with τ multiplied by sigma, for several sigma (without a goal
    filter: with one, the filter's catching-up is scaled too, see ``_twist_parts``)."""
    m = models["pouring_paper"]
    st = m.structure
    S, O = st.state, st.output
    out = m.compiled("output")
    twist = rescaled_twist_function(st)
    states, P = _states_along_a_motion(m)
    checked = 0
    for s, u in states:
        y = out(s, u, P)[0].ravel()
        for sigma in (0.5, 1.0, 1.3, 2.0, 7.5):
            s2 = s.copy()
            s2[S.index("tau")] *= sigma
            y2 = out(s2, u, P)[0].ravel()
            v, w = (np.asarray(a).ravel() for a in twist(y, u, 1.0 / sigma))
            np.testing.assert_allclose(v, y2[O["velocity"]], rtol=0, atol=1e-12)
            np.testing.assert_allclose(w, y2[O["angular_velocity"]], rtol=0, atol=1e-12)
            # and the part of the twist that τ does not scale is not zero here (a real check)
            assert sigma == 1.0 or np.linalg.norm(y2[O["angular_velocity"]] - y[O["angular_velocity"]]) > 1e-6
            checked += 1
    assert checked >= 25


@pytest.mark.parametrize("adapt", [True, False])
def test_tau_decay_is_the_models_rk4_step(models, adapt):
    """τ after one step of the model's ``step`` is affine in the τ it starts from, with slope
    ``rk4_decay(gamma dt)`` (the planner's nominal-τ update under a time scaling sigma). Without a
    goal filter: its rate follows τ, which bends this by ~1e-9 relative for a moving goal."""
    m = models["pouring_paper"] if adapt else cdmp.fit(
        cdmp.Demonstration.from_robotasks(robotasks_path("openbox"), index=0, duration=DEMO_DURATION),
        n_basis=N_BASIS, tau_adaptation=False, preset="paper")
    dt = 0.002
    i_tau = m.structure.state.index("tau")
    step = m.compiled("step")
    states, P = _states_along_a_motion(m, dt=dt)
    slope = rk4_decay(m.params.gamma * dt) if m.params.tau_adaptation else 1.0
    assert (slope < 1.0) == adapt
    for s, u in states:
        tau = s[i_tau]
        nxt = []
        for sigma in (1.0, 1.5, 3.0):
            s2 = s.copy()
            s2[i_tau] = tau * sigma
            nxt.append(step(s2, u, np.array([dt]), P)[0].ravel()[i_tau])
        for sigma, tn in zip((1.5, 3.0), nxt[1:]):
            # what Planner.step takes as the nominal τ after a step run at τ sigma
            np.testing.assert_allclose(tn - tau * (sigma - 1.0) * slope, nxt[0], rtol=1e-13, atol=0)


# --------------------------------------------------------------------------- item 5
@pytest.mark.parametrize("filter", ["none", "qp", "temporal"])
def test_matches_rollout_when_no_limit_is_active(models, filter):
    """The paper's Fig. 7 setting: composite DMP, the goal moves and rotates (an orientation
    requirement on a moving target), then stops. With no active limit the planner's poses are
    the rollout's, sample for sample, and its twist is the secant between them (the
    executed-reference contract), within O(dt) of the DMP's own velocity."""
    m = models["bottle2shelf"]
    dt = 0.001
    g = m.goal_position + np.array([0.04, -0.03, 0.02])
    qg = Q.multiply(Q.from_rotation_vector(np.array([0.2, -0.1, 0.3])), m.goal_orientation)
    gd, wg, t_move = np.array([0.03, 0.02, -0.01]), np.array([0.1, 0.0, -0.15]), 1.5
    traj = m.rollout(goal_position=g, goal_orientation=qg, goal_velocity=gd, goal_angular_velocity=wg,
                     goal_motion_duration=t_move, duration=7.0, dt=dt, time_scale=1.2)
    limits = None if filter == "none" else cdmp.Limits(linear_velocity=10.0, angular_velocity=50.0,
                                                        linear_acceleration=1e3)
    pl = Planner(m, limits, dt=dt, filter=filter, time_scale=1.2)
    pl.reset(m.start_position, m.start_orientation)
    U = m.goal_sequence(traj.t, g, qg, gd, wg, t_move, dt)
    refs = [pl.step(*goal_args(m, U, k)) for k in range(traj.t.size)]
    assert not any(r.filter_active for r in refs)
    P, Qr = arrays(refs, "position"), arrays(refs, "orientation")
    np.testing.assert_allclose(P, traj.position, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Qr * np.sign(np.sum(Qr * traj.orientation, axis=1))[:, None], traj.orientation,
                               rtol=0, atol=1e-12)
    V, W = arrays(refs, "velocity"), arrays(refs, "angular_velocity")
    np.testing.assert_allclose(V[:-1], np.diff(traj.position, axis=0) / dt, rtol=0, atol=1e-9)
    rel = Q.multiply(traj.orientation[1:], Q.conjugate(traj.orientation[:-1]))
    np.testing.assert_allclose(W[:-1], Q.to_rotation_vector(rel) / dt, rtol=0, atol=1e-9)
    # the secant is the DMP's velocity half a step on: within dt |a| (+ the goal's stop, one step)
    np.testing.assert_allclose(V, traj.velocity, rtol=0, atol=dt * np.abs(traj.acceleration).max() + 1e-9)
    np.testing.assert_allclose(arrays(refs, "acceleration")[1:], np.diff(V, axis=0) / dt, rtol=0, atol=1e-6)
    np.testing.assert_allclose(arrays(refs, "tau"), traj.tau, rtol=0, atol=1e-9)
    np.testing.assert_allclose(arrays(refs, "phase"), traj.phase, rtol=0, atol=1e-9)


def test_compiled_and_interpreted_paths_agree(models):
    m = models["openbox"]
    limits = cdmp.Limits(linear_velocity=0.1, angular_velocity=0.5, linear_acceleration=2.0)
    out = []
    for comp in (None, False):
        pl = Planner(m, limits, dt=0.002, filter="temporal", time_scale=0.7, phase_stopping=True,
                     compile=comp)
        pl.reset(m.start_position, m.start_orientation)
        refs = []
        for k in range(400):
            mp = refs[-1].position + 0.003 if refs else None
            refs.append(pl.step(m.goal_position + [0.001 * k * 0.002, 0, 0], m.goal_orientation,
                                [0.001, 0, 0], measured_position=mp))
        out.append((pl.backend, refs))
    (b1, r1), (b2, r2) = out
    assert b2 == "interpreted"
    for name in ("position", "velocity", "orientation", "angular_velocity"):
        np.testing.assert_allclose(arrays(r1, name), arrays(r2, name), rtol=0, atol=1e-12, err_msg=name)
    # τ: the temporal search's bisection can round one way or the other between the two backends
    np.testing.assert_allclose(arrays(r1, "tau"), arrays(r2, "tau"), rtol=1e-11, atol=0)
    assert any(r.filter_active for r in r1)


@pytest.mark.parametrize("filter", ["none", "qp", "temporal"])
def test_paper_fig7_problem_matches_rollout(filter):
    """The built-in Fig. 7 problem (composite DMP, goal moving 0.04 m/s and turning 0.1 rad/s
    for 2 s, then still), with its own limits (0.25 m/s, 1 rad/s, not reached), planned step
    by step through the report's planner adapter, equals the rollout to 1e-9."""
    from cdmp.app import report
    from cdmp.app.problem import builtin_problem
    assert cdmp.Planner is Planner                            # the adapter plans with this class
    problem = builtin_problem("paper_fig7", [f'task.filter="{filter}"', "task.duration=7.0"])
    model = cdmp.fit(problem.load_demonstration(), **problem.dmp_params())
    # the velocity limits only (the problem's acceleration and jerk limits act when the goal stops)
    limits = cdmp.Limits(**{k: v for k, v in problem.make_limits().to_dict().items() if k.endswith("velocity")})
    a = report.planner_planner(model, problem, limits)
    b = report.rollout_planner(model, problem, limits)
    assert b.speed.max() < limits.linear_velocity            # the limits are not reached
    assert b.angular_speed.max() < limits.angular_velocity
    for name in ("position", "tau", "phase"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-9, err_msg=name)
    np.testing.assert_allclose(np.abs(np.sum(a.orientation * b.orientation, axis=1)), 1.0, rtol=0, atol=1e-12)
    # the planner's twist is the secant of the poses: the rollout's velocity within dt |a|
    for v, acc in (("velocity", "acceleration"), ("angular_velocity", "angular_acceleration")):
        tol = problem.task.get("dt", 0.001) * np.abs(getattr(b, acc)).max() + 1e-9
        np.testing.assert_allclose(getattr(a, v), getattr(b, v), rtol=0, atol=tol, err_msg=v)
    assert b.final_position_error() < 1e-3
