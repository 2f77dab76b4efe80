"""Issue 8, run-time reliability: random and adversarial goal streams never make the planner
emit a non-finite or unsafe command (hypothesis property tests)."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import cdmp
from cdmp import quaternion as Q

V_MAX, W_MAX, A_MAX, DT = 0.25, 1.0, 2.0, 0.004
REL = 1 + 1e-9


def _demo():
    t = np.linspace(0, 2.0, 200)
    s = t / t[-1]
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5
    p = np.stack([0.4 * mj, 0.1 * np.sin(np.pi * s), 0.1 * mj], 1)
    q = Q.from_rotation_vector(np.stack([1.0 * mj, 0.2 * np.sin(np.pi * s), -0.3 * mj], 1))
    return cdmp.Demonstration(t, p, q)


MODEL = cdmp.fit(_demo(), n_basis=10)

finite = st.floats(-1.0, 1.0)
vec = st.tuples(finite, finite, finite).map(np.array)
goal_event = st.one_of(
    st.tuples(st.just("drift"), vec),                                 # small motion of the goal
    st.tuples(st.just("jump"), vec.map(lambda v: 2.0 * v)),           # up to 2 m jumps
    st.tuples(st.just("nan"), st.sampled_from([np.nan, np.inf, -np.inf])),
    st.tuples(st.just("spin"), vec.map(lambda v: 3.0 * v)),           # rotate the goal by up to ~5 rad
    st.tuples(st.just("fast"), vec.map(lambda v: 5.0 * v)),           # claims a goal speed of 5 m/s
    st.tuples(st.just("nonunit"), st.floats(0.995, 1.005)),           # within the documented tolerance
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(events=st.lists(goal_event, min_size=10, max_size=80),
       filt=st.sampled_from(["qp", "temporal"]), accel=st.booleans(), kappa=st.floats(0.3, 2.0))
def test_goal_streams_keep_outputs_finite_and_within_bounds(events, filt, accel, kappa):
    lim = cdmp.Limits(linear_velocity=V_MAX, angular_velocity=W_MAX,
                      linear_acceleration=A_MAX if accel else None,
                      angular_acceleration=4 * A_MAX if accel else None)
    pl = cdmp.Planner(MODEL, limits=lim, dt=DT, filter=filt, time_scale=kappa)
    pl.reset(MODEL.start_position, MODEL.start_orientation)
    g, qg = MODEL.goal_position.copy(), MODEL.goal_orientation.copy()
    v_prev = np.zeros(3)
    w_prev = np.zeros(3)
    have_goal = False
    for kind, val in events:
        gv = None
        g_in, q_in = g, qg
        if kind == "drift":
            g = g + 0.01 * val
            g_in = g
        elif kind == "jump":
            g = g + val
            g_in = g
        elif kind == "nan":
            g_in = np.array([val, 0.0, 0.0])
        elif kind == "spin":
            qg = Q.multiply(Q.from_rotation_vector(val), qg)
            q_in = qg
        elif kind == "fast":
            gv = val
        elif kind == "nonunit":
            q_in = qg * val
        if kind == "nan" and not have_goal:
            with pytest.raises(cdmp.InvalidInputError, match="first goal must be finite"):
                pl.step(g_in, q_in, goal_velocity=gv)      # nothing to hold yet: documented error
            continue
        ref = pl.step(g_in, q_in, goal_velocity=gv)
        have_goal = True
        for a in (ref.position, ref.velocity, ref.orientation, ref.angular_velocity):
            assert np.isfinite(a).all()
        assert abs(np.linalg.norm(ref.orientation) - 1) < 1e-9
        assert np.linalg.norm(ref.velocity) <= V_MAX * REL
        assert np.linalg.norm(ref.angular_velocity) <= W_MAX * REL
        if accel:
            assert np.linalg.norm(ref.velocity - v_prev) <= A_MAX * DT * REL + 1e-15
            assert np.linalg.norm(ref.angular_velocity - w_prev) <= 4 * A_MAX * DT * REL + 1e-15
        v_prev, w_prev = ref.velocity, ref.angular_velocity
        if kind == "nan":
            assert ref.goal_held


def test_missed_calls_only_slow_the_reference():
    """The planner's period is fixed: a caller that misses periods (here it calls once every
    third period of wall time, while the goal moves on in wall time) still gets exactly one
    period's advance per call -- |dp| <= v_max dt, |dq| <= w_max dt, ref.t counts calls, not
    wall time -- never a catch-up jump; and once the goal stops the plan still reaches it."""
    lim = cdmp.Limits(linear_velocity=V_MAX, angular_velocity=W_MAX)
    pl = cdmp.Planner(MODEL, limits=lim, dt=DT, filter="qp")
    pl.reset(MODEL.start_position, MODEL.start_orientation)
    g0, gv, t_move, every = MODEL.goal_position, np.array([0.05, -0.02, 0.0]), 1.0, 3
    prev_p, prev_q = MODEL.start_position, MODEL.start_orientation
    for k in range(2500):
        wall = every * k * DT                     # the caller missed every - 1 periods
        moving = wall < t_move
        g = g0 + gv * min(wall, t_move)
        ref = pl.step(g, MODEL.goal_orientation, goal_velocity=gv if moving else None)
        assert ref.t == pytest.approx(k * DT, abs=1e-12)
        assert np.linalg.norm(ref.position - prev_p) <= V_MAX * DT * REL + 1e-15
        assert Q.angle_between(ref.orientation, prev_q) <= W_MAX * DT * REL + 1e-12
        prev_p, prev_q = ref.position, ref.orientation
    assert np.linalg.norm(ref.position - (g0 + gv * t_move)) < 1e-3
    assert Q.angle_between(ref.orientation, MODEL.goal_orientation) < 1e-3


@pytest.mark.parametrize("bad", [np.array([1.0, 1.0, 0.0, 0.0]), np.zeros(4)])
def test_far_from_unit_goal_quaternion_is_rejected(bad):
    pl = cdmp.Planner(MODEL, limits=cdmp.Limits(linear_velocity=V_MAX), dt=DT)
    pl.reset(MODEL.start_position, MODEL.start_orientation)
    with pytest.raises(cdmp.InvalidInputError, match="norm|unit"):
        pl.step(MODEL.goal_position, bad)
