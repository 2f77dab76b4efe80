"""The executed-reference contract of :class:`cdmp.Planner` (issue #13), checked on what leaves
the planner: the emitted poses.

For every step k: ``p[k+1] = p[k] + dt v[k]`` and ``q[k+1] = exp(dt w[k] / 2) q[k]`` (the
rotation by ``dt w[k]``, world frame), so velocity, acceleration and jerk bounds are bounds on
the first, second and third differences of the poses, from the first step (at rest before it).
Real demonstrations from $CDMP_DATA/robotasks9.
"""

from __future__ import annotations

import numpy as np
import pytest

import cdmp
from cdmp import quaternion as Q
from cdmp.online.filter import project_two_balls
from cdmp.online.planner import SIGMA_MAX, Planner

from conftest import pose_differences, random_direction, robotasks_path

TASKS = ("openbox", "pouring", "bottle2shelf")
EPS = np.finfo(float).eps


@pytest.fixture(scope="module")
def models():
    return {(t, n): cdmp.fit(cdmp.Demonstration.from_robotasks(robotasks_path(t), index=0), n_basis=n)
            for t in TASKS for n in (10, 50)}


# --------------------------------------------------------------------------- checking the poses
def rounding(P, dt, order):
    """Rounding allowance of an order-``order`` difference of positions near ``|P|``."""
    return 4.0 * 2 ** order * EPS * max(1.0, np.abs(P).max()) / dt ** order


def check_contract(refs, dt, limits, v0=None):
    """The contract to 1e-12 relative of ``v_max dt``, the hemisphere, and every bound on the
    poses' first, second and third differences (first step included)."""
    P = np.array([r.position for r in refs])
    V = np.array([r.velocity for r in refs])
    vscale = (limits.linear_velocity or max(1.0, np.abs(V).max())) * dt
    gap = np.linalg.norm(P[1:] - (P[:-1] + dt * V[:-1]), axis=1)
    assert gap.max() <= 1e-12 * vscale + 2 * EPS * np.abs(P).max(), gap.max()
    Qs = None
    if refs[0].orientation is not None:
        Qs = np.array([r.orientation for r in refs])
        W = np.array([r.angular_velocity for r in refs])
        pred = Q.multiply(Q.from_rotation_vector(dt * W[:-1]), Qs[:-1])
        ang = Q.angle_between(Qs[1:], pred)
        wscale = (limits.angular_velocity or max(1.0, np.abs(W).max())) * dt
        assert ang.max() <= 1e-12 * wscale + 1e-14, ang.max()
        assert np.min(np.sum(Qs[1:] * Qs[:-1], axis=1)) >= 0.0           # the hemisphere is kept
    diffs = pose_differences(P, Qs, dt, v0)
    names = {"linear": ("linear_velocity", "linear_acceleration", "linear_jerk"),
             "angular": ("angular_velocity", "angular_acceleration", "angular_jerk")}
    worst = {}
    for part, series in diffs.items():
        for order, (name, s) in enumerate(zip(names[part], series), start=1):
            bound = getattr(limits, name)
            peak = np.linalg.norm(s, axis=1).max()
            worst[name] = peak
            if bound is not None:
                slack = rounding(P, dt, order) * (1.0 if part == "linear" else 4.0)
                assert peak <= bound * (1 + 1e-9) + slack, (name, peak, bound)
    return worst


