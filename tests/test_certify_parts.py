"""Tests of the parts of cdmp.certify: the compiled probe's jerk, the inter-sample bound, the
certificate file format and input validation (the verdicts themselves: tests/test_certify.py)."""

import json

import numpy as np
import pytest

import cdmp
from cdmp.verification.certify import Certificate, certify, probe_function
from cdmp.verification.probe import probe_rows
from cdmp.verification.rollouts import interval_bounds

from conftest import certify_envelope


def test_probe_jerk_matches_finite_differences(bottle_composite_model):
    """The jerk used by the inter-sample bound is d/dt of the acceleration output."""
    m = bottle_composite_model
    dt = 1e-3
    tr = m.rollout(dt=dt, goal_velocity=[0.01, 0.0, -0.01], goal_motion_duration=5.0,
                   goal_orientation=cdmp.quaternion.multiply(
                       cdmp.quaternion.from_rotation_vector([0.0, 0.1, 0.0]), m.goal_orientation))
    f = probe_function(m.structure, True)
    rows = probe_rows(True)
    P = m.param_vector()
    U = m.goal_sequence(tr.t, m.goal_position, tr.goal_orientation[0], np.array([0.01, 0.0, -0.01]),
                        np.zeros(3), 5.0, dt)
    st_ = m.structure
    pose = st_.pose.pack(position=m.start_position, orientation=m.start_orientation)
    (s,) = m.compiled("init_state")(pose, np.zeros(st_.twist.size), U[:, 0], P)
    s = s.ravel()
    worst = 0.0
    for k in range(0, 3000):
        s_next, q = f(s, U[:, k], dt, P)
        if 1 <= k and k % 97 == 0:
            jd = np.linalg.norm((tr.acceleration[k + 1] - tr.acceleration[k - 1]) / (2 * dt))
            wdd = np.linalg.norm((tr.angular_acceleration[k + 1] - tr.angular_acceleration[k - 1]) / (2 * dt))
            q = np.asarray(q).ravel()
            v, w, j, wj = (q[rows.index(n)] for n in ("velocity", "angular_velocity", "jerk", "angular_jerk"))
            assert v == pytest.approx(tr.speed[k], rel=1e-12)
            assert w == pytest.approx(tr.angular_speed[k], rel=1e-12)
            worst = max(worst, abs(j - jd) / max(jd, 1e-3), abs(wj - wdd) / max(wdd, 1e-3))
        s = np.asarray(s_next).ravel()
    assert worst < 1e-3


@pytest.mark.parametrize("h", [0.05, 0.2, 0.5])
def test_interval_bounds_cover_the_signal_between_samples(h):
    """The inter-sample bound on a known signal y(t) = (sin(w t + phi), 0.3 cos(2 t), 0): at
    every coarse step h it covers the dense maximum of |y| (second-order bound) and of |y'|
    (first-order bound), and the sampled peak is the largest sample."""
    w = np.array([1.0, 3.0, 7.0, 11.0])                       # M = 4 scenarios
    phi = np.array([0.0, 0.3, 1.0, 2.0])
    t = np.arange(0.0, 4.0 + 1e-12, h)

    def norms(tt):
        a = w[None, :] * tt[:, None] + phi[None, :]
        y = np.stack([np.sin(a), 0.3 * np.cos(2 * tt)[:, None] + 0 * a, 0 * a])
        d1 = np.stack([w * np.cos(a), -0.6 * np.sin(2 * tt)[:, None] + 0 * a, 0 * a])
        d2 = np.stack([-w ** 2 * np.sin(a), -1.2 * np.cos(2 * tt)[:, None] + 0 * a, 0 * a])
        d3 = np.stack([-w ** 3 * np.cos(a), 2.4 * np.sin(2 * tt)[:, None] + 0 * a, 0 * a])
        return np.stack([np.linalg.norm(v, axis=0) for v in (y, d1, d2, d3)])   # (4, L, M)

    X = norms(t)
    valid = np.ones(X.shape[1:], bool)
    dense = norms(np.linspace(0.0, t[-1], 20001))
    for row, d1, d2 in ((0, 1, 2), (1, 2, None)):
        sampled, bound, k = interval_bounds(X, row, d1, d2, valid, h)
        assert np.array_equal(sampled, X[row].max(axis=0))
        assert np.all(bound >= dense[row].max(axis=0))
        assert np.all(bound >= sampled) and np.all((0 <= k) & (k < len(t)))
    # a single sample (no interval): the bound is the sample
    s1, b1, k1 = interval_bounds(X[:, :1], 0, 1, 2, valid[:1], h)
    assert np.array_equal(s1, X[0, 0]) and np.array_equal(b1, X[0, 0]) and np.all(k1 == 0)


