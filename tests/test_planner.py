"""Tests of the online planner (cdmp.online.planner): bounds, convergence, time scaling, phase
stopping, inputs. The filter's exact projection, the parity with the model's functions and with
the rollout are in tests/test_planner_parity.py.

Real demonstrations from $CDMP_DATA/robotasks9 (openbox, pouring, bottle2shelf),
laid on a 5 s time grid (peak demo speeds 0.22-0.39 m/s, 0.9-1.1 rad/s: the limits
v_max = 0.25 m/s and w_max = 1 rad/s bind for time scales below about 1.5).
N = 20 basis functions. The randomised stress test (issue item 1) runs 300 seeded
trials at dt = 5 ms to fit the test budget; benchmarks/bench_planner.py runs 10 000
trials (at dt = 5 ms too) and times the planner at dt = 1 ms.
"""

from __future__ import annotations

import numpy as np
import pytest

import cdmp
from cdmp import quaternion as Q
from cdmp.errors import CdmpError, InvalidInputError, InvalidParameterError
from cdmp.online.planner import Planner

from conftest import goal_args, random_direction, robotasks_path

TASKS = ("openbox", "pouring", "bottle2shelf")
V_MAX, W_MAX = 0.25, 1.0
REL = 1e-9                      # bounds hold to this relative tolerance
POS_TOL, ORI_TOL = 1e-3, 1e-3   # final errors, m and rad
N_BASIS = 20
DEMO_DURATION = 5.0


@pytest.fixture(scope="module")
def models():
    out = {}
    for name in TASKS:
        demo = cdmp.Demonstration.from_robotasks(robotasks_path(name), index=0, duration=DEMO_DURATION)
        out[name] = cdmp.fit(demo, n_basis=N_BASIS)
    return out


def random_rotation(rng, max_angle):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return Q.from_rotation_vector(axis * rng.uniform(0, max_angle))




def run(planner, model, p0, q0, g, qg, gd=None, wg=None, t_move=0.0, settle=3.0,
        measured=None, extra=0.0):
    """Feed a goal moving at (gd, wg) for t_move s, then still; run until t_move + settle*tau
    (tau as reported when the goal stops) + extra s.

    ``measured(k, refs)`` may return a measured position for step k. Returns the list of
    references and the goal poses given (G (K, 3), QG (K, 4)).
    """
    gd = np.zeros(3) if gd is None else gd
    wg = np.zeros(3) if wg is None else wg
    dt = planner.dt
    planner.reset(p0, q0)
    horizon = t_move + settle * 3.0 * planner.time_scale * model.tau_d + extra + 1.0
    chunk = int(round(horizon / dt)) + 1
    U = model.goal_sequence(np.arange(chunk) * dt, g, qg, gd, wg, t_move, dt)
    refs = []
    k, k_end = 0, None
    while True:
        if k >= U.shape[1]:
            raise RuntimeError("run did not finish within its horizon")
        mp = None if measured is None else measured(k, refs)
        r = planner.step(*goal_args(model, U, k), measured_position=mp)
        refs.append(r)
        if k_end is None and k * dt >= t_move:
            k_end = k + int(np.ceil((settle * r.tau + extra) / dt))
        if k_end is not None and k >= k_end:
            break
        k += 1
    G = model.structure.goal
    return refs, U[G["position"], :k + 1].T, U[G["orientation"], :k + 1].T


def arrays(refs, name):
    return np.array([getattr(r, name) for r in refs])


def final_errors(refs, G, QG):
    return (float(np.linalg.norm(refs[-1].position - G[-1])),
            float(Q.angle_between(refs[-1].orientation, QG[-1])))