# --------------------------------------------------------------------------- goal streams
def goal_stream(m, kind, n, dt, rng):
    """``n`` goal inputs ``(position, orientation, velocity, angular_velocity)`` of one kind:
    still, moving (then stopping), jumping, outliers (huge and non-finite) or sign flips."""
    g = m.goal_position + random_direction(rng) * rng.uniform(0.0, 0.15)
    qg = Q.multiply(Q.from_rotation_vector(random_direction(rng) * rng.uniform(0, 0.6)), m.goal_orientation)
    gd, wg = np.zeros(3), np.zeros(3)
    if kind == "moving":
        gd, wg = random_direction(rng) * rng.uniform(0.01, 0.2), random_direction(rng) * rng.uniform(0, 0.5)
    stop = rng.integers(n // 4, n) if kind == "moving" else n
    out = []
    for k in range(n):
        moving = k < stop
        t = min(k, stop) * dt
        p = g + gd * t
        q = Q.multiply(Q.from_rotation_vector(wg * t), qg)
        v, w = (gd, wg) if moving else (np.zeros(3), np.zeros(3))
        if kind == "jumping" and k % 97 == 50:
            g = g + random_direction(rng) * 0.1
            qg = Q.multiply(Q.from_rotation_vector(random_direction(rng) * 0.5), qg)
        if kind == "outliers" and k % 131 in (60, 61, 62, 63, 64, 65):
            p = np.array([1e16, 0, 0]) if k % 2 else np.array([3.4e38, -1e300, np.nan])
        if kind == "flips" and k % 2:
            q = -q
        out.append((p, q, v, w))
    return out


# --------------------------------------------------------------------------- 1. the contract
def trial(models, seed):
    rng = np.random.default_rng(seed)
    task, n_basis = TASKS[seed % 3], (10, 50)[(seed // 3) % 2]
    m = models[(task, n_basis)]
    filt = ("qp", "temporal")[(seed // 6) % 2]
    dt = float(10 ** rng.uniform(-4, -2))
    kappa = float(rng.uniform(0.3, 2.0))
    acc = rng.random() < 0.75
    jerk = acc and rng.random() < 0.5
    limits = cdmp.Limits(linear_velocity=rng.uniform(0.05, 0.3), angular_velocity=rng.uniform(0.3, 1.5),
                         linear_acceleration=rng.uniform(0.2, 2.0) if acc else None,
                         angular_acceleration=rng.uniform(1.0, 8.0) if acc else None,
                         linear_jerk=rng.uniform(2.0, 50.0) if jerk else None,
                         angular_jerk=rng.uniform(10.0, 200.0) if jerk else None)
    kind = ("still", "moving", "jumping", "outliers", "flips")[seed % 5]
    pl = Planner(m, limits, dt=dt, filter=filt, time_scale=kappa)
    pl.reset(m.start_position, m.start_orientation)
    n = 600
    refs = [pl.step(p, q, v, w) for p, q, v, w in goal_stream(m, kind, n, dt, rng)]
    check_contract(refs, dt, limits)
    tau_ref = kappa * m.tau_d
    taus = np.array([r.tau for r in refs])
    assert taus.min() > 0 and taus.max() <= tau_ref * m.params.tau_max_ratio * SIGMA_MAX * (1 + 1e-9)
    assert all(0.0 <= r.phase <= 1.0 for r in refs)


@pytest.mark.parametrize("block", range(12))
def test_contract_and_bounds_on_the_emitted_poses(models, block):
    """120 seeded trials (10 per block): openbox / pouring / bottle2shelf, N 10 and 50, both
    filters, dt 1e-4 to 1e-2, time scales 0.3-2, still, moving, jumping, outlier and
    sign-flipping goals, with and without acceleration and jerk bounds."""
    for seed in range(block * 10, block * 10 + 10):
        trial(models, seed)


def test_no_limit_reproduces_the_rollout_poses(models):
    """Without active limits the executed poses are the rollout's (to rounding) and keep
    converging with it (the executed reference is within O(dt²) of the unconstrained one)."""
    m = models[("pouring", 50)]
    for dt in (1e-3, 4e-3):
        traj = m.rollout(duration=25.0, dt=dt, time_scale=0.8)
        pl = Planner(m, None, dt=dt, time_scale=0.8)
        pl.reset(m.start_position, m.start_orientation)
        refs = [pl.step(m.goal_position, m.goal_orientation) for _ in traj.t]
        P = np.array([r.position for r in refs])
        np.testing.assert_allclose(P, traj.position, rtol=0, atol=1e-12)
        assert np.linalg.norm(P[-1] - m.goal_position) < 1e-3


# --------------------------------------------------------------------------- 2./3. temporal mode
def polyline_distance(points, line, k=8):
    """Distance of each point to the polyline ``line``: the nearest of the segments that touch
    the ``k`` nearest vertices (scipy's KD-tree). Never below the exact distance (every candidate
    is a real segment), equal to it on these densely sampled paths (checked against the brute force
    in test_polyline_distance_is_the_brute_force)."""
    from scipy.spatial import cKDTree
    line = np.asarray(line, float)
    k = min(k, len(line))
    _, idx = cKDTree(line).query(points, k=k)
    idx = np.asarray(idx).reshape(len(points), k)
    out = np.full(len(points), np.inf)
    for lo in (idx - 1, idx):                       # the segments before and after each vertex
        lo = np.clip(lo, 0, len(line) - 2)
        a, b = line[lo], line[lo + 1]
        ab = b - a
        t = np.clip(np.sum((points[:, None, :] - a) * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-300),
                    0.0, 1.0)
        d = np.linalg.norm(points[:, None, :] - (a + t[..., None] * ab), axis=-1).min(axis=1)
        out = np.minimum(out, d)
    return out


def test_polyline_distance_is_the_brute_force():
    rng = np.random.default_rng(5)
    s = np.linspace(0.0, 1.0, 3001)[:, None]
    line = np.hstack([np.cos(6 * s), np.sin(4 * s), s]) * 0.2          # a dense curved path
    pts = line[rng.integers(0, len(line), 500)] + rng.normal(scale=0.01, size=(500, 3))
    a, b = line[:-1], line[1:]
    t = np.clip(np.sum((pts[:, None] - a) * (b - a), -1) / np.sum((b - a) ** 2, -1), 0, 1)
    brute = np.linalg.norm(pts[:, None] - (a + t[..., None] * (b - a)), axis=-1).min(axis=1)
    np.testing.assert_allclose(polyline_distance(pts, line), brute, rtol=0, atol=1e-15)


#: Issue #13: within 1 mm of the unconstrained path. Measured with the look-ahead
#: (cdmp.online.look_ahead): 0.000 mm on all three (2.6-6.3 mm with the per-step choice alone,
#: look_ahead=False, which test_look_ahead.py::test_the_plan_keeps_the_path_where_the_per_step_choice_leaves_it
#: keeps measured).
TEMPORAL_PATH_TOL = 1e-3
#: ... and its orientation, compared with the unconstrained rollout's at the same phase (rad;
#: measured with the look-ahead 0.7-1.8 µrad, without it 28-60 mrad)
TEMPORAL_ANGLE_TOL = 1e-3


def same_phase_deviation(refs, free):
    """Largest position (m) and orientation (rad) distance of the emitted poses from the
    unconstrained rollout ``free`` at the same DMP phase (where the phase is within its range)."""
    x = np.array([r.phase for r in refs])
    ok = x > free.phase[-1]
    xf = free.phase[::-1]
    Pf = np.column_stack([np.interp(x[ok], xf, free.position[::-1, k]) for k in range(3)])
    Qf = Q.normalize(np.column_stack([np.interp(x[ok], xf, free.orientation[::-1, k]) for k in range(4)]))
    P = np.array([r.position for r in refs])[ok]
    Qe = np.array([r.orientation for r in refs])[ok]
    return np.linalg.norm(P - Pf, axis=1).max(), Q.angle_between(Qe, Qf).max()


@pytest.mark.parametrize("task", TASKS)
def test_temporal_keeps_the_path_and_converges(models, task):
    """Replayed twice as fast (time scale 0.5) with v 0.15 m/s, w 1 rad/s, a 0.5 m/s², alpha
    4 rad/s²: the executed path stays near the unconstrained one, every bound holds on the
    poses, and the motion converges to the still goal (<= 1e-4 m, <= 1e-4 rad)."""
    m, dt = models[(task, 50)], 1e-3
    free = m.rollout(duration=15.0, dt=dt, time_scale=0.5)
    limits = cdmp.Limits(0.15, 1.0, 0.5, 4.0)
    pl = Planner(m, limits, dt=dt, filter="temporal", time_scale=0.5)
    pl.reset(m.start_position, m.start_orientation)
    refs = [pl.step(m.goal_position, m.goal_orientation) for _ in range(int(30 / dt))]
    check_contract(refs, dt, limits)
    P = np.array([r.position for r in refs])
    assert polyline_distance(P, free.position).max() <= TEMPORAL_PATH_TOL
    dp, da = same_phase_deviation(refs, free)              # the orientation kept along the path too
    assert dp <= TEMPORAL_PATH_TOL and da <= TEMPORAL_ANGLE_TOL, (dp, da)
    assert np.linalg.norm(P[-1] - m.goal_position) <= 1e-4
    assert Q.angle_between(refs[-1].orientation, m.goal_orientation) <= 1e-4
    assert max(r.time_scaling for r in refs) > 1.2            # it did slow down


def test_temporal_runaway_case_converges():
    """Issue #13's runaway: wineglass demo 2, N = 10, time scale 0.3, a = 1 m/s², alpha = 4
    rad/s², a still goal offset by (0.2, -0.1, 0.1) m and 1.5 rad. Before: 5.5 m from the goal
    after 60 s with sigma pinned at 1e6. Now it converges and sigma stays bounded."""
    demo = cdmp.Demonstration.from_robotasks(robotasks_path("wineglass"), index=2)
    m = cdmp.fit(demo, n_basis=10)
    g = m.goal_position + np.array([0.2, -0.1, 0.1])
    qg = Q.multiply(Q.from_rotation_vector(np.array([0.0, 0.0, 1.5])), m.goal_orientation)
    limits = cdmp.Limits(0.15, 1.0, 1.0, 4.0)
    dt = 1e-3
    pl = Planner(m, limits, dt=dt, filter="temporal", time_scale=0.3)
    pl.reset(m.start_position, m.start_orientation)
    refs = [pl.step(g, qg) for _ in range(int(60 / dt))]
    check_contract(refs, dt, limits)
    assert np.linalg.norm(refs[-1].position - g) <= 1e-4
    assert Q.angle_between(refs[-1].orientation, qg) <= 1e-4
    assert max(r.time_scaling for r in refs) <= 100.0


def test_temporal_lag_returns_to_zero_once_the_goal_stops(models):
    """A goal that moves faster than the limit, then stops: the lag grows, then returns to 0."""
    m, dt = models[("openbox", 10)], 1e-3
    limits = cdmp.Limits(0.1, 1.0, 0.5, 4.0)
    pl = Planner(m, limits, dt=dt, filter="temporal")
    pl.reset(m.start_position, m.start_orientation)
    gd = np.array([0.2, 0.0, 0.0])
    refs = []
    for k in range(int(40 / dt)):
        t = min(k * dt, 2.0)
        refs.append(pl.step(m.goal_position + gd * t, m.goal_orientation, gd if k * dt < 2.0 else None))
    check_contract(refs, dt, limits)
    lag = np.array([r.lag for r in refs])
    assert lag[int(2.0 / dt)] > 0.05
    assert lag[-1] <= 1e-4


# --------------------------------------------------------------------------- robustness
def test_outlier_goal_cannot_teleport_the_pose(models):
    """A finite outlier ([1e16, 0, 0] for 6 steps) and a 3.4e38 glitch: the pose moves at most
    v_max dt per step (before: 0.39 m in one step, and 5 m off after 60 s), then converges."""
    m, dt = models[("pouring", 10)], 1e-3
    limits = cdmp.Limits(0.2, 1.0, 1.0, 5.0)
    for outlier in (np.array([1e16, 0.0, 0.0]), np.array([3.4e38, 0.0, 0.0])):
        pl = Planner(m, limits, dt=dt)
        pl.reset(m.start_position, m.start_orientation)
        refs = []
        for k in range(int(30 / dt)):
            g = outlier if 1000 <= k < 1006 else m.goal_position
            refs.append(pl.step(g, m.goal_orientation))
        check_contract(refs, dt, limits)
        P = np.array([r.position for r in refs])
        assert np.linalg.norm(np.diff(P, axis=0), axis=1).max() <= 0.2 * dt * (1 + 1e-9)
        assert np.linalg.norm(P[-1] - m.goal_position) <= 1e-4
        assert all(r.tau <= m.tau_d * m.params.tau_max_ratio * (1 + 1e-9) for r in refs)


def test_goal_sign_flips_keep_the_hemisphere_and_the_motion(models):
    m, dt = models[("bottle2shelf", 10)], 2e-3
    runs = []
    for flip in (False, True):
        pl = Planner(m, cdmp.Limits(0.2, 1.0), dt=dt)
        pl.reset(m.start_position, m.start_orientation)
        q = m.goal_orientation
        refs = [pl.step(m.goal_position, -q if flip and k % 2 else q) for k in range(3000)]
        Qs = np.array([r.orientation for r in refs])
        assert np.min(np.sum(Qs[1:] * Qs[:-1], axis=1)) >= 0.0
        runs.append(Qs)
    np.testing.assert_allclose(runs[1], runs[0], rtol=0, atol=1e-12)


def test_wrong_goal_velocity_is_not_trusted(models):
    """A stated goal velocity of 10 m/s toward the start, the goal still: before, τ went
    negative and the phase above 1. Now the velocity is detected and not trusted."""
    m, dt = models[("openbox", 10)], 1e-3
    toward_start = 10.0 * (m.start_position - m.goal_position) / np.linalg.norm(m.start_position - m.goal_position)
    pl = Planner(m, cdmp.Limits(0.25, 1.0), dt=dt)
    pl.reset(m.start_position, m.start_orientation)
    refs = [pl.step(m.goal_position, m.goal_orientation, toward_start) for _ in range(int(15 / dt))]
    taus = np.array([r.tau for r in refs])
    assert taus.min() >= m.tau_d * m.params.tau_min_ratio * (1 - 1e-9)
    assert taus.max() <= m.tau_d * m.params.tau_max_ratio * (1 + 1e-9)
    assert all(0.0 <= r.phase <= 1.0 for r in refs)
    assert pl.goal_velocity_distrusted >= len(refs) - 1
    assert np.linalg.norm(refs[-1].position - m.goal_position) <= 1e-3
    # a correct statement is trusted: the moving goal of the parity tests is never distrusted
    pl.reset(m.start_position, m.start_orientation)
    gd = np.array([0.02, 0.0, 0.01])
    for k in range(2000):
        pl.step(m.goal_position + gd * k * dt, m.goal_orientation, gd)
    assert pl.goal_velocity_distrusted == 0


def test_two_ball_projection_at_tiny_a_max_dt():
    """The acceleration ball ``a_max dt`` tiny next to the velocity ball (a = 0.1 m/s² at
    dt = 1e-4 and smaller): the projection holds both balls to 1e-9 relative (before: 5e-2)."""
    rng = np.random.default_rng(7)
    # (1e-9 relative needs r2 >= ~1e-6 |c|: the centre itself is only known to one rounding)
    for r2 in (1e-4, 1e-5, 1e-6):
        for _ in range(300):
            r1 = rng.uniform(0.05, 1.0)
            c = random_direction(rng) * r1 * (1.0 - rng.uniform(0, 2) * r2 / r1)   # on or near the sphere
            v = c + random_direction(rng) * rng.uniform(0, 10) * r2 + random_direction(rng) * rng.uniform(0, 1)
            p = project_two_balls(v, r1, c, r2)
            assert np.linalg.norm(p) <= r1 * (1 + 1e-15)
            assert np.linalg.norm(p - c) <= r2 * (1 + 1e-9), (r2, np.linalg.norm(p - c) / r2 - 1)


def test_planner_at_tiny_a_max_dt(models):
    """a = 0.1 m/s², dt = 1e-4: every step's velocity change within a dt (before: 6 578 steps
    over by up to 4.2e-8)."""
    m, dt = models[("openbox", 10)], 1e-4
    limits = cdmp.Limits(0.05, 0.5, 0.1, 1.0)
    pl = Planner(m, limits, dt=dt)
    pl.reset(m.start_position, m.start_orientation)
    refs = [pl.step(m.goal_position, m.goal_orientation) for _ in range(20000)]
    V = np.array([r.velocity for r in refs])
    dv = np.linalg.norm(np.diff(np.vstack([np.zeros(3), V]), axis=0), axis=1)
    assert dv.max() <= 0.1 * dt * (1 + 1e-9)
    check_contract(refs, dt, limits)


def test_jerk_bound_feasible_by_induction(models):
    """With a jerk bound the filter brakes the acceleration in time: starting at rest and at a
    start velocity, with goals that jump, every bound holds on the poses and the motion arrives."""
    m, dt = models[("bottle2shelf", 10)], 1e-3
    limits = cdmp.Limits(0.2, 1.0, 1.0, 5.0, 5.0, 40.0)
    rng = np.random.default_rng(3)
    for v0 in (None, np.array([0.05, -0.05, 0.0])):
        pl = Planner(m, limits, dt=dt)
        pl.reset(m.start_position, m.start_orientation, velocity=v0)
        refs, g = [], m.goal_position
        for k in range(15000):
            if k in (1500, 3000):
                g = g + random_direction(rng) * 0.1
            refs.append(pl.step(g, m.goal_orientation))
        check_contract(refs, dt, limits, v0=v0)
        assert all(r.feasible for r in refs)
        assert np.linalg.norm(refs[-1].position - g) <= 1e-3


# --------------------------------------------------------------------------- 5. a Panda's limits
#: libfranka's Cartesian rate limits (velocity, acceleration, jerk), applied to commanded poses
#: by finite differences at 1 kHz.
FRANKA = {"linear": (2.0, 13.0, 6500.0), "angular": (2.5, 25.0, 12500.0)}


def problem_files():
    import glob
    import os
    root = os.path.join(os.path.dirname(__file__), os.pardir, "problems")
    return sorted(glob.glob(os.path.join(root, "*.toml")))


@pytest.mark.parametrize("source", [None] + problem_files(),
                         ids=lambda s: "builtin" if s is None else s.rsplit("/", 1)[-1])
def test_problems_emit_what_a_panda_accepts(source):
    """The default problem and every file in problems/, solved at dt = 1 ms: the emitted poses'
    first, second and third differences (at rest before the first) within a Franka Panda's
    Cartesian limits, and within the problem's own limits, which state acceleration and jerk."""
    from cdmp.app.plan_stage import planner_planner
    from cdmp.app.problem import builtin_problem, load_problem
    over = ["task.dt=0.001"]
    pr = builtin_problem(None, over) if source is None else load_problem(source, over)
    limits = pr.make_limits()
    assert limits.linear_acceleration is not None and limits.linear_jerk is not None
    model = cdmp.fit(pr.load_demonstration(), **pr.dmp_params())
    if model.has_orientation:
        assert limits.angular_acceleration is not None and limits.angular_jerk is not None
    tr = planner_planner(model, pr, limits)
    diffs = pose_differences(tr.position, tr.orientation, 0.001)
    for part, series in diffs.items():
        for order, (s, lim) in enumerate(zip(series, FRANKA[part]), start=1):
            assert np.linalg.norm(s, axis=1).max() <= lim, (part, order)
    names = ("velocity", "acceleration", "jerk")
    for part, series in diffs.items():
        for order, (s, nm) in enumerate(zip(series, names), start=1):
            bound = getattr(limits, f"{part}_{nm}")
            if bound is not None:
                slack = rounding(tr.position, 0.001, order) * (1.0 if part == "linear" else 4.0)
                assert np.linalg.norm(s, axis=1).max() <= bound * (1 + 1e-9) + slack, (part, nm)
