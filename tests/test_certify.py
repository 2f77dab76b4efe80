"""Tests of cdmp.certify: the exact-vertex proof, the searched parts, the filter statements and
the inverse problems (the probe, the inter-sample bound, the certificate file format and input
validation: tests/test_certify_parts.py).

The issue's "must show" items:
1. analytic case: ``test_exact_peak_equals_analytic_and_holds_flips_there``
2. never ``holds`` with a counterexample: ``test_exact_bound_dominates_random_scenarios_at_finer_dt``
   (N_RANDOM seeded scenarios here; the full 10 000 in benchmarks/bench_certify.py) and
   ``test_search_reports_a_violation_whenever_sampling_finds_one``
3. constrained fit certifies: ``cdmp.fit(method="nlp")`` is not on main yet, so
   ``test_lstsq_model_flagged_and_slower_time_scale_certified`` shows the certificate flags the
   lstsq model and certifies the slowed one found by :func:`smallest_certified_time_scale`.
"""

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import cdmp
from cdmp.verification.certify import (
    Certificate,
    certify,
    largest_certified_envelope,
    scaled_envelope,
    smallest_certified_time_scale,
)

from conftest import certify_envelope

REL_ANALYTIC = 1e-6       # item 1: exact peak vs analytic peak
N_RANDOM = 500            # item 2: seeded scenarios at 10x finer dt in this test (~20-30 s)


def _critically_damped_model(duration=30.0):
    """Position-only DMP with zero forcing: e'' + 2 w e' + w^2 e = 0, w = sqrt(az bz)/tau
    (alpha_z = 4 beta_z). From rest at e(0) = d: v(t) = d w^2 t exp(-w t), peak |d| w / e at
    t = 1/w, and |a| peaks at t = 0 with |d| w^2."""
    t = np.linspace(0.0, duration, 601)
    s = 0.5 - 0.5 * np.cos(np.pi * t / duration)
    demo = cdmp.Demonstration(t, np.stack([0.3 * s, -0.2 * s, 0.1 * s], axis=1))
    m = cdmp.fit(demo, n_basis=10, tau_adaptation=False)
    m.weights_position[:] = 0.0
    w = math.sqrt(m.params.alpha_z * m.params.beta_z) / m.tau_d
    return m, w


# --------------------------------------------------------------------------- item 1
def test_exact_peak_equals_analytic_and_holds_flips_there():
    m, w = _critically_damped_model()
    assert m.params.alpha_z == 4 * m.params.beta_z            # critically damped
    p0, g = m.start_position, m.goal_position
    sb, gb = (p0 - 0.01, p0 + 0.02), (g - 0.03, g + 0.05)
    lo, hi = gb[0] - sb[1], gb[1] - sb[0]                     # the displacement box
    dmax = max(np.linalg.norm(np.where(np.array(b, bool), hi, lo)) for b in np.ndindex(2, 2, 2))
    v_an, a_an = dmax * w / math.e, dmax * w ** 2
    env = cdmp.Envelope(start_box=sb, goal_box=gb, time_scale=(1.0, 1.5))
    kw = dict(dt=1e-3, horizon=0.2)                           # peak at t = 1/w = 1 s, tau = 30 s
    c = certify(m, cdmp.Limits(linear_velocity=v_an, linear_acceleration=2 * a_an), env, **kw)
    assert c.method["linear_velocity"] == "exact-vertex"
    # the certified peak (with the inter-sample bound) and the sampled peak equal the analytic one
    assert abs(c.peak["linear_velocity"] / v_an - 1) < REL_ANALYTIC
    assert abs(c.sampled_peak["linear_velocity"] / v_an - 1) < REL_ANALYTIC
    assert c.peak["linear_velocity"] >= v_an * (1 - 1e-12)    # the bound is never below the truth
    # accelerations: sampled exact, bound within the first-order inter-sample term w dt
    assert abs(c.sampled_peak["linear_acceleration"] / a_an - 1) < 1e-9
    assert a_an <= c.peak["linear_acceleration"] <= a_an * (1 + 1.5 * w * kw["dt"])
    # worst case: kappa_min and the displacement corner farthest from the origin
    sc = c.worst_case["linear_velocity"]["scenario"]
    assert sc["time_scale"] == 1.0
    assert np.linalg.norm(np.subtract(sc["goal_position"], sc["start_position"])) == pytest.approx(dmax)
    assert abs(c.worst_case["linear_velocity"]["time"] - 1 / w) <= 2 * kw["dt"]
    # holds flips exactly where v_max crosses the analytic peak
    below = certify(m, cdmp.Limits(linear_velocity=v_an * (1 - REL_ANALYTIC)), env, **kw)
    above = certify(m, cdmp.Limits(linear_velocity=v_an * (1 + REL_ANALYTIC)), env, **kw)
    assert not below.holds and below.verdict["linear_velocity"] == "violated"
    assert above.holds and above.verdict["linear_velocity"] == "proved" and above.proved
    # the peak scales linearly with the goal distance (box of displacements scaled by 2)
    env2 = cdmp.Envelope(start_box=(2 * sb[0] - p0, 2 * sb[1] - p0), goal_box=(2 * gb[0] - p0, 2 * gb[1] - p0),
                         time_scale=(1.0, 1.5))
    c2 = certify(m, cdmp.Limits(linear_velocity=1.0), env2, **kw)
    assert abs(c2.sampled_peak["linear_velocity"] / (2 * v_an) - 1) < REL_ANALYTIC


