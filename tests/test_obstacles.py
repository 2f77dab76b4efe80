"""Keep-out / keep-in constraints in the planner's safety filter (issue #17, docs/obstacles.md).

Real demonstrations from $CDMP_DATA/robotasks9 (openbox, pouring, bottle2shelf). Every check
reads the emitted positions and measures the clearances with its own geometry (not the
planner's): the emitted poses never enter an obstacle, every Limits bound holds on their finite
differences, and the goal is reached unless the point is reported blocked.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import cdmp
from cdmp.online.obstacle_filter import ObstacleFilter, QPBackend, barrier_horizon
from cdmp.online.obstacle_qp import ABSENT, QP_RADII, segment_function

from conftest import robotasks_path

TASKS = ("openbox", "pouring", "bottle2shelf")
DT = 0.002
#: relative tolerance of the clearance and limit checks (rounding only)
REL = 1e-9
EXTRA = 3.0          # s run beyond the demonstration's duration (settling, waiting for obstacles)


@pytest.fixture(scope="module")
def models():
    return {t: cdmp.fit(cdmp.Demonstration.from_robotasks(robotasks_path(t), index=0, duration=4.0), n_basis=10)
            for t in TASKS}


# ----------------------------------------------------------------------------- independent geometry
def clearance(shape, p, t):
    """Clearance (m) of the points ``p`` (N, 3) from ``shape`` moved to the times ``t`` (N,)."""
    u = shape.velocity[None, :] * t[:, None]
    if isinstance(shape, (cdmp.Sphere, cdmp.Capsule)):
        a = (shape.center if isinstance(shape, cdmp.Sphere) else shape.a) + u
        b = (shape.center if isinstance(shape, cdmp.Sphere) else shape.b) + u
        ab = b - a
        s = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1)
        return np.linalg.norm(p - a - s[:, None] * ab, axis=1) - shape.radius - shape.margin
    if isinstance(shape, cdmp.Box):
        lo, hi = shape.lower + u, shape.upper + u
        if shape.keep == "out":
            return np.linalg.norm(p - np.clip(p, lo, hi), axis=1) - shape.margin
        return np.minimum((p - lo).min(1), (hi - p).min(1)) - shape.margin
    off = shape.offset + u @ shape.normal
    return off - p @ shape.normal - shape.margin


def size(shape):
    return getattr(shape, "radius", 1.0)


def run(model, obstacles, limits, duration, dt=DT, **kw):
    pl = cdmp.Planner(model, limits, dt=dt, obstacles=obstacles, **kw)
    pl.reset(model.start_position, model.start_orientation)
    n = int(round(duration / dt))
    P = np.empty((n, 3))
    blocked = np.zeros(n, bool)
    feasible = np.ones(n, bool)
    for k in range(n):
        r = pl.step(model.goal_position, model.goal_orientation)
        P[k], blocked[k], feasible[k] = r.position, r.blocked, r.feasible
    return P, blocked, feasible, pl


def check_limits(P, limits, dt):
    """Every bound on the emitted positions' finite differences (at rest before the first)."""
    Pz = np.vstack([P[:1], P[:1], P])
    V = np.diff(Pz, axis=0) / dt
    A = np.diff(V, axis=0) / dt
    rnd = 4 * np.finfo(float).eps * np.abs(P).max()
    assert np.linalg.norm(V, axis=1).max() <= limits.linear_velocity * (1 + REL) + rnd / dt
    if limits.linear_acceleration is not None:
        assert np.linalg.norm(A, axis=1).max() <= limits.linear_acceleration * (1 + REL) + 4 * rnd / dt ** 2
    if limits.linear_jerk is not None:
        J = np.diff(A, axis=0) / dt
        return int(np.count_nonzero(np.linalg.norm(J, axis=1) > limits.linear_jerk * (1 + REL) + 8 * rnd / dt ** 3))
    return 0