# --------------------------------------------------------------------------- item 1
def test_randomised_stress_bounds_and_convergence(models):
    """300 seeded trials: random start/goal (±10 cm, ±30°), moving and rotating goal (up to
    0.5 v_max, 0.5 w_max for up to 2 s), time scale 0.3-2; filter="qp". Bounds on the twists
    and on the poses' differences, the executed-reference contract, convergence."""
    rng = np.random.default_rng(12345)
    dt = 0.005
    limits = cdmp.Limits(linear_velocity=V_MAX, angular_velocity=W_MAX)
    planners = {n: Planner(m, limits, dt=dt, filter="qp") for n, m in models.items()}
    n_trials, active_trials, worst = 300, 0, [0.0, 0.0, 0.0, 0.0]
    for i in range(n_trials):
        name = TASKS[i % 3]
        m = models[name]
        p0 = m.start_position + rng.uniform(-0.1, 0.1, 3)
        q0 = Q.multiply(random_rotation(rng, np.radians(30)), m.start_orientation)
        g = m.goal_position + rng.uniform(-0.1, 0.1, 3)
        qg = Q.multiply(random_rotation(rng, np.radians(30)), m.goal_orientation)
        gd = random_direction(rng) * rng.uniform(0, 0.5 * V_MAX)
        wg = random_direction(rng) * rng.uniform(0, 0.5 * W_MAX)
        t_move = rng.uniform(0, 2.0)
        pl = planners[name]
        pl.time_scale = kappa = rng.uniform(0.3, 2.0)
        refs, G, QG = run(pl, m, p0, q0, g, qg, gd, wg, t_move)
        sp = np.linalg.norm(arrays(refs, "velocity"), axis=1).max()
        wsp = np.linalg.norm(arrays(refs, "angular_velocity"), axis=1).max()
        ep, eo = final_errors(refs, G, QG)
        # the reference pose moves no more per step than the bounds allow, either
        P, QR = arrays(refs, "position"), arrays(refs, "orientation")
        dp = np.linalg.norm(np.diff(P, axis=0), axis=1).max()
        dq = Q.angle_between(QR[1:], QR[:-1]).max()
        assert dp <= V_MAX * dt * (1 + REL) and dq <= W_MAX * dt * (1 + 1e-6), (i, dp, dq)
        # the executed-reference contract (issue #13): the poses are the integrated twists
        V, W = arrays(refs, "velocity"), arrays(refs, "angular_velocity")
        gap = np.linalg.norm(P[1:] - (P[:-1] + dt * V[:-1]), axis=1).max()
        assert gap <= 1e-12 * V_MAX * dt, (i, gap)
        QI = Q.multiply(Q.exp(dt * W[:-1] / 2), QR[:-1])
        assert Q.angle_between(QR[1:], QI).max() <= 1e-9 * W_MAX * dt, i
        assert (np.sum(QR[1:] * QR[:-1], axis=1) >= 0).all(), i       # one hemisphere
        assert sp <= V_MAX * (1 + REL), (i, name, kappa, sp)
        assert wsp <= W_MAX * (1 + REL), (i, name, kappa, wsp)
        assert ep <= POS_TOL and eo <= ORI_TOL, (i, name, kappa, ep, eo)
        active_trials += pl.filter_steps > 0
        worst = [max(a, b) for a, b in zip(worst, (sp, wsp, ep, eo))]
    # the limits were actually exercised
    assert active_trials > n_trials // 3, active_trials
    print(f"\nstress: {n_trials} trials, filter active in {active_trials}; max speed {worst[0]:.12g}, "
          f"max angular speed {worst[1]:.12g}, worst final errors {worst[2]:.2e} m {worst[3]:.2e} rad")


# --------------------------------------------------------------------------- item 2
def test_goal_faster_than_the_limit_lag_reported_then_reached(models):
    m = models["pouring"]
    dt = 0.002
    pl = Planner(m, cdmp.Limits(linear_velocity=V_MAX, angular_velocity=W_MAX), dt=dt, filter="qp")
    d = m.goal_position - m.start_position
    gd = 2.0 * V_MAX * d / np.linalg.norm(d)      # away from the start: the goal outruns
    t_move = 1.0
    refs, G, QG = run(pl, m, m.start_position, m.start_orientation, m.goal_position,
                      m.goal_orientation, gd, np.zeros(3), t_move)
    V = arrays(refs, "velocity")
    assert np.linalg.norm(V, axis=1).max() <= V_MAX * (1 + REL)
    assert np.linalg.norm(arrays(refs, "angular_velocity"), axis=1).max() <= W_MAX * (1 + REL)
    lag = arrays(refs, "lag")
    P = arrays(refs, "position")
    np.testing.assert_allclose(lag, np.linalg.norm(G - P, axis=1), rtol=1e-12, atol=1e-15)
    k_stop = int(round(t_move / dt))
    # the goal outran the reference: the lag grew while it moved, by at least (2 - 1) v_max t
    assert lag[k_stop] >= lag[0] + (2.0 - 1.0) * V_MAX * t_move
    assert lag.max() > 1.4 * lag[0]
    ep, eo = final_errors(refs, G, QG)
    assert ep <= POS_TOL and eo <= ORI_TOL