def test_vertex_reduction_is_exact(bottle_position_model):
    """The 8 displacement-corner pairs give the same certified peak as all 64 vertices."""
    m = bottle_position_model
    env = certify_envelope(m, dp=0.02, dg=0.08)
    lim = cdmp.Limits(linear_velocity=1.0, linear_acceleration=10.0)
    c8 = certify(m, lim, env, dt=0.01)
    c64 = certify(m, lim, env, dt=0.01, vertex_mode="all")
    assert c8.n_scenarios == 8 and c64.n_scenarios == 64
    for k in ("linear_velocity", "linear_acceleration"):
        assert c8.peak[k] == pytest.approx(c64.peak[k], rel=1e-12)
        assert c8.sampled_peak[k] == pytest.approx(c64.sampled_peak[k], rel=1e-12)


def test_worst_case_reproduces_with_model_rollout(bottle_position_model):
    """Parity: the batched certification probe and CompositeDMP.rollout agree on the worst case."""
    m = bottle_position_model
    env = certify_envelope(m)
    dt = 0.005
    c = certify(m, cdmp.Limits(linear_velocity=1.0), env, dt=dt)
    sc = c.worst_case["linear_velocity"]["scenario"]
    tr = m.rollout(start_position=sc["start_position"], goal_position=sc["goal_position"],
                   time_scale=sc["time_scale"], dt=dt, duration=1.5 * sc["time_scale"] * m.tau_d)
    assert tr.speed.max() <= c.sampled_peak["linear_velocity"] * (1 + 1e-12)
    assert tr.speed.max() >= c.peak["linear_velocity"] * (1 - 0.01)
    k = int(np.argmin(np.abs(tr.t - c.worst_case["linear_velocity"]["time"])))
    assert tr.speed[k] >= tr.speed.max() * (1 - 1e-3)


# --------------------------------------------------------------------------- item 2
@pytest.mark.parametrize("scaling", ["rotation", "diagonal"])
def test_exact_bound_dominates_random_scenarios_at_finer_dt(bottle, scaling):
    """The certified exact peak at dt is >= the peak of every seeded random scenario from inside
    the envelope rolled out independently (CompositeDMP.rollout) at dt/10; for the diagonal
    (affine in d) and the rotation scaling (s R times the reproduction: speeds s times its)."""
    m = cdmp.fit(cdmp.Demonstration(bottle.t, bottle.position), n_basis=30, tau_adaptation=False,
                 spatial_scaling=scaling)
    env = certify_envelope(m)
    dt = 0.01
    c = certify(m, cdmp.Limits(linear_velocity=1.0, linear_acceleration=10.0), env, dt=dt)
    assert c.method == {"linear_velocity": "exact-vertex", "linear_acceleration": "exact-vertex"}
    rng = np.random.default_rng(12345)
    worst_v = worst_a = 0.0
    for sc in env.sample(rng, N_RANDOM, m.start_position, m.goal_position):
        tr = m.rollout(start_position=sc["start_position"], goal_position=sc["goal_position"],
                       time_scale=sc["time_scale"], dt=dt / 10,
                       duration=1.5 * sc["time_scale"] * m.tau_d)
        worst_v = max(worst_v, tr.speed.max())
        worst_a = max(worst_a, np.linalg.norm(tr.acceleration, axis=1).max())
    assert worst_v <= c.peak["linear_velocity"]
    assert worst_a <= c.peak["linear_acceleration"]
    # the bound is tight: its worst vertex, rolled out at dt/10, reaches it to 0.1 %
    sc = c.worst_case["linear_velocity"]["scenario"]
    tr = m.rollout(start_position=sc["start_position"], goal_position=sc["goal_position"],
                   time_scale=sc["time_scale"], dt=dt / 10, duration=1.5 * sc["time_scale"] * m.tau_d)
    assert c.peak["linear_velocity"] * (1 - 1e-3) <= tr.speed.max() <= c.peak["linear_velocity"]


