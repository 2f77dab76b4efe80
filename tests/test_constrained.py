"""Constrained fitting (cdmp.fitting.constrained, ``cdmp.fit(method="nlp")``) on the real pouring demonstration.

What is proved here:
- the symbolic step is affine in the weights (so the position part is a QP) and the affine
  rollout built from it *is* the model's rollout (random weights, off-nominal task);
- the grid-to-continuous bound ``|v(t)| <= max_k |v_k| + h²/8 max|v''| + eps_rk4`` holds;
- issue items 1-4: limits hold on rollouts at 10x finer dt (nominal, envelope vertices and 200
  random envelope scenarios), QP and IPOPT agree, infeasible limits raise with the smallest
  feasible peak (achieved by the returned weights, and minimal: 1 % below it is infeasible);
- failures raise cdmp errors (SolverError with status) and weights are never silently violated.
"""

import math
import time

import numpy as np
import pytest

import cdmp
from cdmp import quaternion as Q
from cdmp.fitting import constrained as C

from conftest import robotasks_path

DATA = robotasks_path("pouring")        # ../shared/data/robotasks9/pouring.npy (or $CDMP_DATA)

N = 10
KAPPA = 0.5
V_MAX = 0.25
#: Relative tolerance of the bounds on the dense rollouts (issue item 1).
RTOL = 1e-6
#: Dense verification spacing: 10x finer than the default rollout dt (1 ms) and 100x finer
#: than the constraint grid (10 ms).
DENSE_DT = 1e-4


@pytest.fixture(scope="module")
def demo():
    return cdmp.Demonstration.from_robotasks(DATA, index=0)


@pytest.fixture(scope="module")
def demo_p(demo):
    return cdmp.Demonstration(demo.t, demo.position)


@pytest.fixture(scope="module")
def lstsq(demo):
    """What the constrained fit starts from: the forcing-term regression, no boundary conditions."""
    return cdmp.fit(demo, n_basis=N, objective="forcing", boundary=False)


@pytest.fixture(scope="module")
def lstsq_p(demo_p):
    return cdmp.fit(demo_p, n_basis=N, objective="forcing", boundary=False)


@pytest.fixture(scope="module")
def omega_max(lstsq):
    return 0.8 * lstsq.rollout(time_scale=KAPPA).angular_speed.max()


@pytest.fixture(scope="module")
def nlp(demo, omega_max):
    return cdmp.fit(demo, n_basis=N, method="nlp", time_scale=KAPPA,
                    limits=cdmp.Limits(linear_velocity=V_MAX, angular_velocity=omega_max))


# ------------------------------------------------------------------ structure and rollout maths
def test_symbolic_step_is_affine_in_the_weights(lstsq, lstsq_p):
    for m in (lstsq, lstsq_p):
        a = C.affine_structure(m.structure)
        assert a["phase_tau_free"] and a["state_affine"] and a["position_affine"]
        assert a["decoupled"] and a["init_free"]
    # omega is a nonlinear function of the orientation state: the NLP part
    assert not C.affine_structure(lstsq.structure)["orientation_affine"]