# --------------------------------------------------------------------------- item 3
@pytest.mark.parametrize("filter", ["qp", "temporal"])
def test_acceleration_bound_holds_including_release(models, filter):
    m = models["openbox"]
    dt = 0.002
    a_max, al_max = 1.0, 4.0
    limits = cdmp.Limits(linear_velocity=V_MAX, angular_velocity=W_MAX, linear_acceleration=a_max,
                         angular_acceleration=al_max)
    pl = Planner(m, limits, dt=dt, filter=filter, time_scale=0.5)
    g = m.goal_position + np.array([0.05, 0.0, -0.05])
    refs, G, QG = run(pl, m, m.start_position, m.start_orientation, g, m.goal_orientation,
                      np.array([0.02, 0.03, 0.0]), np.array([0.0, 0.0, 0.2]), 1.0)
    V, W = arrays(refs, "velocity"), arrays(refs, "angular_velocity")
    sp = np.linalg.norm(V, axis=1)
    assert sp.max() <= V_MAX * (1 + REL) and np.linalg.norm(W, axis=1).max() <= W_MAX * (1 + REL)
    dv = np.linalg.norm(np.diff(V, axis=0), axis=1) / dt
    dw = np.linalg.norm(np.diff(W, axis=0), axis=1) / dt
    assert dv.max() <= a_max * (1 + REL), dv.max()
    assert dw.max() <= al_max * (1 + REL), dw.max()
    # the velocity limit was active and released (so the release instant was covered)
    if filter == "qp":
        at_limit = sp >= V_MAX * (1 - 1e-6)
    else:                                   # temporal: the limit acts through tau
        at_limit = arrays(refs, "time_scaling") > 1 + 1e-9
    assert at_limit.any() and np.any(at_limit[:-1] & ~at_limit[1:])
    if filter == "qp":
        # where the filter acted, the reported acceleration is that of the executed velocities
        A, act = arrays(refs, "acceleration"), arrays(refs, "filter_active")
        assert act.sum() > 10
        np.testing.assert_allclose(A[1:][act[1:]], np.diff(V, axis=0)[act[1:]] / dt, rtol=0,
                                   atol=1e-9 * a_max)
    ep, eo = final_errors(refs, G, QG)
    assert ep <= POS_TOL and eo <= ORI_TOL


def test_no_windup_no_jump_at_release(models):
    """Without an acceleration bound the filter still never makes the velocity jump: the
    executed velocity changes per step no more than the unconstrained DMP's does."""
    m = models["pouring"]
    dt = 0.002
    free = m.rollout(dt=dt, time_scale=0.5, duration=8.0)
    jump_free = (np.linalg.norm(np.diff(free.velocity, axis=0), axis=1) / dt).max()
    pl = Planner(m, cdmp.Limits(linear_velocity=V_MAX, angular_velocity=W_MAX), dt=dt, time_scale=0.5)
    refs, G, QG = run(pl, m, m.start_position, m.start_orientation, m.goal_position, m.goal_orientation)
    V = arrays(refs, "velocity")
    assert pl.filter_steps > 50
    jump = (np.linalg.norm(np.diff(V, axis=0), axis=1) / dt).max()
    assert jump <= 1.05 * jump_free, (jump, jump_free)
    # the filtered motion still reaches the goal (nothing wound up)
    ep, eo = final_errors(refs, G, QG)
    assert ep <= POS_TOL and eo <= ORI_TOL


# --------------------------------------------------------------------------- item 4
def _arc_resample(P, n=400):
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    u = np.linspace(0, s[-1], n)
    return np.stack([np.interp(u, s, P[:, i]) for i in range(3)], axis=1), s[-1]