@pytest.mark.parametrize("reference", ["initial", "demonstration"])
def test_adaptive_tau_bound_is_conservative(bottle, reference):
    """With tau adaptation the corners are rolled out at a lower bound of tau (for either tau
    reference): the exact bound still dominates random scenarios of the adaptive model."""
    m = cdmp.fit(cdmp.Demonstration(bottle.t, bottle.position), n_basis=30, tau_adaptation=True,
                 tau_reference=reference)
    env = certify_envelope(m, kappa=(1.0, 1.2))
    c = certify(m, cdmp.Limits(linear_velocity=1.0), env, dt=0.01, samples=0, search_evals=0)
    assert c.method["linear_velocity"] == "exact-vertex" and c.verdict["linear_velocity"] == "proved"
    tau_lb = c.assumptions["tau_lower_bound"]
    assert 0 < tau_lb <= m.tau_d
    rng = np.random.default_rng(7)
    for sc in env.sample(rng, 60, m.start_position, m.goal_position):
        tr = m.rollout(start_position=sc["start_position"], goal_position=sc["goal_position"],
                       time_scale=sc["time_scale"], dt=0.001, duration=1.5 * tau_lb)
        assert tr.tau.min() >= tau_lb * (1 - 1e-12)
        assert tr.speed.max() <= c.peak["linear_velocity"]


def test_search_reports_a_violation_whenever_sampling_finds_one(bottle_composite_model):
    """Non-linear parts (orientation, moving goal): when independent seeded scenarios violate a
    limit, certify says holds=False; with the limit above everything it finds, 'no violation found'."""
    m = bottle_composite_model
    env = certify_envelope(m, goal_rotation=0.3, goal_speed=0.05)
    dt = 0.01
    rng = np.random.default_rng(99)
    w_max = v_max = 0.0
    for _ in range(24):
        k = 1.0 + 0.5 * rng.random()
        r = rng.normal(size=3)
        r *= 0.3 * rng.random() / np.linalg.norm(r)
        gv = rng.normal(size=3)
        gv *= 0.05 * rng.random() / np.linalg.norm(gv)
        tr = m.rollout(start_position=m.start_position + rng.uniform(-0.01, 0.01, 3),
                       goal_position=m.goal_position + rng.uniform(-0.05, 0.05, 3),
                       goal_orientation=cdmp.quaternion.multiply(cdmp.quaternion.from_rotation_vector(r),
                                                                 m.goal_orientation),
                       goal_velocity=gv, goal_motion_duration=k * m.tau_d, time_scale=k, dt=dt,
                       duration=2.5 * k * m.tau_d)
        w_max = max(w_max, tr.angular_speed.max())
        v_max = max(v_max, tr.speed.max())
    kw = dict(dt=dt, samples=24, search_evals=48, search_starts=2)
    bad = certify(m, cdmp.Limits(linear_velocity=0.98 * v_max, angular_velocity=0.98 * w_max), env, **kw)
    assert not bad.holds
    assert bad.method == {"linear_velocity": "search", "angular_velocity": "search"}
    for k in ("linear_velocity", "angular_velocity"):
        assert bad.verdict[k] == "violated"
        assert bad.sampled_peak[k] > bad.limits[k]
    # the search never reports less than its own best sample
    assert bad.peak["angular_velocity"] >= bad.sampled_peak["angular_velocity"]
    ok = certify(m, cdmp.Limits(linear_velocity=1.5 * bad.peak["linear_velocity"],
                                angular_velocity=1.5 * bad.peak["angular_velocity"]), env, **kw)
    assert ok.holds and not ok.proved
    assert set(ok.verdict.values()) == {"no violation found"}
    assert "not a proof" in ok.statements["angular_velocity"].lower()
    assert ok.seconds["search"] > 0