def test_affine_rollout_is_the_model_rollout(lstsq):
    rng = np.random.default_rng(3)
    scen = {"start_position": lstsq.start_position + [0.02, -0.01, 0.0],
            "goal_position": lstsq.goal_position + [0.05, 0.03, -0.04], "time_scale": 0.7}
    ar = C.affine_rollout(lstsq, scen, 0.01, 1.2)
    Wp = lstsq.weights_position * (1 + 0.3 * rng.standard_normal((3, N)))
    Wo = lstsq.weights_orientation * (1 + 0.3 * rng.standard_normal((3, N)))
    other = C.with_weights(lstsq, Wp, Wo)
    tr = other.rollout(duration=ar.t[-1], dt=ar.dt, **C.rollout_kwargs(lstsq, scen))
    y = ar.position_outputs(Wp.ravel())
    for k in ("position", "velocity", "acceleration"):
        ref = getattr(tr, k)
        assert np.abs(y[:, ar.gp[k]] - ref).max() <= 1e-9 * (1 + np.abs(ref).max()), k
    onlp = C.OrientationNLP(lstsq, [ar], ["angular_velocity", "angular_acceleration"], None, None, "euclidean")
    vals = onlp.values(Wo.ravel())[0]
    np.testing.assert_allclose(vals["angular_velocity"], tr.angular_speed, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(vals["angular_acceleration"],
                               np.linalg.norm(tr.angular_acceleration, axis=1), rtol=1e-9, atol=1e-12)


def test_batched_affine_rollouts_are_the_model_rollouts(lstsq):
    """The batched sensitivity recursion (scenarios of different lengths, a moving and a rotated
    goal, rows restricted to the structurally sensitive ones) is each scenario's model rollout."""
    rng = np.random.default_rng(4)
    g = lstsq.goal_position
    scens = [{"start_position": lstsq.start_position, "goal_position": g, "time_scale": 0.5},
             {"start_position": lstsq.start_position, "goal_position": g + [0.03, 0.0, -0.02], "time_scale": 0.9,
              "goal_velocity": np.array([0.0, 0.02, -0.01]), "goal_motion_duration": 3.0},
             {"start_position": lstsq.start_position, "goal_position": g, "time_scale": 0.6,
              "goal_orientation": Q.multiply(Q.from_rotation_vector([0.0, 0.2, 0.1]), lstsq.goal_orientation)}]
    ars = C.affine_rollouts(lstsq, scens, 0.01, 1.5)
    assert len({ar.K for ar in ars}) == 3
    Wp = lstsq.weights_position * (1 + 0.3 * rng.standard_normal((3, N)))
    Wo = lstsq.weights_orientation * (1 + 0.3 * rng.standard_normal((3, N)))
    other = C.with_weights(lstsq, Wp, Wo)
    for ar in ars:
        tr = other.rollout(duration=ar.t[-1], dt=ar.dt, **C.rollout_kwargs(lstsq, ar.scenario))
        y = ar.position_outputs(Wp.ravel())
        for k in ("position", "velocity", "acceleration"):
            ref = getattr(tr, k)
            assert np.abs(y[:, ar.gp[k]] - ref).max() <= 1e-9 * (1 + np.abs(ref).max()), k
        onlp = C.OrientationNLP(lstsq, [ar], ["angular_velocity"], None, None, "euclidean")
        np.testing.assert_allclose(onlp.values(Wo.ravel())[0]["angular_velocity"], tr.angular_speed,
                                   rtol=1e-9, atol=1e-12)


def test_goal_inputs_are_the_models_goal_sequence(lstsq):
    """The constrained fit's shortcut for goals that move without rotating is goal_sequence."""
    from cdmp.fitting.constrained.rollout import goal_inputs
    t = np.arange(700) * 0.01
    g, qg = lstsq.goal_position + 0.01, lstsq.goal_orientation
    for gd, T in ((np.zeros(3), None), (np.array([0.01, -0.02, 0.03]), 3.004), (np.array([0.0, 0.01, 0.0]), 9.0)):
        ref = lstsq.goal_sequence(t, g, qg, gd, np.zeros(3), T, 0.01)
        np.testing.assert_array_equal(goal_inputs(lstsq, t, g, qg, gd, T, 0.01), ref)


def test_prefix_rolls_give_the_models_rollouts_with_fewer_steps(lstsq):
    """Rollouts continued from an earlier one with the same beginning (tasks that differ only in
    when the goal stops) are the model's rollouts bit for bit, dense and on the grid, and take
    fewer steps; a task with another beginning takes none from it."""
    from cdmp.fitting.constrained.rollout import PrefixRolls, dense_rollout, grid_peaks
    from cdmp.model.primitive import CHUNK
    g = lstsq.goal_position + [0.01, -0.02, 0.0]
    base = {"start_position": lstsq.start_position, "goal_position": g, "time_scale": 0.5,
            "goal_velocity": np.array([0.02, 0.0, -0.03]), "name": "t"}
    scens = [{**base, "goal_motion_duration": T} for T in (7.5, 2.56, 5.12, 7.5)]
    scens.append({**base, "goal_velocity": np.array([0.0, 0.03, 0.0]), "goal_motion_duration": 5.12})
    dense, coarse = PrefixRolls(4), PrefixRolls(4)
    names = ["linear_velocity", "angular_velocity"]
    for sc in scens:
        ref = lstsq.rollout(duration=9.0, dt=1e-3, **C.rollout_kwargs(lstsq, sc))
        tr = dense_rollout(lstsq, sc, 9.0, 1e-3, dense)
        for k in ("position", "velocity", "acceleration", "orientation", "angular_velocity", "tau"):
            np.testing.assert_array_equal(getattr(tr, k), getattr(ref, k), err_msg=k)
        assert grid_peaks(lstsq, sc, 0.01, 1.5, names, cache=coarse) == grid_peaks(lstsq, sc, 0.01, 1.5, names)
    # dense: the second and third continue the first for 2.56 s and 5.12 s (whole chunks of
    # identical inputs: up to one chunk less each), the fourth is the first again; the fifth
    # (another goal velocity) continues none
    n = round(9.0 / 1e-3) + 1
    assert dense.steps == 5 * n
    assert 2560 + 5120 + n - 2 * CHUNK <= dense.reused <= 2560 + 5120 + n
    assert 0 < coarse.reused < coarse.steps

def test_grid_bound_covers_what_happens_between_samples(lstsq):
    """|v(t)| <= max_k |v_k| + h²/8 max|v''| + eps_rk4 (the margin without its safety factor 2)."""
    h, factor = 0.04, 40
    scen = C.scenarios(lstsq, KAPPA)[0]
    ar = C.affine_rollout(lstsq, scen, h, 1.5)
    peaks, tr = C.dense_peaks(lstsq, scen, ar.t[-1], h / factor)
    margins = C.grid_margins(ar, tr, list(peaks), factor)
    out = lstsq.structure.output
    for name, peak in peaks.items():
        grid_peak = np.linalg.norm(ar.Y0[out[C.LIMIT_OUTPUTS[name]]], axis=0).max()
        assert peak <= grid_peak + margins[name] / 2 + 1e-12, name
        if name.endswith("velocity"):      # (acceleration peaks at t = 0, a grid sample)
            assert peak > grid_peak        # the grid alone under-estimates: the margin is needed


def test_velocity_scales_exactly_as_inverse_time_scale(lstsq):
    """The basis of the 'feasible time scale' in InfeasibleLimitsError messages."""
    a = lstsq.rollout(time_scale=0.5, dt=1e-3)
    b = lstsq.rollout(time_scale=1.5, dt=3e-3)
    assert math.isclose(a.speed.max() / b.speed.max(), 3.0, rel_tol=1e-9)
    assert math.isclose(a.angular_speed.max() / b.angular_speed.max(), 3.0, rel_tol=1e-9)
    acc = lambda tr: np.linalg.norm(tr.acceleration, axis=1).max()  # noqa: E731
    assert math.isclose(acc(a) / acc(b), 9.0, rel_tol=1e-9)


# ------------------------------------------------------------------ issue item 1
def test_item1_nominal_limits_hold_at_ten_times_finer_dt(lstsq, nlp, omega_max):
    ls = lstsq.rollout(time_scale=KAPPA)
    assert ls.speed.max() > 1.2 * V_MAX                     # lstsq breaks the limit at 2x speed
    duration = 2 * KAPPA * lstsq.tau_d                     # twice the nominal duration: tail included
    tr = nlp.rollout(time_scale=KAPPA, dt=DENSE_DT, duration=duration)
    assert tr.speed.max() <= V_MAX * (1 + RTOL)
    assert tr.angular_speed.max() <= omega_max * (1 + RTOL)
    # the bounds are active (the margin costs < 1 %): the solver did not over-constrain
    assert tr.speed.max() >= 0.99 * V_MAX and tr.angular_speed.max() >= 0.99 * omega_max
    fi = nlp.fit_info
    assert fi["method"] == "nlp"
    assert fi["solver"]["position"]["solver"].startswith("osqp")
    assert fi["solver"]["orientation"]["status"] == "Solve_Succeeded"
    assert fi["peak_nominal_lstsq"]["linear_velocity"] == pytest.approx(ls.speed.max(), rel=1e-6)
    assert fi["peak_nominal"]["linear_velocity"] <= V_MAX * (1 + 1e-9)
    # reproduction error grows (the demo is too fast for the limit) and is reported
    assert fi["rmse_position"] > fi["rmse_position_lstsq"] and fi["rmse_growth_position"] > 0
    assert fi["rmse_growth_orientation"] is not None and np.isfinite(fi["rmse_growth_orientation"])
    # the reported RMSE is the one of a rollout against the time-scaled demonstration
    rp, _ = C.reproduction_rmse(nlp, cdmp.Demonstration.from_robotasks(DATA, index=0), KAPPA)
    assert rp == pytest.approx(fi["rmse_position"], rel=1e-9)


def test_item1_model_file_keeps_the_fit_record(nlp, tmp_path):
    p = tmp_path / "m.json"
    nlp.save(p)
    m2 = cdmp.CompositeDMP.load(p)
    assert m2.fit_info["peak_nominal"] == pytest.approx(nlp.fit_info["peak_nominal"])
    np.testing.assert_array_equal(m2.weights_orientation, nlp.weights_orientation)


# ------------------------------------------------------------------ issue item 2
@pytest.fixture(scope="module")
def envelope(lstsq):
    g = lstsq.goal_position
    return cdmp.Envelope(goal_box=(g - 0.10, g + 0.10), time_scale=(0.5, 1.0))


@pytest.fixture(scope="module")
def nlp_envelope(demo, omega_max, envelope):
    lim = cdmp.Limits(linear_velocity=V_MAX, angular_velocity=omega_max)
    return cdmp.fit(demo, n_basis=N, method="nlp", limits=lim, time_scale=KAPPA, envelope=envelope)


def test_item2_envelope_vertices_and_200_random_scenarios(lstsq, nlp_envelope, envelope, omega_max):
    m, env = nlp_envelope, envelope
    fi = m.fit_info
    assert fi["n_scenarios"] == 1 + 16
    assert fi["peak_envelope_lstsq"]["linear_velocity"] > V_MAX
    rng = np.random.default_rng(2026)
    scen = (env.vertices(lstsq.start_position, lstsq.goal_position)
            + env.sample(rng, 200, lstsq.start_position, lstsq.goal_position))
    dp_d = np.linalg.norm(lstsq.goal_position - lstsq.start_position)
    worst = {"linear_velocity": 0.0, "angular_velocity": 0.0}
    for s in scen:
        tau = s["time_scale"] * lstsq.tau_d * np.linalg.norm(s["goal_position"] - s["start_position"]) / dp_d
        peaks, _ = C.dense_peaks(m, s, 1.5 * tau, 1e-3, list(worst))      # 10x finer than the grid
        for k in worst:
            worst[k] = max(worst[k], peaks[k])
    assert worst["linear_velocity"] <= V_MAX * (1 + RTOL)
    assert worst["angular_velocity"] <= omega_max * (1 + RTOL)


def test_item2_certificate_of_the_envelope_fit_holds(lstsq, nlp_envelope, envelope, omega_max):
    """Cross-check with the independent certifier (cdmp.certify's worst-case search)."""
    from cdmp.verification.certify import certify
    lim = cdmp.Limits(linear_velocity=V_MAX, angular_velocity=omega_max)
    assert not certify(lstsq, lim, envelope).holds
    cert = certify(nlp_envelope, lim, envelope)
    assert cert.holds
    assert cert.peak["linear_velocity"] <= V_MAX and cert.peak["angular_velocity"] <= omega_max


# ------------------------------------------------------------------ issue item 3
def test_item3_qp_and_ipopt_give_the_same_weights(demo_p, lstsq_p):
    lim = cdmp.Limits(linear_velocity=V_MAX)
    qp = C.fit_constrained(lstsq_p, demo_p, lim, time_scale=KAPPA)
    nl = C.fit_constrained(lstsq_p, demo_p, lim, time_scale=KAPPA, solver="ipopt")
    assert qp.fit_info["solver"]["position"]["solver"].startswith("osqp")
    assert qp.fit_info["solver"]["position"]["exact"]
    assert nl.fit_info["solver"]["position"]["solver"] == "ipopt"
    a, b = qp.weights_position, nl.weights_position
    assert np.abs(a - b).max() <= 1e-5 * np.abs(b).max()
    assert np.abs(a - lstsq_p.weights_position).max() > 1e-2 * np.abs(b).max()   # constraint active


# ------------------------------------------------------------------ issue item 4
def test_item4_infeasible_limit_raises_with_the_smallest_feasible_peak(demo, lstsq):
    need = lstsq.rollout(time_scale=KAPPA).speed.max()
    v = need / 10
    t0 = time.perf_counter()
    with pytest.raises(cdmp.InfeasibleLimitsError) as ei:
        cdmp.fit(demo, n_basis=N, method="nlp", limits=cdmp.Limits(linear_velocity=v), time_scale=KAPPA)
    assert time.perf_counter() - t0 < 30
    e = ei.value
    assert isinstance(e, cdmp.CdmpError)
    small = e.smallest_feasible["linear_velocity"]
    assert v < small < need
    assert f"{small:.4g}" in str(e) and f"{e.feasible_time_scale:.4g}" in str(e)
    # velocities scale as 1/time_scale (test above); the margin makes it a little conservative
    assert KAPPA * small / v <= e.feasible_time_scale <= 1.05 * KAPPA * small / v
    # the number is achieved: the min-peak weights reach it on the constraint grid (dense: + margin)
    best = C.with_weights(lstsq, e.weights.reshape(3, N), lstsq.weights_orientation)
    dense = best.rollout(time_scale=KAPPA, dt=1e-3, duration=1.5 * KAPPA * lstsq.tau_d).speed.max()
    assert dense <= small * 1.01
    # the reported time scale works: the requested bound is met there (1 % above it)
    ts = 1.01 * e.feasible_time_scale
    m = cdmp.fit(demo, n_basis=N, method="nlp", limits=cdmp.Limits(linear_velocity=v), time_scale=ts)
    tr = m.rollout(time_scale=ts, dt=1e-3, duration=1.5 * ts * lstsq.tau_d)
    assert tr.speed.max() <= v * (1 + RTOL)
    # ... and the smallest peak is minimal: 1 % below it is infeasible
    with pytest.raises(cdmp.InfeasibleLimitsError):
        cdmp.fit(demo, n_basis=N, method="nlp", limits=cdmp.Limits(linear_velocity=0.99 * small),
                 time_scale=KAPPA)


# ------------------------------------------------------------------ failures and options
def test_solver_failure_raises_solver_error_with_status(demo_p, lstsq_p):
    with pytest.raises(cdmp.SolverError) as ei:
        C.fit_constrained(lstsq_p, demo_p, cdmp.Limits(linear_velocity=V_MAX), time_scale=KAPPA,
                          solver="ipopt", max_iter=1)
    assert ei.value.status == "Maximum_Iterations_Exceeded"


def test_too_small_margin_is_caught_by_the_dense_verification(demo_p, lstsq_p):
    """With the margin switched off on a coarse grid the first solution violates the bound
    between samples; the dense check tightens and re-solves: the returned weights comply."""
    m = C.fit_constrained(lstsq_p, demo_p, cdmp.Limits(linear_velocity=V_MAX), time_scale=KAPPA, dt=0.05,
                          margins={"linear_velocity": 0.0})
    assert m.fit_info["margins"] == {"linear_velocity": 0.0}
    assert m.fit_info["refinements"] >= 1
    assert m.fit_info["imposed_bounds"]["linear_velocity"] < V_MAX       # tightened by the verification
    tr = m.rollout(time_scale=KAPPA, dt=DENSE_DT, duration=1.5 * KAPPA * lstsq_p.tau_d)
    assert tr.speed.max() <= V_MAX * (1 + RTOL)


def test_verification_failure_raises_rather_than_returning_violated_weights(demo_p, lstsq_p):
    with pytest.raises(cdmp.SolverError) as ei:
        C.fit_constrained(lstsq_p, demo_p, cdmp.Limits(linear_velocity=V_MAX), time_scale=KAPPA, dt=0.05,
                          max_refinements=0, margins={"linear_velocity": 0.0})
    assert ei.value.status == "verification_failed"


def test_per_axis_box_limits(demo_p, lstsq_p):
    b = 0.15
    m = C.fit_constrained(lstsq_p, demo_p, cdmp.Limits(linear_velocity=b), time_scale=KAPPA, norm="box")
    tr = m.rollout(time_scale=KAPPA, dt=DENSE_DT, duration=1.5 * KAPPA * lstsq_p.tau_d)
    assert np.abs(tr.velocity).max() <= b * (1 + RTOL)
    assert np.abs(tr.velocity).max() >= 0.99 * b     # active
    ls = lstsq_p.rollout(time_scale=KAPPA)
    assert np.abs(ls.velocity).max() > b


def test_trajectory_weight_trades_forcing_error_for_trajectory_error(demo_p, lstsq_p):
    lim = cdmp.Limits(linear_velocity=V_MAX)
    a = C.fit_constrained(lstsq_p, demo_p, lim, time_scale=KAPPA)
    b = C.fit_constrained(lstsq_p, demo_p, lim, time_scale=KAPPA, trajectory_weight=10.0)
    assert b.fit_info["rmse_position"] < a.fit_info["rmse_position"]
    assert b.fit_info["forcing_rmse_position"] > a.fit_info["forcing_rmse_position"]


def test_trajectory_weight_orientation_part(demo, lstsq, nlp, omega_max):
    b = C.fit_constrained(lstsq, demo, cdmp.Limits(angular_velocity=omega_max), time_scale=KAPPA,
                          trajectory_weight=10.0)
    a = nlp.fit_info        # same omega bound (and a velocity bound, which does not touch W_o)
    assert b.fit_info["rmse_orientation"] < a["rmse_orientation"]
    assert b.fit_info["forcing_rmse_orientation"] > a["forcing_rmse_orientation"]
    tr = b.rollout(time_scale=KAPPA, dt=1e-3, duration=1.5 * KAPPA * b.tau_d)
    assert tr.angular_speed.max() <= omega_max * (1 + RTOL)


def test_acceleration_bound(demo_p, lstsq_p):
    ls = lstsq_p.rollout(time_scale=KAPPA)
    amax = 0.7 * np.linalg.norm(ls.acceleration, axis=1).max()
    m = C.fit_constrained(lstsq_p, demo_p, cdmp.Limits(linear_velocity=V_MAX, linear_acceleration=amax),
                          time_scale=KAPPA)
    tr = m.rollout(time_scale=KAPPA, dt=DENSE_DT, duration=1.5 * KAPPA * lstsq_p.tau_d)
    assert np.linalg.norm(tr.acceleration, axis=1).max() <= amax * (1 + RTOL)
    assert tr.speed.max() <= V_MAX * (1 + RTOL)


@pytest.mark.parametrize("kw, match", [
    (dict(limits=None), "needs limits"),
    (dict(limits=cdmp.Limits(angular_velocity=1.0)), "no orientation"),
    (dict(limits=cdmp.Limits(linear_velocity=0.2), norm="inf"), "norm"),
    (dict(limits=cdmp.Limits(linear_velocity=0.2), solver="cplex"), "solver"),
    (dict(limits=cdmp.Limits(linear_velocity=0.2), dt=0.5), "coarse"),
    (dict(limits=cdmp.Limits(linear_velocity=0.2), envelope="box"), "Envelope"),
    (dict(limits=cdmp.Limits(linear_velocity=0.2), verify_dt=0.0), "verify_dt"),
    (dict(limits=cdmp.Limits(linear_velocity=0.2), verify_dt=0.02), "verify_dt"),
    (dict(limits=cdmp.Limits(linear_velocity=0.2), horizon=0.5), "horizon"),
    (dict(limits=cdmp.Limits(linear_velocity=0.2), trajectory_weight=-1.0), "trajectory_weight"),
    (dict(limits=cdmp.Limits(linear_velocity=0.2), max_iter=0), "max_iter"),
    (dict(limits=cdmp.Limits(linear_velocity=0.2), ipopt_options="tol"), "ipopt_options"),
    (dict(limits=cdmp.Limits(linear_velocity=0.2), margins={"angular_velocity": 0.0}), "margins"),
    (dict(limits=cdmp.Limits(linear_velocity=0.2), margins={"linear_velocity": -1.0}), "margins"),
    (dict(limits=cdmp.Limits(linear_velocity=0.2), time_scale="fast"), "time_scale"),
    (dict(limits=cdmp.Limits(linear_velocity=0.2), solver="ipopt", ipopt_options={"ipopt.no_such": 1}),
     "IPOPT rejected"),
])
def test_invalid_options(demo_p, lstsq_p, kw, match):
    with pytest.raises(cdmp.InvalidParameterError, match=match):
        C.fit_constrained(lstsq_p, demo_p, **kw)


def test_options_through_cdmp_fit(demo_p):
    lim = cdmp.Limits(linear_velocity=V_MAX)
    m = cdmp.fit(demo_p, n_basis=N, method="nlp", limits=lim, time_scale=KAPPA,
                 nlp_options={"dt": 0.02, "norm": "box"})
    assert m.fit_info["grid_dt"] == 0.02 and m.fit_info["norm"] == "box"
    tr = m.rollout(time_scale=KAPPA, dt=1e-3, duration=1.5 * KAPPA * m.tau_d)
    assert np.abs(tr.velocity).max() <= V_MAX * (1 + RTOL)
    with pytest.raises(cdmp.InvalidParameterError, match="unknown constrained-fit option"):
        cdmp.fit(demo_p, n_basis=N, method="nlp", limits=lim, nlp_options={"grid": 0.01})


def test_start_box_and_rotated_goal_sample(demo, lstsq):
    """Envelope vertices over a start box plus a user sample with a rotated goal orientation."""
    p0 = lstsq.start_position
    qg = cdmp.quaternion.multiply(cdmp.quaternion.from_rotation_vector(np.array([0.0, 0.0, 0.3])),
                                  lstsq.goal_orientation)
    sample = {"goal_orientation": qg, "time_scale": 0.6}
    env = cdmp.Envelope(start_box=(p0 - 0.01, p0 + 0.01), time_scale=0.8, samples=(sample,))
    lim = cdmp.Limits(linear_velocity=0.2, angular_velocity=0.5)
    m = cdmp.fit(demo, n_basis=N, method="nlp", limits=lim, time_scale=0.8, envelope=env)
    assert m.fit_info["n_scenarios"] == 1 + 8 + 1
    assert m.fit_info["peak_envelope_lstsq"]["angular_velocity"] > 0.5
    for s in C.scenarios(m, 0.8, env):
        peaks, _ = C.dense_peaks(m, s, 1.5 * s["time_scale"] * m.tau_d * 1.2, 1e-3,
                                 ["linear_velocity", "angular_velocity"])
        assert peaks["linear_velocity"] <= 0.2 * (1 + RTOL), s["name"]
        assert peaks["angular_velocity"] <= 0.5 * (1 + RTOL), s["name"]