def test_temporal_keeps_the_path_and_slows_down(models):
    m = models["pouring"]
    dt = 0.002
    kappa = 0.6                                  # demo peak 0.39 m/s / 0.6: far above v_max
    g = m.goal_position + np.array([0.03, 0.02, -0.02])
    free = Planner(m, None, dt=dt, filter="none", time_scale=kappa)
    temp = Planner(m, cdmp.Limits(linear_velocity=V_MAX, angular_velocity=W_MAX), dt=dt,
                   filter="temporal", time_scale=kappa)
    rf, G, QG = run(free, m, m.start_position, m.start_orientation, g, m.goal_orientation)
    rt, G2, QG2 = run(temp, m, m.start_position, m.start_orientation, g, m.goal_orientation, extra=5.0)
    Pf, Pt = arrays(rf, "position"), arrays(rt, "position")
    Vf, Vt = arrays(rf, "velocity"), arrays(rt, "velocity")
    assert np.linalg.norm(Vf, axis=1).max() > 1.3 * V_MAX       # unconstrained breaks the limit
    assert np.linalg.norm(Vt, axis=1).max() <= V_MAX * (1 + REL)
    assert np.linalg.norm(arrays(rt, "angular_velocity"), axis=1).max() <= W_MAX * (1 + REL)
    Af, length = _arc_resample(Pf)
    At, _ = _arc_resample(Pt)
    dev = np.linalg.norm(Af - At, axis=1).max()
    assert dev <= 0.01 * length, (dev, length)
    # it takes longer: time to come within 1 mm of the goal
    def arrival(P):
        return np.argmax(np.linalg.norm(P - g, axis=1) <= 1e-3) * dt
    assert arrival(Pt) > arrival(Pf) + 0.2
    # the slow-down was by tau, and the backstop (almost) never had to act
    assert max(r.time_scaling for r in rt) > 1.3
    assert temp.filter_steps <= 0.01 * len(rt), temp.filter_steps
    ep, eo = final_errors(rt, G2, QG2)
    assert ep <= POS_TOL and eo <= ORI_TOL


# --------------------------------------------------------------------------- item 6
def test_blocked_arm_phase_stopping(models):
    """The measured pose is held still for 1 s mid-motion while the goal keeps moving."""
    m = models["openbox"]
    dt = 0.002
    a_max = 2.0
    limits = cdmp.Limits(linear_velocity=V_MAX, angular_velocity=W_MAX, linear_acceleration=a_max)
    t_block, t_move = 1.5, 3.5
    k0, k1 = int(t_block / dt), int((t_block + 1.0) / dt)
    gd, g = np.array([0.0, 0.03, 0.02]), m.goal_position

    def measured(k, refs):
        # an ideal robot one step behind the reference, except while blocked
        if not refs:
            return None
        if k0 <= k < k1:
            return refs[k0 - 1].position + refs[k0 - 1].velocity * dt
        return refs[-1].position + refs[-1].velocity * dt

    drift = {}
    for ps in (True, False):
        pl = Planner(m, limits, dt=dt, filter="qp", phase_stopping=ps, phase_stop_gain=1e5)
        refs, G, QG = run(pl, m, m.start_position, m.start_orientation, g, m.goal_orientation, gd,
                          np.zeros(3), t_move, measured=measured)
        P = arrays(refs, "position")
        held = refs[k0 - 1].position + refs[k0 - 1].velocity * dt
        drift[ps] = np.linalg.norm(P[k0:k1] - held, axis=1).max()
        V = arrays(refs, "velocity")
        assert np.linalg.norm(V, axis=1).max() <= V_MAX * (1 + REL)
        assert np.linalg.norm(arrays(refs, "angular_velocity"), axis=1).max() <= W_MAX * (1 + REL)
        dv = np.linalg.norm(np.diff(V, axis=0), axis=1) / dt
        assert dv.max() <= a_max * (1 + REL)
        ep, eo = final_errors(refs, G, QG)
        assert ep <= POS_TOL and eo <= ORI_TOL, (ps, ep, eo)
        if ps:
            phase = arrays(refs, "phase")
            tracking = arrays(refs, "tracking_error")
            assert tracking[k0:k1].max() > 0.005
            # the phase nearly stops while blocked
            rate_blocked = (phase[k1 - 1] - phase[k1 - 101]) / 100
            rate_free = (phase[k0 - 1] - phase[k0 - 101]) / 100
            assert abs(rate_blocked) < 0.2 * abs(rate_free)
    # with phase stopping the reference waits; without it it runs away
    assert drift[True] < 0.03 and drift[False] > 3 * drift[True], drift