# --------------------------------------------------------------------------- item 3 and inverse problems
def test_lstsq_model_flagged_and_slower_time_scale_certified(bottle_position_model):
    m = bottle_position_model
    env = certify_envelope(m, kappa=(1.0, 1.0))
    dt = 0.01
    c1 = certify(m, cdmp.Limits(linear_velocity=1.0), env, dt=dt)
    vmax = 0.8 * c1.peak["linear_velocity"]
    lim = cdmp.Limits(linear_velocity=vmax)
    c = certify(m, lim, env, dt=dt)
    assert not c.holds and c.verdict["linear_velocity"] == "violated"
    kappa, ck = smallest_certified_time_scale(m, lim, env, rtol=1e-3, dt=dt)
    assert ck.holds and ck.verdict["linear_velocity"] == "proved"
    # the peak scales like 1/kappa, so the threshold is peak/vmax = 1.25 (up to sampling at dt)
    assert kappa == pytest.approx(1.25, rel=5e-3)
    assert not certify(m, lim, replace(env, time_scale=kappa / 1.003), dt=dt).holds
    # and the certified slower model holds over the whole envelope at kappa
    assert ck.assumptions["envelope"]["time_scale"][0] == pytest.approx(kappa)


def test_largest_certified_envelope(bottle_position_model):
    m = bottle_position_model
    env = certify_envelope(m, dp=0.02, dg=0.2, kappa=(1.0, 1.0))
    dt = 0.01
    c0 = certify(m, cdmp.Limits(linear_velocity=1.0), replace(env, start_box=None, goal_box=None), dt=dt)
    lim = cdmp.Limits(linear_velocity=1.1 * c0.peak["linear_velocity"])
    s, env_s, cs = largest_certified_envelope(m, lim, env, rtol=0.01, dt=dt)
    assert 0 < s < 1 and cs.holds
    assert not certify(m, lim, scaled_envelope(env, s + 0.02), dt=dt).holds
    assert np.allclose(env_s.goal_box[1] - env_s.goal_box[0], s * (env.goal_box[1] - env.goal_box[0]))
    with pytest.raises(cdmp.InfeasibleLimitsError):
        largest_certified_envelope(m, cdmp.Limits(linear_velocity=0.5 * c0.peak["linear_velocity"]),
                                   env, dt=dt)


# --------------------------------------------------------------------------- filter, coarse search, extra tasks
def test_filter_holds_by_construction_with_its_argument(bottle_composite_model):
    m = bottle_composite_model
    lim = cdmp.Limits(linear_velocity=0.01, angular_velocity=0.01, linear_acceleration=0.1,
                      angular_acceleration=0.1)
    for filt in ("qp", "temporal"):
        c = certify(m, lim, certify_envelope(m, goal_speed=0.1), filter=filt)
        assert c.holds and c.proved and c.n_scenarios == 0
        assert set(c.method.values()) == {"filter"} and set(c.verdict.values()) == {"by construction"}
        assert "zero twist" in c.statements["linear_velocity"]
        assert "braking" in c.statements["linear_velocity"]
        assert "v_prev" in c.statements["linear_acceleration"]
        assert all(v == 0.0 for v in c.margin.values())
    # without the filter the same tight limits are violated
    c = certify(m, cdmp.Limits(linear_velocity=0.01), None, dt=0.01)
    assert not c.holds and c.verdict["linear_velocity"] == "violated"


