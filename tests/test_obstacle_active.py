"""The closed-form active-set candidates of the obstacle QP (cdmp/online/obstacle_active.py) against
the conic minimiser (IPOPT) and against the cutting-plane path they short-cut.

A candidate is only ever emitted when it is feasible and meets the KKT conditions, which makes it
the strictly convex QP's unique minimiser: so whenever the compiled function reports ``found``,
its point must be IPOPT's answer, whatever (possibly wrong) rows it was given as a guess.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import cdmp
from cdmp.model.compiled import compile_function
from cdmp.online.obstacle_active import active_function
from cdmp.online.obstacle_qp import ABSENT, QP_RADII

from conftest import robotasks_path

#: agreement with IPOPT (tol 1e-14) on the conic problem
IPOPT_TOL = 1e-9


def _ipopt(G, h, t, balls):
    v = ca.SX.sym("v", 3)
    g = [ca.mtimes(ca.DM(G), v) - h] + [(ca.sumsqr(v - c) - r ** 2) / r ** 2 for c, r in balls]
    s = ca.nlpsol("s", "ipopt", {"x": v, "f": ca.sumsqr(v - t) / ca.sumsqr(t - balls[1][0]), "g": ca.vertcat(*g)},
                  {"ipopt.print_level": 0, "print_time": 0, "ipopt.tol": 1e-14, "ipopt.bound_relax_factor": 0.0,
                   "ipopt.constr_viol_tol": 1e-15, "ipopt.sb": "yes"})
    sol = s(x0=balls[1][0], ubg=0, lbg=-np.inf)
    return np.array(sol["x"]).ravel(), s.stats()["success"]


@pytest.mark.parametrize("jerk", [False, True])
def test_found_candidates_are_the_conic_minimiser(jerk):
    """Random instances (1-8 unit rows, the velocity, acceleration and optionally the jerk ball)
    with random guesses, right or wrong: every candidate reported found is feasible and is
    IPOPT's minimiser to 1e-9; the guess of the true active rows finds most instances."""
    rng = np.random.default_rng(11 + jerk)
    m = 8
    fn = compile_function(active_function(m, jerk=jerk))
    vmax, r2 = 0.25, 0.004
    r3 = 0.0015 if jerk else ABSENT
    r = QP_RADII.pack(v_max=vmax, a_max_dt=r2, j_max_dt2=r3, escape=0.0)
    found = n = 0
    worst = 0.0
    for _ in range(150):
        k = int(rng.integers(1, m + 1))
        prev = rng.normal(size=3)
        prev *= rng.uniform(0.0, vmax) / np.linalg.norm(prev)
        dprev = rng.normal(size=3) * (0.5 * r3 if jerk else 0.0)
        N = rng.normal(size=(m, 3))
        N /= np.linalg.norm(N, axis=1, keepdims=True)
        h = N @ prev + rng.uniform(-0.5, 1.0, m) * r2      # rows near the previous velocity
        h[k:] = 1e6                                          # padding rows, far away
        t = prev + rng.normal(size=3) * 0.02
        balls = [(np.zeros(3), vmax), (prev, r2)] + ([(prev + dprev, r3)] if jerk else [])
        ref, ok = _ipopt(N[:k], h[:k], t, balls)
        if not ok:
            continue
        active = np.flatnonzero(N[:k] @ ref >= h[:k] - 1e-9)
        guesses = [np.r_[active[:2], [-1, -1]][:2], rng.integers(-1, k, 2)]
        for guess in guesses:
            out = fn(N.T, h, np.zeros(m), t, prev, dprev, r, prev, np.asarray(guess, float))
            v, f, v_ok = np.ravel(out[4]), bool(out[5]), bool(out[6])
            n += 1
            if not f:
                continue
            found += 1
            worst = max(worst, np.abs(v - ref).max())
            assert (N @ v <= h + 1e-12 * (np.abs(h) + np.abs(N @ v))).all()
            for c, rad in balls:
                assert np.linalg.norm(v - c) <= rad * (1 + 1e-12)
            if not jerk:
                assert v_ok
    assert worst <= IPOPT_TOL, worst
    assert found >= 0.4 * n, (found, n)