# --------------------------------------------------------------------------- inputs
def test_goal_input_validation(models):
    m = models["pouring"]
    pl = Planner(m, cdmp.Limits(linear_velocity=V_MAX, angular_velocity=W_MAX), dt=0.002)
    with pytest.raises(InvalidInputError):
        pl.step(m.goal_position, m.goal_orientation)              # before reset
    pl.reset(m.start_position, m.start_orientation)
    with pytest.raises(InvalidInputError):
        pl.step([np.nan, 0, 0], m.goal_orientation)               # nothing to hold yet
    r0 = pl.step(m.goal_position, m.goal_orientation)
    assert not r0.goal_held
    # NaN / inf goal: the last valid goal is held, still
    for bad in ([np.nan, 0.0, 0.0], [np.inf, 1.0, 2.0]):
        r = pl.step(bad, m.goal_orientation)
        assert r.goal_held and np.isfinite(r.position).all()
    r = pl.step(m.goal_position, m.goal_orientation, goal_velocity=[np.nan, 0, 0])
    assert r.goal_held
    assert pl.goal_holds == 3
    # a nearly unit quaternion is normalised (same reference as the unit one)
    pa = Planner(m, None, dt=0.002)
    pb = Planner(m, None, dt=0.002)
    for p in (pa, pb):
        p.reset(m.start_position, m.start_orientation)
    ra = pa.step(m.goal_position, m.goal_orientation)
    rb = pb.step(m.goal_position, 1.004 * m.goal_orientation)
    np.testing.assert_allclose(rb.velocity, ra.velocity, atol=1e-12)
    with pytest.raises(InvalidInputError):
        pl.step(m.goal_position, 1.5 * m.goal_orientation)
    with pytest.raises(InvalidInputError):
        pl.step(m.goal_position[:2], m.goal_orientation)
    with pytest.raises(InvalidInputError):
        pl.step(m.goal_position)                                  # composite needs an orientation
    with pytest.raises(InvalidInputError):
        pl.step(m.goal_position, m.goal_orientation, measured_orientation=m.goal_orientation)
    with pytest.raises(InvalidInputError):
        pl.step(m.goal_position, m.goal_orientation, measured_position=[np.nan, 0.0, 0.0])
    with pytest.raises(InvalidInputError):
        pl.reset(m.start_position, [1.0, 1.0, 0.0, 0.0])
    with pytest.raises(InvalidParameterError):
        Planner(m, dt=0.0)
    with pytest.raises(InvalidParameterError):
        Planner(m, filter="magic")
    with pytest.raises(CdmpError):
        Planner(m, limits={"linear_velocity": 1.0})


def test_goal_jump_keeps_the_reference_continuous(models):
    m = models["bottle2shelf"]
    dt = 0.002
    pl = Planner(m, cdmp.Limits(linear_velocity=V_MAX, angular_velocity=W_MAX), dt=dt)
    pl.reset(m.start_position, m.start_orientation)
    g1 = m.goal_position + np.array([0.1, 0.1, 0.0])
    qg1 = Q.multiply(Q.from_rotation_vector(np.array([0.0, 0.0, 0.4])), m.goal_orientation)
    refs = []
    for k in range(int(25 / dt)):
        jumped = k * dt >= 2.0
        refs.append(pl.step(g1 if jumped else m.goal_position, qg1 if jumped else m.goal_orientation))
    P, V = arrays(refs, "position"), arrays(refs, "velocity")
    step = np.linalg.norm(np.diff(P, axis=0), axis=1)
    # the position moves by the executed velocity only (no jump with the goal)
    assert step.max() <= V_MAX * dt * 1.01
    assert np.linalg.norm(V, axis=1).max() <= V_MAX * (1 + REL)
    assert np.linalg.norm(P[-1] - g1) <= POS_TOL
    assert Q.angle_between(refs[-1].orientation, qg1) <= ORI_TOL