def test_coarse_search_is_rechecked_at_dt(bottle_composite_model):
    """search_dt explores coarsely; the verdict and peak come from re-rolls at dt, which
    CompositeDMP.rollout reproduces."""
    m = bottle_composite_model
    env = certify_envelope(m, goal_rotation=0.3, kappa=(1.0, 1.0))
    dt = 0.01
    c = certify(m, cdmp.Limits(angular_velocity=5.0), env, dt=dt, search_dt=0.04, samples=16,
                search_evals=40, recheck=4)
    assert c.verdict["angular_velocity"] == "no violation found"
    assert c.assumptions["details"]["angular_velocity"]["rechecked_at_dt"] >= 4
    sc = c.worst_case["angular_velocity"]["scenario"]
    tr = m.rollout(start_position=sc["start_position"], goal_position=sc["goal_position"],
                   goal_orientation=sc["goal_orientation"], time_scale=1.0, dt=dt, duration=1.5 * m.tau_d)
    assert tr.angular_speed.max() <= c.sampled_peak["angular_velocity"] * (1 + 1e-9)
    assert tr.angular_speed.max() >= c.peak["angular_velocity"] * (1 - 0.02)


def test_envelope_extra_samples_are_certified_too(bottle_position_model):
    """An explicit extra task of the envelope (here far outside the boxes) enters the exact part."""
    m = bottle_position_model
    env = certify_envelope(m, kappa=(1.0, 1.0))
    c = certify(m, cdmp.Limits(linear_velocity=1.0), env, dt=0.01)
    far = m.goal_position + np.array([0.0, -1.0, 0.0])
    c2 = certify(m, cdmp.Limits(linear_velocity=1.0), replace(env, samples=({"goal_position": far},)), dt=0.01)
    tr = m.rollout(goal_position=far, dt=0.01, duration=1.5 * m.tau_d)
    assert c2.sampled_peak["linear_velocity"] == pytest.approx(max(tr.speed.max(), c.sampled_peak["linear_velocity"]),
                                                               rel=1e-12)
    assert tr.speed.max() > c.peak["linear_velocity"]             # so the extra task decides
    assert c2.peak["linear_velocity"] >= tr.speed.max()


@pytest.fixture(scope="module")
def bottle_models_masked(bottle):
    demo = cdmp.Demonstration(bottle.t, bottle.position)
    scaled = cdmp.fit(demo, n_basis=15, tau_adaptation=False)
    unscaled_x = cdmp.fit(demo, n_basis=15, tau_adaptation=False, zero_displacement_tol=0.02)
    assert unscaled_x.mask_position[0] == 0 and scaled.mask_position[0] == 1
    return scaled, unscaled_x


@settings(max_examples=12, deadline=None, derandomize=True)
@given(which=st.integers(0, 1), dp=st.floats(0.0, 0.03), dg=st.floats(0.001, 0.1),
       shift=st.lists(st.floats(-0.1, 0.1), min_size=3, max_size=3), seed=st.integers(0, 2 ** 16))
def test_property_no_interior_task_beats_the_vertices(bottle_models_masked, which, dp, dg, shift, seed):
    """The discrete claim itself: at kappa_min and the same dt, no task inside the boxes has a
    larger sampled speed or acceleration than the vertices (scaled and unscaled axes)."""
    m = bottle_models_masked[which]
    p0, g = m.start_position, m.goal_position + np.asarray(shift)
    env = cdmp.Envelope(start_box=(p0 - dp, p0 + dp), goal_box=(g - dg, g + 0.5 * dg), time_scale=(1.0, 3.0))
    dt = 0.02
    c = certify(m, cdmp.Limits(linear_velocity=10.0, linear_acceleration=100.0), env, dt=dt)
    rng = np.random.default_rng(seed)
    for sc in env.sample(rng, 4, p0, g):
        tr = m.rollout(start_position=sc["start_position"], goal_position=sc["goal_position"],
                       time_scale=1.0, dt=dt, duration=1.5 * m.tau_d)
        assert tr.speed.max() <= c.sampled_peak["linear_velocity"] * (1 + 1e-12)
        assert np.linalg.norm(tr.acceleration, axis=1).max() <= c.sampled_peak["linear_acceleration"] * (1 + 1e-12)