# ----------------------------------------------------------------------------- scenarios
def scenario(model, rng, kind):
    """Shapes of one seeded trial, placed on the unconstrained path (at 30-70 % of it)."""
    tr = model.rollout(dt=DT)
    P, t = tr.position, tr.t
    k = int(rng.uniform(0.3, 0.7) * len(P))
    c, tc = P[k], t[k]
    p0, g = model.start_position, model.goal_position
    room = min(np.linalg.norm(c - p0), np.linalg.norm(c - g))
    rad = float(np.clip(rng.uniform(0.01, 0.04), 0.005, 0.6 * room))
    off = rng.normal(size=3) * 0.3 * rad
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    if kind == "sphere":
        return [cdmp.Sphere(c + off, rad, margin=rng.uniform(0, 0.005))]
    if kind == "capsule":
        return [cdmp.Capsule(c + off - 0.1 * d, c + off + 0.1 * d, rad)]
    if kind == "moving":
        speed = rng.uniform(0.02, 0.08)
        r = min(rad, 0.03)
        return [cdmp.Sphere(c - speed * tc * d, r, velocity=speed * d)]
    if kind == "floor":
        lo = P[:, 2].min()
        z = lo + rng.uniform(0.2, 0.6) * (min(p0[2], g[2]) - lo)          # cuts through the path
        return [cdmp.HalfSpace([0, 0, -1], -z)]
    if kind == "workspace":
        lo, hi = P.min(0), P.max(0)
        ax = int(rng.integers(3))
        lo2, hi2 = lo - 0.05, hi + 0.05
        mid = max(p0[ax], g[ax])
        hi2[ax] = mid + 0.005 + rng.uniform(0.3, 0.7) * (hi[ax] - mid) if hi[ax] > mid + 0.01 else hi2[ax]
        return [cdmp.Box(lo2, hi2, keep="in", margin=0.002)]
    if kind == "box":
        h = rad * np.array([1.0, 0.7, 1.3])
        return [cdmp.Box(c + off - h, c + off + h)]
    # "many": eight shapes at once
    out = []
    for j in range(8):
        kk = int((0.2 + 0.6 * j / 7) * len(P))
        out.append(cdmp.Sphere(P[kk] + rng.normal(size=3) * 0.005, float(np.clip(0.006 + 0.004 * rng.random(), 0,
                                                                                  0.5 * room))))
    return [o for o in out if min(np.linalg.norm(o.center - p0), np.linalg.norm(o.center - g)) > o.radius + 1e-3]


KINDS = ("sphere", "capsule", "moving", "floor", "workspace", "box", "many")
N_TRIALS = 210
_STATS = {"trials": 0, "blocked": 0, "reached": 0, "qp_steps": 0, "steps": 0, "infeasible_steps": 0}