def test_position_only_model():
    rng = np.random.default_rng(3)
    t = np.linspace(0, 3.0, 300)
    s = 0.5 - 0.5 * np.cos(np.pi * t / 3.0)
    P = np.stack([0.4 * s, 0.2 * np.sin(np.pi * s), 0.1 * s], axis=1)
    m = cdmp.fit(cdmp.Demonstration(t, P), n_basis=15)
    pl = Planner(m, cdmp.Limits(linear_velocity=0.15, linear_acceleration=1.0), dt=0.002)
    pl.reset(P[0])
    g = P[-1] + rng.uniform(-0.05, 0.05, 3)
    refs = [pl.step(g) for _ in range(int(12 / 0.002))]
    V = arrays(refs, "velocity")
    assert refs[0].orientation is None and refs[0].angular_velocity is None
    assert np.linalg.norm(V, axis=1).max() <= 0.15 * (1 + REL)
    assert (np.linalg.norm(np.diff(V, axis=0), axis=1) / 0.002).max() <= 1.0 * (1 + REL)
    assert pl.filter_steps > 0
    assert np.linalg.norm(refs[-1].position - g) <= POS_TOL
    with pytest.raises(InvalidInputError):
        pl.step(g, [1.0, 0, 0, 0])


def test_divergence_is_reported_not_propagated(models):
    m = models["pouring"]
    # dt far beyond RK4's stability limit for alpha_z / tau at this time scale
    pl = Planner(m, cdmp.Limits(linear_velocity=V_MAX), dt=0.5, time_scale=0.3)
    with pytest.raises(InvalidParameterError, match="too large"):
        pl.reset(m.start_position, m.start_orientation)
    # the step's own check: a dt within the nominal limit, but τ driven to its floor (a goal at
    # the start) makes the unfiltered DMP diverge
    pl = Planner(m, None, dt=0.06, time_scale=0.3)
    pl.reset(m.start_position, m.start_orientation)
    with pytest.raises(InvalidInputError, match="diverged"):
        for _ in range(2000):
            r = pl.step(m.start_position, m.start_orientation)
            assert np.isfinite(r.velocity).all()
    with pytest.raises(InvalidParameterError):
        Planner(m, dt="fast")
    with pytest.raises(InvalidParameterError):
        pl.reset(m.start_position, m.start_orientation, time_scale=-1.0)


@pytest.mark.parametrize("seed", range(4))
def test_bounds_hold_under_an_adversarial_goal_stream(models, seed):
    """Goals that jump, move against their stated velocity, turn, go NaN; a noisy measured pose
    with phase stopping; every filter mode with bounds: the bounds hold at every step."""
    rng = np.random.default_rng(100 + seed)
    m = models[TASKS[seed % 3]]
    dt = 0.002
    a_max, al_max = 1.5, 6.0
    limits = cdmp.Limits(linear_velocity=V_MAX, angular_velocity=W_MAX, linear_acceleration=a_max,
                         angular_acceleration=al_max)
    pl = Planner(m, limits, dt=dt, filter=("qp", "temporal")[seed % 2], time_scale=rng.uniform(0.3, 1.0),
                 phase_stopping=bool(seed // 2))
    pl.reset(m.start_position, m.start_orientation)
    g, qg = m.goal_position.copy(), m.goal_orientation.copy()
    V, W = [], []
    ref = None
    for _ in range(2500):
        if rng.random() < 0.01:                       # jump
            g = m.goal_position + rng.uniform(-0.2, 0.2, 3)
            qg = Q.multiply(random_rotation(rng, 0.8), m.goal_orientation)
        gd = rng.uniform(-0.3, 0.3, 3)                # stated velocity, unrelated to the motion
        wg = rng.uniform(-0.5, 0.5, 3)
        g = g + rng.uniform(-0.2, 0.2, 3) * dt
        goal = g if rng.random() > 0.01 else np.array([np.nan, 0.0, 0.0])
        mp = None if ref is None else ref.position + rng.normal(0, 0.003, 3)
        ref = pl.step(goal, qg, gd, wg, measured_position=mp)
        V.append(ref.velocity)
        W.append(ref.angular_velocity)
    V, W = np.array(V), np.array(W)
    assert np.isfinite(V).all() and np.isfinite(W).all()
    assert np.linalg.norm(V, axis=1).max() <= V_MAX * (1 + REL)
    assert np.linalg.norm(W, axis=1).max() <= W_MAX * (1 + REL)
    assert (np.linalg.norm(np.diff(V, axis=0), axis=1) / dt).max() <= a_max * (1 + REL)
    assert (np.linalg.norm(np.diff(W, axis=0), axis=1) / dt).max() <= al_max * (1 + REL)
    assert pl.goal_holds > 0 and pl.filter_steps > 0