def test_moving_goal_fixed_tau_conservative_vertex_bound(bottle, bottle_position_model):
    """Fixed tau, goal moving at constant velocity: affine in (d, goal velocity); the cube around
    the velocity ball gives a conservative vertex bound that dominates random moving-goal tasks
    (diagonal scaling; with the rotation scaling a moving goal turns R along the run: searched)."""
    m = cdmp.fit(cdmp.Demonstration(bottle.t, bottle.position), n_basis=30, tau_adaptation=False,
                 spatial_scaling="diagonal")
    env = certify_envelope(m, kappa=(1.0, 1.0), goal_speed=0.02)
    dt = 0.01
    rot = certify(bottle_position_model, cdmp.Limits(linear_velocity=1.0), env, dt=dt, samples=4, search_evals=4)
    assert bottle_position_model.params.spatial_scaling == "rotation" and rot.method["linear_velocity"] == "search"
    c = certify(m, cdmp.Limits(linear_velocity=1.0), env, dt=dt)
    assert c.method["linear_velocity"] == "exact-vertex" and c.verdict["linear_velocity"] == "proved"
    assert c.assumptions["details"]["linear_velocity"]["n_vertices"] == 64
    assert "cube" in c.statements["linear_velocity"]
    rng = np.random.default_rng(3)
    for sc in env.sample(rng, 20, m.start_position, m.goal_position):
        v = rng.normal(size=3)
        v *= 0.02 * rng.random() ** (1 / 3) / np.linalg.norm(v)
        tr = m.rollout(start_position=sc["start_position"], goal_position=sc["goal_position"],
                       goal_velocity=v, goal_motion_duration=m.tau_d, dt=dt / 10, duration=2.5 * m.tau_d)
        assert tr.speed.max() <= c.peak["linear_velocity"]
    # a limit the cube bound exceeds is not declared violated by the (conservative) vertices
    tight = certify(m, cdmp.Limits(linear_velocity=0.999 * c.sampled_peak["linear_velocity"]), env, dt=dt,
                    samples=8, search_evals=0)
    assert tight.method["linear_velocity"] in ("search", "sampling")


def test_nominal_envelope_is_one_task_and_infinite_peaks_round_trip(bottle_composite_model):
    m = bottle_composite_model
    c = certify(m, cdmp.Limits(angular_velocity=0.1), None, dt=0.02)
    assert c.n_scenarios == 1 and c.verdict["angular_velocity"] == "violated"
    tr = m.rollout(dt=0.02, duration=1.5 * m.tau_d)
    assert c.sampled_peak["angular_velocity"] == pytest.approx(tr.angular_speed.max(), rel=1e-12)
    c.peak["angular_velocity"] = math.inf
    c.margin["angular_velocity"] = -math.inf
    c2 = Certificate.from_json(c.to_json())
    assert c2.peak["angular_velocity"] == math.inf and c2.margin["angular_velocity"] == -math.inf


def test_nominal_task_other_than_the_demonstration(bottle_composite_model):
    m = bottle_composite_model
    g2 = m.goal_position + np.array([0.05, 0.02, -0.03])
    q2 = cdmp.quaternion.multiply(cdmp.quaternion.from_rotation_vector([0.2, 0.0, 0.1]), m.goal_orientation)
    c = certify(m, cdmp.Limits(linear_velocity=1.0, angular_velocity=5.0), cdmp.Envelope(time_scale=1.5), dt=0.02,
                nominal={"goal_position": g2, "goal_orientation": q2})
    tr = m.rollout(goal_position=g2, goal_orientation=q2, time_scale=1.5, dt=0.02, duration=1.5 * 1.5 * m.tau_d)
    assert c.sampled_peak["linear_velocity"] == pytest.approx(tr.speed.max(), rel=1e-12)
    assert c.sampled_peak["angular_velocity"] == pytest.approx(tr.angular_speed.max(), rel=1e-12)
    assert c.assumptions["nominal"]["goal_position"] == pytest.approx(g2.tolist())
    with pytest.raises(cdmp.InvalidParameterError):
        certify(m, cdmp.Limits(linear_velocity=1.0), None, nominal={"goal": g2})
    with pytest.raises(cdmp.InvalidParameterError, match="unit quaternion"):
        certify(m, cdmp.Limits(linear_velocity=1.0), None, nominal={"goal_orientation": [1.0, 0.5, 0.0, 0.0]})
    with pytest.raises(cdmp.InvalidParameterError, match="envelope sample"):
        certify(m, cdmp.Limits(linear_velocity=1.0), cdmp.Envelope(samples=({"goal_position": "far"},)), dt=0.02)