@pytest.mark.parametrize("seed", range(0, N_TRIALS, 10))
def test_seeded_trials(models, seed):
    """210 seeded trials (21 cases x 10): no emitted pose inside any shape, every bound on the
    emitted samples, and the goal reached unless blocked (the blocked rate is printed)."""
    for s in range(seed, seed + 10):
        rng = np.random.default_rng(s)
        task = TASKS[s % 3]
        kind = KINDS[(s // 3) % len(KINDS)]
        model = models[task]
        limits = cdmp.Limits(linear_velocity=rng.uniform(0.15, 0.3), angular_velocity=1.0,
                             linear_acceleration=rng.uniform(1.0, 3.0))
        obs = scenario(model, rng, kind)
        P, blocked, feasible, pl = run(model, obs, limits, model.tau_d + EXTRA)
        t = np.arange(1, len(P) + 1) * DT      # the emitted pose k + 1 (the first step emits the start)
        t = np.concatenate([[0.0], t[:-1]])
        for o in obs:
            c = clearance(o, P, t)
            assert c.min() >= -REL * size(o), (s, task, kind, o, c.min())
        check_limits(P, limits, DT)
        assert np.isfinite(P).all()
        if kind == "moving":             # no guarantee of feasibility for moving shapes: counted
            _STATS["infeasible_steps"] += int(np.count_nonzero(~feasible))
        else:
            assert feasible.all(), (s, kind)
        g = model.goal_position
        goal_free = all(clearance(o, g[None], np.array([len(P) * DT]))[0] > 0 for o in obs)
        _STATS["trials"] += 1
        _STATS["qp_steps"] += pl.obstacle_filter.qp_steps
        _STATS["steps"] += len(P)
        if blocked[-1] or not goal_free:
            _STATS["blocked"] += 1
            continue
        err = np.linalg.norm(P[-1] - g)
        assert err <= 2e-3, (s, task, kind, err)
        _STATS["reached"] += 1
    if seed == N_TRIALS - 10:
        print(f"\nobstacle trials: {_STATS}")


@pytest.mark.parametrize("jerk", [50.0, 10.0])
def test_jerk_bounded_trials(models, jerk):
    """With a jerk bound as well (static shapes): keep-out and every bound, the jerk bound included,
    hold exactly on the emitted positions -- the braking-distance condition keeps a jerk-feasible
    step available (cdmp.online.obstacle_brake) -- and the goal is reached unless blocked."""
    braked = reached = held = 0
    kinds = ("sphere", "floor", "capsule", "box", "sphere", "floor")
    for s in range(len(kinds)):
        rng = np.random.default_rng(1000 + s)
        model = models[TASKS[s % 3]]
        limits = cdmp.Limits(linear_velocity=0.2, angular_velocity=1.0, linear_acceleration=2.0, linear_jerk=jerk)
        obs = scenario(model, rng, kinds[s])
        P, blocked, feasible, pl = run(model, obs, limits, model.tau_d + EXTRA)
        for o in obs:
            assert clearance(o, P, np.zeros(len(P))).min() >= -REL * size(o), (s, kinds[s])
        assert check_limits(P, limits, DT) == 0, (s, kinds[s])
        assert feasible.all() and pl.obstacle_filter.relaxed_steps == 0 and pl.obstacle_filter.infeasible_steps == 0, \
            (s, kinds[s], int((~feasible).sum()), pl.obstacle_filter.relaxed_steps, pl.obstacle_filter.infeasible_steps)
        braked += pl.obstacle_filter.braked_steps
        g = model.goal_position
        if np.linalg.norm(P[-1] - g) <= 2e-3:
            reached += 1
        elif blocked.any():         # held at a shape for a while (it may get out later, more slowly)
            held += 1
        else:
            assert not all(clearance(o, g[None], np.zeros(1))[0] > 0 for o in obs), (s, kinds[s])
    assert braked > 0 and reached >= len(kinds) // 2       # the braking distance did act; most reach
    print(f"\njerk {jerk:g}: {braked} braked steps, {reached} of {len(kinds)} reached, {held} held a while")


def test_blocked_goal_inside_obstacle(models):
    """A goal inside a sphere: the point stops at its surface, never enters, and is reported blocked."""
    model = models["openbox"]
    obs = [cdmp.Sphere(model.goal_position, 0.03)]
    limits = cdmp.Limits(0.25, 1.0, 2.0)
    P, blocked, feasible, pl = run(model, obs, limits, model.tau_d + 1.0)
    assert clearance(obs[0], P, np.zeros(len(P))).min() >= -REL * 0.03
    assert blocked[-1] and pl.obstacle_filter.blocked_steps > 0
    assert feasible.all()


def test_head_on_escape(models):
    """A sphere centred on the straight line to the goal: the tangential term slides around it."""
    model = models["bottle2shelf"]
    tr = model.rollout(dt=DT)
    c = tr.position[len(tr.position) // 2]
    obs = [cdmp.Sphere(c, 0.03)]
    limits = cdmp.Limits(0.25, 1.0, 2.0)
    P, blocked, _, _ = run(model, obs, limits, model.tau_d + EXTRA)
    assert not blocked[-1]
    assert np.linalg.norm(P[-1] - model.goal_position) < 2e-3


def test_set_obstacles_onto_point_reports_infeasible(models):
    """A sphere set onto the point mid-run: never NaN, reported infeasible, the limits kept, and the
    point moves out."""
    model = models["pouring"]
    limits = cdmp.Limits(0.2, 1.0, 2.0)
    pl = cdmp.Planner(model, limits, dt=DT)
    pl.reset(model.start_position, model.start_orientation)
    P = []
    for _ in range(300):
        P.append(pl.step(model.goal_position, model.goal_orientation).position)
    sph = cdmp.Sphere(P[-1] + np.array([0.005, 0, 0]), 0.02)
    pl.set_obstacles([sph])
    infeasible = 0
    for _ in range(600):
        r = pl.step(model.goal_position, model.goal_orientation)
        P.append(r.position)
        infeasible += not r.feasible
    P = np.array(P)
    assert np.isfinite(P).all() and infeasible > 0
    check_limits(P, limits, DT)
    assert clearance(sph, P[-1:], np.zeros(1))[0] >= 0          # it got out


# ----------------------------------------------------------------------------- the QP itself
def random_instance(rng, m=8):
    G = rng.normal(size=(m, 3))
    G /= np.linalg.norm(G, axis=1)[:, None]
    return G, rng.uniform(0.0, 0.1, m), rng.normal(size=3) * 0.3


def test_qp_daqp_matches_proxqp():
    """The polyhedral QP by DAQP's C interface agrees with ProxQP through qpsolvers to 1e-8."""
    rng = np.random.default_rng(7)
    a, b = QPBackend("daqp"), QPBackend("proxqp")
    worst = 0.0
    for _ in range(100):
        G, h, vd = random_instance(rng, int(rng.integers(1, 16)))
        x = a.solve(np.ones(3), -vd, G, h)
        y = b.solve(np.ones(3), -vd, G, h)
        worst = max(worst, np.abs(x - y).max())
    assert worst <= 1e-8, worst


def test_filter_matches_ipopt_on_the_conic_problem():
    """The filter's answer (cutting planes + exact step) is the conic QP's minimiser (IPOPT, 1e-12)
    to 1e-7, and meets every constraint exactly."""
    rng = np.random.default_rng(3)
    v = ca.SX.sym("v", 3)
    worst = 0.0
    for _ in range(40):
        vmax, amax, dt = 0.25, 2.0, 0.002
        f = ObstacleFilter([cdmp.Sphere(rng.normal(size=3) * 0.05 + [0.1, 0, 0], 0.05),
                            cdmp.HalfSpace(rng.normal(size=3), 0.02)], cdmp.Limits(vmax, None, amax), dt,
                           escape=False)
        p = np.zeros(3)
        S = f.set
        if S.clearance(p) <= 0:
            continue
        prev = rng.normal(size=3)
        prev *= rng.uniform(0.0, vmax) / np.linalg.norm(prev)
        G, h, _ = S.constraints(p, f.H)
        if not (G @ (prev * max(0, 1 - amax * dt / np.linalg.norm(prev))) <= h).all():
            continue                                       # keep instances with a feasible anchor
        vd = rng.normal(size=3) * 0.3
        out, changed, feasible = f.step(p, prev, prev, np.zeros(3), lambda vd=vd: vd)
        if not changed:
            continue
        nlp = {"x": v, "f": ca.sumsqr(v - vd),
               "g": ca.vertcat(ca.mtimes(ca.DM(G), v) - h, ca.sumsqr(v) - vmax ** 2,
                               ca.sumsqr(v - prev) - (amax * dt) ** 2)}
        sol = ca.nlpsol("s", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": 0, "ipopt.tol": 1e-14})(
            x0=prev, ubg=0, lbg=-np.inf)
        worst = max(worst, np.abs(np.array(sol["x"]).ravel() - out).max())
        assert feasible and (G @ out <= h + 1e-15).all()
        assert np.linalg.norm(out) <= vmax * (1 + 1e-12) and np.linalg.norm(out - prev) <= amax * dt * (1 + 1e-12)
    assert worst <= 1e-7, worst


def _segment(G, h, va, vq, prev, r, flags=(1.0, 0.0)):
    f = cdmp.model.compiled.compile_function(segment_function(G.shape[0]))
    v, va_ok, vq_ok = f(G.T, h, va, vq, prev, np.zeros(3), r, np.array(flags))
    return np.asarray(v).ravel(), bool(va_ok), bool(vq_ok)


def test_exact_step_at_the_boundary():
    """The exact step: an infeasible answer is pulled back along the segment to the boundary of
    the nearest constraint it crosses (half-space, velocity ball, acceleration ball), from an
    anchor exactly on a boundary too; a feasible answer is kept."""
    r = QP_RADII.pack(v_max=0.25, a_max_dt=0.01, j_max_dt2=ABSENT, escape=0.0)
    G, h = np.array([[1.0, 0.0, 0.0]]), np.array([0.1])
    prev = np.array([0.1, 0.0, 0.0])
    va = np.array([0.1, 0.0, 0.0])                      # on the half-space's boundary
    v, va_ok, vq_ok = _segment(G, h, va, np.array([0.1, 0.005, 0.0]), prev, r)
    assert va_ok and vq_ok and np.allclose(v, [0.1, 0.005, 0.0])
    v, va_ok, vq_ok = _segment(G, h, np.array([0.095, 0, 0]), np.array([0.105, 0.0, 0.0]), prev, r)
    assert va_ok and not vq_ok and v[0] <= 0.1 and v[0] >= 0.1 - 1e-12      # stops on the plane
    v, _, _ = _segment(G, np.array([1.0]), prev, prev + [0, 0.02, 0], prev, r)
    assert np.linalg.norm(v - prev) <= 0.01 * (1 + 1e-12) and np.linalg.norm(v - prev) >= 0.01 * (1 - 1e-9)
    far = np.array([0.0, 0.3, 0.0])
    v, _, _ = _segment(G, np.array([1.0]), np.array([0.0, 0.24, 0.0]), far, np.array([0.0, 0.24, 0.0]), r)
    assert np.linalg.norm(v) <= 0.25 * (1 + 1e-12) and np.linalg.norm(v) >= 0.25 * (1 - 1e-9)
    # an anchor that is not feasible is reported
    _, va_ok, _ = _segment(G, h, np.array([0.2, 0, 0]), np.array([0.2, 0, 0]), prev, r)
    assert not va_ok


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("make, words", [
    (lambda: cdmp.Sphere([0, 0, 0], -0.1), "radius"),
    (lambda: cdmp.Sphere([0, np.nan, 0], 0.1), "center"),
    (lambda: cdmp.Capsule([0, 0, 0], [1, 0], 0.1), "b"),
    (lambda: cdmp.Box([0, 0, 1], [1, 1, 0]), "lower"),
    (lambda: cdmp.Box([0, 0, 0], [1, 1, 1], keep="around"), "keep"),
    (lambda: cdmp.Box([0, 0, 0], [0.1, 1, 1], keep="in", margin=0.06), "margin"),
    (lambda: cdmp.HalfSpace([0, 0, 0], 1.0), "normal"),
    (lambda: cdmp.Sphere([0, 0, 0], 0.1, margin=-1), "margin"),
])
def test_bad_shapes(make, words):
    with pytest.raises(cdmp.InvalidParameterError, match=words):
        make()


def test_bad_planner_input(models):
    model = models["openbox"]
    with pytest.raises(cdmp.InvalidParameterError, match="filter"):
        cdmp.Planner(model, cdmp.Limits(0.2), filter="none", obstacles=[cdmp.Sphere([0, 0, 0], 0.1)])
    with pytest.raises(cdmp.InvalidParameterError, match="linear_velocity"):
        cdmp.Planner(model, cdmp.Limits(linear_acceleration=2.0), obstacles=[cdmp.Sphere([0, 0, 0], 0.1)])
    with pytest.raises(cdmp.InvalidParameterError, match="obstacles"):
        cdmp.Planner(model, cdmp.Limits(0.2), obstacles=[(0, 0, 0)])
    with pytest.raises(cdmp.InvalidParameterError, match="horizon"):
        barrier_horizon(cdmp.Limits(0.25, None, 2.0), 0.001, horizon=0.01)
    pl = cdmp.Planner(model, cdmp.Limits(0.2), obstacles=[cdmp.Sphere(model.start_position, 0.01)])
    with pytest.raises(cdmp.InvalidInputError, match="inside"):
        pl.reset(model.start_position, model.start_orientation)


def test_no_obstacles_is_unchanged(models):
    """An empty obstacle list changes nothing (sample for sample)."""
    model = models["openbox"]
    lim = cdmp.Limits(0.2, 1.0, 2.0)
    a, _, _, _ = run(model, None, lim, 1.0)
    b, _, _, _ = run(model, [], lim, 1.0)
    assert np.array_equal(a, b)


def test_obstacle_set_follows_another_of_the_same_shapes_only():
    """ObstacleSet.follow (a sequence's hand-over at a switch): the motion so far of a set of the
    same shape objects is taken in place; a set of other shapes (even equal ones) is refused and
    nothing changes."""
    from cdmp.online.obstacles import ObstacleSet
    shapes = [cdmp.Sphere([0.3, 0.0, 0.2], 0.02, velocity=[0.0, 0.1, 0.0]), cdmp.HalfSpace([0, 0, -1.0], 0.0)]
    a, b = ObstacleSet(shapes), ObstacleSet(shapes)
    for _ in range(250):
        a.advance(1e-3)
    before = b.data.copy()
    other = ObstacleSet([cdmp.Sphere([0.3, 0.0, 0.2], 0.02, velocity=[0.0, 0.1, 0.0]), shapes[1]])
    assert not other.follow(a) and np.array_equal(other.data, before) and other.elapsed == 0.0
    assert b.follow(a) and np.array_equal(b.data, a.data) and b.elapsed == a.elapsed
    np.testing.assert_allclose(b.current()[0].center, [0.3, 0.025, 0.2], atol=1e-12)
    assert b.clearance_at(np.array([0.3, 0.025, 0.2])) == pytest.approx(-0.02)