def test_two_ball_candidates():
    """Answers on the velocity and the acceleration sphere at once (at full speed, turning), with
    no row and with one row through the circle: found from the right guess, and IPOPT's answer."""
    rng = np.random.default_rng(7)
    m = 4
    fn = compile_function(active_function(m, jerk=False))
    vmax, r2 = 0.25, 0.004
    r = QP_RADII.pack(v_max=vmax, a_max_dt=r2, j_max_dt2=ABSENT, escape=0.0)
    cases = found = 0
    for i in range(150):
        u = rng.normal(size=3)
        prev = u / np.linalg.norm(u) * vmax * rng.uniform(0.995, 1.0)
        side = np.cross(prev, rng.normal(size=3))
        t = prev * rng.uniform(1.05, 1.3) + side / np.linalg.norm(side) * rng.uniform(0.002, 0.02)
        N = rng.normal(size=(m, 3))
        N /= np.linalg.norm(N, axis=1, keepdims=True)
        h = np.full(m, 1e6)
        if i % 2:                                 # one row through the middle of the step's options
            h[0] = N[0] @ (prev + 0.3 * r2 * rng.normal(size=3))
        balls = [(np.zeros(3), vmax), (prev, r2)]
        ref, ok = _ipopt(N, h, t, balls)
        on = [np.linalg.norm(ref - c) >= rad * (1 - 1e-9) for c, rad in balls]
        if not (ok and all(on)):
            continue
        cases += 1
        active = np.flatnonzero(N @ ref >= h - 1e-9)
        guess = np.r_[active[:2], [-1, -1]][:2].astype(float)
        out = fn(N.T, h, np.zeros(m), t, prev, np.zeros(3), r, prev, guess)
        if bool(out[5]):
            found += 1
            assert np.abs(np.ravel(out[4]) - ref).max() <= IPOPT_TOL
    assert cases >= 10 and found == cases, (cases, found)


@pytest.fixture(scope="module")
def model():
    return cdmp.fit(cdmp.Demonstration.from_robotasks(robotasks_path("openbox"), index=0, duration=4.0), n_basis=10)


def _plan(model, obstacles, limits, active):
    pl = cdmp.Planner(model, limits, dt=0.001, obstacles=obstacles)
    pl.obstacle_filter.active_set = active
    pl.reset(model.start_position, model.start_orientation)
    P = np.array([pl.step(model.goal_position, model.goal_orientation).position for _ in range(4500)])
    return P, pl.obstacle_filter


def _scene(model, kind):
    rng = np.random.default_rng({"spheres": 1, "floor": 2, "jerk": 3}[kind])
    path = model.rollout(dt=0.001).position
    n = len(path)
    obs = [cdmp.Sphere(path[int((0.2 + 0.6 * j / 7) * n)] + rng.normal(size=3) * 0.003, 0.01) for j in range(8)]
    if kind == "floor":
        lo = path[:, 2].min()                                  # cuts through the path, below start and goal
        obs = obs[::2] + [cdmp.HalfSpace([0, 0, -1], -(lo + 0.4 * (min(model.start_position[2],
                                                                            model.goal_position[2]) - lo)))]
    return obs, cdmp.Limits(0.25, 1.0, 2.0, linear_jerk=200.0 if kind == "jerk" else None)