def test_search_never_exceeds_the_exact_bound(bottle_position_model):
    """Cross-check on a linear part: a search over the same envelope finds at most the proved peak
    (and gets close to it, since the worst case is a vertex)."""
    m = bottle_position_model
    env = certify_envelope(m, kappa=(1.0, 1.5))
    lim = cdmp.Limits(linear_velocity=1.0)
    exact = certify(m, lim, env, dt=0.01)
    searched = certify(m, lim, env, dt=0.01, method="search", samples=16, search_evals=60)
    assert exact.method["linear_velocity"] == "exact-vertex" and searched.method["linear_velocity"] == "search"
    assert searched.peak["linear_velocity"] <= exact.peak["linear_velocity"] * (1 + 1e-12)
    assert searched.peak["linear_velocity"] >= exact.peak["linear_velocity"] * (1 - 1e-6)


@pytest.mark.parametrize("dt", [0.02, 0.05])
def test_inter_sample_bound_covers_the_fine_motion_at_coarse_dt(bottle_position_model, dt):
    """At a coarse certification step the bound (not the samples) must still cover the motion
    between samples: every vertex task rolled out at 1 ms stays below the certified peak, while
    the sampled peak alone would not always do."""
    m = bottle_position_model
    env = certify_envelope(m, kappa=(1.0, 1.0))
    c = certify(m, cdmp.Limits(linear_velocity=1.0, linear_acceleration=10.0), env, dt=dt)
    fine_v = fine_a = 0.0
    p_lo, p_hi = env.start_box
    g_lo, g_hi = env.goal_box
    for b in np.ndindex(2, 2, 2):
        b = np.array(b, bool)
        tr = m.rollout(start_position=np.where(b, p_lo, p_hi), goal_position=np.where(b, g_hi, g_lo),
                       dt=0.001, duration=1.5 * m.tau_d)
        fine_v = max(fine_v, tr.speed.max())
        fine_a = max(fine_a, np.linalg.norm(tr.acceleration, axis=1).max())
    assert fine_v <= c.peak["linear_velocity"]
    assert fine_a <= c.peak["linear_acceleration"]
    assert c.sampled_peak["linear_velocity"] < fine_v       # the samples alone would miss it


@pytest.mark.parametrize("filt", ["qp", "temporal"])
def test_filter_certificate_matches_the_planner(bottle_composite_model, filt):
    """What the 'by construction' verdict claims, checked on the planner itself: with limits far
    below the DMP's own peaks, every emitted twist respects them (and the acceleration bound on
    the backward difference), from a start at rest."""
    m = bottle_composite_model
    lim = cdmp.Limits(linear_velocity=0.05, angular_velocity=0.1, linear_acceleration=0.2,
                      angular_acceleration=0.5)
    c = certify(m, lim, None, filter=filt)
    assert c.holds and set(c.verdict.values()) == {"by construction"}
    assert not certify(m, cdmp.Limits(linear_velocity=0.05), None, dt=0.02).holds   # unfiltered
    dt = 0.01
    pl = cdmp.Planner(m, limits=lim, dt=dt, filter=filt)
    pl.reset(m.start_position, m.start_orientation)
    v_prev, w_prev = np.zeros(3), np.zeros(3)
    tol = 1 + 1e-9
    for k in range(1500):
        gv = np.array([0.0, 0.02, 0.0]) if k < 500 else np.zeros(3)
        ref = pl.step(m.goal_position + gv * min(k, 500) * dt, m.goal_orientation, goal_velocity=gv)
        v, w = np.asarray(ref.velocity), np.asarray(ref.angular_velocity)
        assert np.linalg.norm(v) <= lim.linear_velocity * tol
        assert np.linalg.norm(w) <= lim.angular_velocity * tol
        assert np.linalg.norm(v - v_prev) <= lim.linear_acceleration * dt * tol
        assert np.linalg.norm(w - w_prev) <= lim.angular_acceleration * dt * tol
        v_prev, w_prev = v, w
