"""The look-ahead of ``filter="temporal"`` (cdmp.online.look_ahead, issue #13 item 2).

The speed profile against closed forms (braking before a curve: ``μ² = X_end + 2 A s``), its
defining property on real paths (every drop of the profile is a deceleration within the
acceleration balls at both ends of the step; never above the velocity bound), and the planner's
use of it: planned at the first step of a still goal, dropped while the goal moves, planned
again once it has been still, and the path kept where the per-step choice alone leaves it.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_executed_reference import check_contract, polyline_distance, same_phase_deviation

import cdmp
from cdmp.model.primitive import SHORT_CHUNK
from cdmp.online.look_ahead import BACK_PER_STEP, _part_limits, _u_interval, speed_profile
from cdmp.online.planner import LOOK_AHEAD_STILL, Planner

from conftest import robotasks_path

TASKS = ("openbox", "pouring", "bottle2shelf")


@pytest.fixture(scope="module")
def models():
    return {t: cdmp.fit(cdmp.Demonstration.from_robotasks(robotasks_path(t), index=0), n_basis=50)
            for t in TASKS}


# --------------------------------------------------------------------------- the profile
@pytest.mark.parametrize("A, x_end", [(0.5, 0.0), (2.0, 0.25), (0.05, 0.01)])
def test_braking_before_a_sharp_curve_is_the_closed_form(A, x_end):
    """A straight path at unit nominal speed ending in a curve that allows only ``μ² = x_end``:
    going backwards the profile rises as ``x_end + 2 A (θ_c - θ)`` (v² = v_end² + 2 a s, exact
    for this discretisation too) until it meets 1, where ``θ_c`` is the sample before the curve
    (each step is planned within the balls of both its ends)."""
    h, n = 0.004, 400
    v = np.tile([1.0, 0.0, 0.0], (n, 1))
    a = np.zeros((n, 3))
    if x_end > 0:
        a[-1] = [0.0, A / x_end, 0.0]             # the curve: |c x| = A at x = x_end
    else:
        v[-1] = 0.0
        a[-1] = [0.0, 1e12, 0.0]                 # a stop: only x = A / 1e12 ~ 0 there
    X = speed_profile(h, [(v, a, None, A)])
    x_c = x_end if x_end > 0 else A / 1e12
    theta_left = h * (n - 2 - np.arange(n - 1))
    np.testing.assert_allclose(X[:-1], np.minimum(1.0, x_c + 2.0 * A * theta_left), rtol=1e-12, atol=1e-12)
    assert X[-1] == pytest.approx(x_c, rel=1e-12)


def test_velocity_bound_caps_the_profile():
    h, n = 0.004, 50
    rng = np.random.default_rng(3)
    v = rng.normal(size=(n, 3))
    X = speed_profile(h, [(v, np.zeros((n, 3)), 0.3, None)])
    cap = np.minimum(1.0, 0.09 / np.sum(v * v, axis=1))
    # no acceleration bound: the cap of both ends of each step, nothing else
    np.testing.assert_allclose(X, np.minimum(cap, np.append(cap[1:], cap[-1])), rtol=1e-12)


@pytest.mark.parametrize("task", TASKS)
def test_every_drop_of_the_profile_is_a_feasible_deceleration(models, task):
    """On the real paths (linear and angular parts): where the profile falls from sample i to
    i + 1, the rate change it asks for lies in the acceleration balls of both ends, and it never
    exceeds the velocity bounds or 1."""
    m, h = models[task], 0.004
    free = m.rollout(duration=12.0, dt=h, time_scale=0.5)
    parts = [(free.velocity, free.acceleration, 0.15, 0.5),
             (free.angular_velocity, free.angular_acceleration, 1.0, 4.0)]
    X = speed_profile(h, parts)
    assert X.min() < 0.5                                   # the bounds do bind on this path
    assert np.all(X <= 1.0 + 1e-15)
    u = (X[1:] - X[:-1]) / (2 * h)
    falling = u < 0
    for v, a, V, A in parts:
        assert np.all(X * np.sum(v * v, axis=1) <= V * V * (1 + 1e-12))
        _, _, b = _part_limits(v, a, V, A)
        for end in (slice(None, -1), slice(1, None)):
            lo, hi = _u_interval(X[:-1], *[x[end] for x in b[:3]], b[3])
            assert np.all(u[falling] >= lo[falling] - 1e-9 * np.abs(lo[falling]))


# --------------------------------------------------------------------------- in the planner
@pytest.mark.parametrize("task", ["pouring"])
def test_the_plan_keeps_the_path_where_the_per_step_choice_leaves_it(models, task):
    """Issue #13's pouring case: the per-step choice alone (look_ahead=False) leaves the path by
    millimetres (and the orientation by tens of mrad at the same phase); with the plan both are
    kept (<= 1e-6 m, <= 1e-5 rad here) and the motion is faster."""
    m, dt = models[task], 1e-3
    free = m.rollout(duration=15.0, dt=dt, time_scale=0.5)
    limits = cdmp.Limits(0.15, 1.0, 0.5, 4.0)
    out = {}
    for look in (False, True):
        pl = Planner(m, limits, dt=dt, filter="temporal", time_scale=0.5, look_ahead=look)
        pl.reset(m.start_position, m.start_orientation)
        refs = [pl.step(m.goal_position, m.goal_orientation) for _ in range(int(20 / dt))]
        check_contract(refs, dt, limits)
        P = np.array([r.position for r in refs])
        far = np.nonzero(np.linalg.norm(P - m.goal_position, axis=1) > 1e-4)[0]
        out[look] = (polyline_distance(P, free.position).max(), far.max() * dt, pl.path_left,
                     same_phase_deviation(refs, free)[1])
    assert out[False][0] > 1e-3 and out[False][3] > 1e-2     # what the plan fixes (orientation too)
    assert out[True][0] <= 1e-6 and out[True][2] == 0 and out[True][3] <= 1e-5
    assert out[True][1] < out[False][1]


def test_plan_follows_the_goal_still_moving_still(models):
    """Planned at the first step (still goal); dropped while the goal moves (a stated velocity);
    planned again LOOK_AHEAD_STILL after it stops; a goal jump drops it too."""
    m, dt = models["openbox"], 1e-3
    pl = Planner(m, cdmp.Limits(0.15, 1.0, 0.5, 4.0), dt=dt, filter="temporal", time_scale=0.5)
    look = pl._look
    pl.reset(m.start_position, m.start_orientation)
    g, qg = m.goal_position.copy(), m.goal_orientation
    pl.step(g, qg)
    assert look.valid and look.plans == 1
    for _ in range(200):
        pl.step(g, qg)
    assert look.plans == 1
    vel = np.array([0.02, 0.0, 0.0])
    for _ in range(100):
        g = g + dt * vel
        pl.step(g, qg, goal_velocity=vel)
        assert not look.valid
    # the first still step differs from the goal extrapolated at its last stated velocity (a
    # jump of dt |vel|): stillness counts from the step after it
    # made inside the loop from then on, a bounded share per step (test_plan_made_in_shares_*)
    wait = int(round(LOOK_AHEAD_STILL / dt)) + 1
    for k in range(wait):
        pl.step(g, qg)
        assert not look.valid and look.pending == (k == wait - 1)
    k = 0
    while look.pending:
        pl.step(g, qg)
        k += 1
    assert look.valid and look.plans == 2
    n = look._samples(pl._tau_nom)
    # rollout chunks, 2 parts' caps, 40 bisection rounds, the step's far ends, 4 brakes (2 parts x 2
    # ends) made lists, the backward pass, the 4 lists freed, the end
    assert k <= -(-n // SHORT_CHUNK) + 2 + 40 + 1 + 4 + -(-n // BACK_PER_STEP) + 4 + 1
    pl.step(g + np.array([0.0, 0.05, 0.0]), qg)           # a jump
    assert not look.valid
    for _ in range(3000):
        r = pl.step(g + np.array([0.0, 0.05, 0.0]), qg)
    assert look.plans == 3 and np.isfinite(r.position).all()


@pytest.mark.parametrize("task", TASKS)
def test_plan_made_in_shares_is_the_plan_made_at_once(models, task):
    """A plan made inside the loop (LookAhead.start + one advance per step, after a goal comes to
    rest) is the plan of the whole path computed at once by the pieces on their own: the model's
    rollout (CompositeDMP.roll, CHUNK steps per call instead of SHORT_CHUNK: equal to rounding)
    and speed_profile -- the same sigma_min at every phase."""
    m = models[task]
    pl = Planner(m, cdmp.Limits(0.15, 1.0, 0.5, 4.0), dt=1e-3, filter="temporal", time_scale=0.5)
    pl.reset(m.start_position, m.start_orientation)
    for _ in range(700):                               # somewhere along the path
        pl.step(m.goal_position, m.goal_orientation)
    look, s = pl._look, pl._s.copy()
    s[pl._i_tau] = pl._tau_nom
    U = np.repeat(pl._u.reshape(-1, 1), look._samples(pl._tau_nom), axis=1)
    Y, _ = m.roll(s, U, look.h, pl._P)
    O = m.structure.output
    parts = [(Y[O[v]].T, Y[O[a]].T) + b for (v, a), b in
             zip((("velocity", "acceleration"), ("angular_velocity", "angular_acceleration")), look.bounds)]
    at_once = (list(-Y[O.index("phase")]), list(speed_profile(look.h, parts, look.speed_up ** 2)))
    look.start(s, pl._u, pl._P, pl._tau_nom)
    assert look.pending and not look.valid
    shares = 0
    while look.pending:
        look.advance()
        shares += 1
    assert look.valid and shares > 40
    np.testing.assert_allclose(look._neg_phase, at_once[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(look._x, at_once[1], rtol=1e-9, atol=1e-15)
    phases = -np.linspace(at_once[0][0], at_once[0][-1], 257)
    assert max(abs(look.sigma_min(x) - 1.0 / np.sqrt(np.interp(-x, at_once[0], at_once[1])))
               for x in phases) <= 1e-9
    look.start(s, pl._u, pl._P, pl._tau_nom)
    look.advance()
    look.cancel()                                      # a goal that moves again drops it
    assert not look.pending and not look.valid


def test_reset_with_the_goal_makes_the_first_plan_before_the_loop(models):
    """reset(..., goal_position=, goal_orientation=) makes the plan the first step from rest would
    make (so that step costs no more than the others) and the motion is the same; a first step
    toward another goal plans again; wrong goal arguments are refused at reset."""
    m, dt = models["pouring"], 1e-3
    lim = cdmp.Limits(0.15, 1.0, 0.5, 4.0)
    runs = {}
    for given in (False, True):
        pl = Planner(m, lim, dt=dt, filter="temporal", time_scale=0.5)
        kw = dict(goal_position=m.goal_position, goal_orientation=m.goal_orientation) if given else {}
        pl.reset(m.start_position, m.start_orientation, **kw)
        assert pl._look.valid == given and pl._look.plans == int(given)
        refs = [pl.step(m.goal_position, m.goal_orientation) for _ in range(6000)]
        assert pl._look.plans == 1
        runs[given] = np.array([r.position for r in refs])
    np.testing.assert_allclose(runs[True], runs[False], rtol=0, atol=1e-9)
    pl.reset(m.start_position, m.start_orientation, goal_position=m.goal_position + 0.05,
             goal_orientation=m.goal_orientation)
    pl.step(m.goal_position, m.goal_orientation)                 # not the goal it was told
    assert pl._look.valid and pl._look.plans == 3
    with pytest.raises(cdmp.CdmpError, match="goal_orientation is required"):
        pl.reset(m.start_position, m.start_orientation, goal_position=m.goal_position)
    with pytest.raises(cdmp.CdmpError, match="goal_position"):
        pl.reset(m.start_position, m.start_orientation, goal_position=[1.0, 2.0],
                 goal_orientation=m.goal_orientation)
    qp = Planner(m, lim, dt=dt)                                   # no plan to make: accepted, checked
    qp.reset(m.start_position, m.start_orientation, goal_position=m.goal_position,
             goal_orientation=m.goal_orientation)
    with pytest.raises(cdmp.CdmpError, match="unit quaternion"):
        qp.reset(m.start_position, m.start_orientation, goal_position=m.goal_position,
                 goal_orientation=[1.0, 1.0, 0.0, 0.0])


def test_no_plan_without_bounds_or_with_qp_or_when_switched_off(models):
    m = models["openbox"]
    lim = cdmp.Limits(0.15, 1.0, 0.5, 4.0)
    assert Planner(m, lim, filter="qp")._look is None
    assert Planner(m, None, filter="temporal")._look is None
    assert Planner(m, lim, filter="temporal", look_ahead=False)._look is None
    assert Planner(m, lim, filter="temporal")._look is not None


@pytest.mark.parametrize("task", TASKS)
def test_speed_up_runs_the_path_near_time_optimally_within_every_bound(models, task):
    """speed_up=10: where the bounds leave room the temporal mode runs faster than its time scale
    (sigma < 1), still on the unconstrained path (<= 1 mm, issue #13; measured <= 0.07 mm), every
    bound held on the poses, the
    goal reached -- and sooner than with speed_up=1 (issue #13's completion-time target; the
    ratio to TOPP-RA is measured in benchmarks/bench_executed.py)."""
    m, dt = models[task], 1e-3
    free = m.rollout(duration=15.0, dt=dt, time_scale=0.5)
    limits = cdmp.Limits(0.15, 1.0, 0.5, 4.0)
    T = {}
    for su in (1.0, 10.0):
        pl = Planner(m, limits, dt=dt, filter="temporal", time_scale=0.5, speed_up=su)
        pl.reset(m.start_position, m.start_orientation)
        refs = [pl.step(m.goal_position, m.goal_orientation) for _ in range(int(14 / dt))]
        check_contract(refs, dt, limits)
        P = np.array([r.position for r in refs])
        assert polyline_distance(P, free.position).max() <= 1e-3
        far = np.nonzero(np.linalg.norm(P - m.goal_position, axis=1) > 1e-4)[0]
        assert far.max() < len(P) - 1000                     # reached, and it stays
        T[su] = far.max() * dt
        sig = np.array([r.time_scaling for r in refs])
        assert sig.min() >= 1.0 / su - 1e-12
        if su > 1:
            assert sig.min() < 0.5
    assert T[10.0] <= T[1.0]      # measured 5.69 -> 4.99 s (openbox), 7.15 -> 7.13 s (pouring: bounds bind)


def test_speed_up_refused_where_it_cannot_be_safe(models):
    m = models["openbox"]
    lim = cdmp.Limits(0.15, 1.0, 0.5, 4.0)
    with pytest.raises(cdmp.CdmpError, match="speed_up must be >= 1"):
        Planner(m, lim, filter="temporal", speed_up=0.5)
    for kw in ({"filter": "qp"}, {"filter": "temporal", "look_ahead": False}):
        with pytest.raises(cdmp.CdmpError, match="needs filter='temporal'"):
            Planner(m, lim, speed_up=2.0, **kw)
    with pytest.raises(cdmp.CdmpError, match="needs filter='temporal'"):
        Planner(m, None, filter="temporal", speed_up=2.0)
    with pytest.raises(cdmp.CdmpError, match="with a jerk bound is not supported"):
        Planner(m, cdmp.Limits(0.15, 1.0, 0.5, 4.0, linear_jerk=50.0), filter="temporal", speed_up=2.0)