@pytest.mark.parametrize("kind", ["spheres", "floor"])
def test_same_poses_as_the_cutting_plane_path(model, kind):
    """Seeded scenes on openbox's path: the emitted positions with the candidates agree with the
    cutting-plane path's to 1e-8 m over the whole motion (the cut rounds stop at 1e-10 relative
    on the balls or after 8 rounds, then the exact step pulls back: they are the less exact of
    the two), and most QP steps are answered by a candidate."""
    obs, limits = _scene(model, kind)
    P1, f1 = _plan(model, obs, limits, True)
    P0, f0 = _plan(model, obs, limits, False)
    assert f0.qp_steps > 100 and f1.active_steps >= 0.8 * f1.qp_steps, (f1.active_steps, f1.qp_steps)
    assert f1.infeasible_steps == f0.infeasible_steps == 0
    assert np.abs(P1 - P0).max() <= 1e-8
    for o in obs:
        assert o.clearance(P1).min() >= -1e-9 * getattr(o, "radius", 1.0)


def test_lockstep_with_a_jerk_bound(model):
    """With a jerk bound the braking stage's bisections make whole trajectories incomparable
    (a 1e-11 difference flips a bisection and grows), so the two QP stages are compared from the
    same data at every QP step: a candidate that passes the exact check is the cutting-plane
    path's answer to 1e-7 m/s (the cut path's own accuracy)."""
    obs, limits = _scene(model, "jerk")
    pl = cdmp.Planner(model, limits, dt=0.001, obstacles=obs)
    f = pl.obstacle_filter
    pl.reset(model.start_position, model.start_orientation)
    call_act, diffs = f._call_act, []

    def act():                          # the candidate, then the cut path from the same QP data
        call_act()
        if f._found[0] != 0.0 and f._vc_ok[0] != 0.0:
            f.active_set = False
            w, _ = f._filtered(f._v0.copy())
            f.active_set = True
            diffs.append(np.abs(w - f._vc).max())
    f._call_act = act
    P = np.array([pl.step(model.goal_position, model.goal_orientation).position for _ in range(4500)])
    assert len(diffs) > 100 and max(diffs) <= 1e-7, (len(diffs), max(diffs))
    assert f.infeasible_steps == 0
    for o in obs:
        assert o.clearance(P).min() >= -1e-9 * o.radius


def test_clearance_at_matches_the_numpy_geometry_and_leaves_the_step_buffers():
    """``ObstacleSet.clearance_at`` (the compiled barrier call into its own buffers, used for
    "is the goal inside a shape") equals the NumPy geometry of every shape kind, moving shapes
    included, and does not touch the step's G, h, clr."""
    from cdmp.online.obstacle_brake import points_clearance
    from cdmp.online.obstacles import ObstacleSet
    rng = np.random.default_rng(5)
    shapes = [cdmp.Sphere([0.1, 0.0, 0.2], 0.05, velocity=[0.01, 0, 0], margin=0.002),
              cdmp.Capsule([0.0, 0.1, 0.1], [0.1, 0.2, 0.1], 0.03),
              cdmp.Box([-0.1, -0.1, 0.0], [0.0, 0.0, 0.1], margin=0.001),
              cdmp.Box([-0.5, -0.5, -0.5], [0.5, 0.5, 0.5], keep="in", margin=0.01),
              cdmp.HalfSpace([0, 0, -1], 0.05)]
    S = ObstacleSet(shapes)
    for _ in range(5):
        S.advance(0.1)
    S.evaluate(np.zeros(3), np.zeros(3), 0.1)
    G, h, clr = S.G.copy(), S.h.copy(), S.clr.copy()
    P = rng.uniform(-0.3, 0.3, size=(200, 3))
    ref = points_clearance(S.current(), P)
    got = np.array([S.clearance_at(p) for p in P])
    padded = np.array([S.clearance_at(p, padded=True) for p in P])
    # inside a keep-out box the barrier row measures 0 (the NumPy geometry: minus the depth)
    inside = ref < 0
    assert np.allclose(got[~inside], ref[~inside], atol=1e-14, rtol=0) and (got[inside] <= 0).all()
    assert (padded == got).all()
    assert (S.G == G).all() and (S.h == h).all() and (S.clr == clr).all()