def test_certificate_json_round_trip(bottle_composite_model):
    m = bottle_composite_model
    c = certify(m, cdmp.Limits(linear_velocity=0.3, angular_velocity=2.0), certify_envelope(m, goal_rotation=0.1),
                dt=0.02, samples=4, search_evals=8)
    text = c.to_json()
    d = json.loads(text)
    assert d["format"] == "cdmp.Certificate" and d["holds"] == c.holds
    c2 = Certificate.from_json(text)
    assert c2.to_dict() == c.to_dict()
    assert c2.assumptions["integrator"] == "RK4" and c2.assumptions["dt"] == 0.02
    assert set(c2.assumptions["envelope"]) >= {"goal_box", "start_box", "time_scale", "goal_speed"}
    assert "linear_velocity" in c.summary()
    with pytest.raises(cdmp.CdmpError):
        Certificate.from_dict({"format": "other"})


@pytest.mark.parametrize("bad", [
    "not json", "[1, 2", None,
    json.dumps({"format": "cdmp.Certificate", "version": 2}),
    json.dumps({"format": "cdmp.Certificate", "version": 1, "holds": True}),
    json.dumps({"format": "cdmp.Certificate", "version": 1, "holds": True, "method": {}, "verdict": {},
                "peak": {"linear_velocity": "fast"}, "margin": {}}),
    json.dumps({"format": "cdmp.Certificate", "version": 1, "holds": True, "method": {}, "verdict": {},
                "peak": {}, "margin": {"linear_velocity": [1.0]}}),
])
def test_malformed_certificate_files_raise_cdmp_errors(bad):
    """Every malformed file is an InvalidParameterError naming the problem (never a bare
    KeyError/TypeError/JSONDecodeError)."""
    with pytest.raises(cdmp.InvalidParameterError):
        Certificate.from_json(bad)


def test_position_only_model_angular_limit_not_applicable(bottle_position_model):
    c = certify(bottle_position_model, cdmp.Limits(linear_velocity=1.0, angular_velocity=0.1), None, dt=0.02)
    assert c.verdict["angular_velocity"] == "not applicable" and c.holds


@pytest.mark.parametrize("kw", [dict(method="proof"), dict(filter="mpc"), dict(dt=-1.0), dict(dt=float("nan")),
                                dict(samples=-1), dict(vertex_mode="some"), dict(horizon=0.0), dict(dt="fast"),
                                dict(samples=2.5), dict(samples=True), dict(recheck=0), dict(search_dt=0.0),
                                dict(goal_motion_duration=-1.0), dict(goal_motion_duration=float("inf")),
                                dict(seed="x"), dict(seed=-3), dict(nominal={"goal_position": [0.0, 1.0]}),
                                dict(nominal={"goal_position": "far"}), dict(filter=3)])
def test_invalid_arguments_raise_cdmp_errors(bottle_position_model, kw):
    with pytest.raises(cdmp.InvalidParameterError):
        certify(bottle_position_model, cdmp.Limits(linear_velocity=1.0), None, **kw)


def test_invalid_inputs_and_exact_vertex_on_nonlinear_parts(bottle_composite_model):
    m = bottle_composite_model
    with pytest.raises(cdmp.InvalidParameterError):
        certify(m, cdmp.Limits(), None)
    with pytest.raises(cdmp.InvalidParameterError):
        certify(m, {"linear_velocity": 1.0}, None)
    with pytest.raises(cdmp.InvalidParameterError, match="orientation"):
        certify(m, cdmp.Limits(angular_velocity=1.0), None, method="exact-vertex")
    with pytest.raises(cdmp.InvalidParameterError, match="moving goal"):
        certify(m, cdmp.Limits(linear_velocity=1.0), certify_envelope(m, goal_speed=0.1), method="exact-vertex")
