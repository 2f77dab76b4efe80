"""The constrained fit honours the whole envelope (issue #14), on the real pouring demonstration.

What is shown here:
- goals moving at up to ``goal_speed`` in any direction and for any time up to the horizon: dense
  rollouts (10x finer than the constraint grid) along 40 seeded directions and durations stay
  within the limit, where the lstsq weights do not, and ``cdmp.certify`` agrees;
- goal orientations anywhere in the ``goal_rotation`` cone: the same for the angular limit;
- an infeasible angular limit raises InfeasibleLimitsError whose time scale, refitted at 1.01x,
  meets the limit;
- fit and certificate agree over envelopes that mix boxes, time-scale ranges, moving and
  rotating goals and acceleration limits;
- weights that fail the envelope check are refused, with the task that failed in the message;
- the envelope check's coarse grid (``check_dt``, default 2 dt): ranking the check's points on
  rollouts twice as coarse as the constraint grid gives the same verdict and the same weights as
  ranking them at the grid itself (the slow path); the rechecks at ``verify_dt`` decide in both.
"""

import numpy as np
import pytest

import cdmp
from cdmp import quaternion as Q
from cdmp.fitting.constrained.problem import MAX_GRID_DT, check_options

from conftest import robotasks_path

DATA = robotasks_path("pouring")
N = 10
KAPPA = 0.5
RTOL = 1e-6
DENSE_DT = 1e-3          # 10x finer than the constraint grid (dt = 0.01)
SPEED = 0.05             # m/s, the goal speed
ROTATION = 0.3           # rad
SAME = 1e-12             # relative: the same weights (the same tasks added, the same solves)


@pytest.fixture(scope="module")
def demo():
    return cdmp.Demonstration.from_robotasks(DATA, index=0)


@pytest.fixture(scope="module")
def lstsq(demo):
    return cdmp.fit(demo, n_basis=N)


@pytest.fixture(scope="module")
def peaks(lstsq):
    tr = lstsq.rollout(time_scale=KAPPA)
    return {"v": float(tr.speed.max()), "w": float(tr.angular_speed.max()),
            "a": float(np.linalg.norm(tr.acceleration, axis=1).max())}


def _directions(rng, n):
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _moving_goal_peak(model, rng, n=40):
    """Largest speed over ``n`` seeded goal directions (full speed) and motion times."""
    worst = 0.0
    for d in _directions(rng, n):
        T = rng.uniform(0.2, 1.5) * KAPPA * model.tau_d
        tr = model.rollout(time_scale=KAPPA, dt=DENSE_DT, duration=1.5 * KAPPA * model.tau_d + T,
                           goal_velocity=SPEED * d, goal_motion_duration=T)
        worst = max(worst, float(tr.speed.max()))
    return worst


def _rotated_goal_peak(model, rng, n=40):
    """Largest angular speed over ``n`` seeded goal orientations in the cone (half on its boundary)."""
    worst = 0.0
    for i, d in enumerate(_directions(rng, n)):
        angle = ROTATION if i % 2 == 0 else rng.uniform(0, ROTATION)
        qg = Q.multiply(Q.from_rotation_vector(angle * d), model.goal_orientation)
        tr = model.rollout(time_scale=KAPPA, dt=DENSE_DT, goal_orientation=qg)
        worst = max(worst, float(tr.angular_speed.max()))
    return worst


@pytest.fixture(scope="module")
def speed_fit(demo, peaks):
    lim = cdmp.Limits(linear_velocity=0.93 * peaks["v"])
    env = cdmp.Envelope(goal_speed=SPEED, time_scale=KAPPA)
    return cdmp.fit(demo, n_basis=N, method="nlp", time_scale=KAPPA, limits=lim, envelope=env), lim, env


def test_item1_moving_goals_stay_within_the_limit_and_certify_agrees(lstsq, speed_fit):
    model, lim, env = speed_fit
    v = lim.linear_velocity
    assert _moving_goal_peak(lstsq, np.random.default_rng(1)) > v * 1.02      # the limit binds
    assert _moving_goal_peak(model, np.random.default_rng(1)) <= v * (1 + RTOL)
    info = model.fit_info["envelope_check"]
    assert info["worst_ratio"] <= 1 + 1e-9 and info["rounds"][-1]["final"]
    names = model.fit_info["scenario_names"]
    assert sum(s.startswith("goal_speed") for s in names) >= 4          # the derived moving-goal tasks
    cert = cdmp.certify(model, lim, env)
    assert cert.holds, cert.verdict
    assert not cdmp.certify(lstsq, lim, env).holds            # and certify sees the lstsq violation


def test_item2_rotated_goals_stay_within_the_angular_limit_and_certify_agrees(demo, lstsq, peaks):
    lim = cdmp.Limits(angular_velocity=0.9 * peaks["w"])
    env = cdmp.Envelope(goal_rotation=ROTATION, time_scale=KAPPA)
    model = cdmp.fit(demo, n_basis=N, method="nlp", time_scale=KAPPA, limits=lim, envelope=env)
    w = lim.angular_velocity
    assert _rotated_goal_peak(lstsq, np.random.default_rng(2)) > w * 1.02
    assert _rotated_goal_peak(model, np.random.default_rng(2)) <= w * (1 + RTOL)
    assert model.fit_info["solver"]["orientation"]["status"] == "Solve_Succeeded"
    cert = cdmp.certify(model, lim, env)
    assert cert.holds, cert.verdict


def test_item3_infeasible_angular_limit_says_the_time_scale_that_works(demo, peaks):
    lim = cdmp.Limits(angular_velocity=0.1 * peaks["w"])
    with pytest.raises(cdmp.InfeasibleLimitsError) as ei:
        cdmp.fit(demo, n_basis=N, method="nlp", time_scale=KAPPA, limits=lim)
    e = ei.value
    assert e.limit == "angular_velocity" and "time_scale >=" in str(e)
    smallest = e.smallest_feasible["angular_velocity"]
    assert lim.angular_velocity < smallest < peaks["w"]
    k = 1.01 * e.feasible_time_scale
    assert k > KAPPA
    model = cdmp.fit(demo, n_basis=N, method="nlp", time_scale=k, limits=lim)
    assert model.rollout(time_scale=k, dt=1e-4).angular_speed.max() <= lim.angular_velocity * (1 + RTOL)


@pytest.mark.parametrize("case", ["box_speed_acceleration", "all_parts"])
def test_fit_and_certificate_agree(demo, lstsq, peaks, case):
    g = lstsq.goal_position
    if case == "box_speed_acceleration":
        env = cdmp.Envelope(goal_box=(g - 0.02, g + 0.02), time_scale=(KAPPA, 0.7), goal_speed=0.03)
        lim = cdmp.Limits(linear_velocity=0.9 * peaks["v"], linear_acceleration=0.9 * peaks["a"])
    else:
        env = cdmp.Envelope(goal_box=(g - 0.02, g + 0.02), goal_rotation=0.2, time_scale=(KAPPA, 0.7),
                            goal_speed=0.03)
        lim = cdmp.Limits(linear_velocity=0.9 * peaks["v"], angular_velocity=0.9 * peaks["w"])
    assert not cdmp.certify(lstsq, lim, env).holds
    # the default preset (rotation spatial scaling): the peak acceleration of a moving goal is at
    # t = 0 along a goal-velocity direction only a per-limit search finds
    assert lstsq.params.spatial_scaling == "rotation"
    model = cdmp.fit(demo, n_basis=N, method="nlp", time_scale=KAPPA, limits=lim, envelope=env)
    cert = cdmp.certify(model, lim, env)
    assert cert.holds, (cert.verdict, cert.peak)
    assert model.fit_info["envelope_check"]["worst_ratio"] <= 1 + 1e-9
    for k, b in lim.items():
        assert cert.sampled_peak[k] <= b


def test_goal_faster_than_the_limit_is_infeasible(demo, peaks):
    lim = cdmp.Limits(linear_velocity=0.04)
    with pytest.raises(cdmp.InfeasibleLimitsError, match="goal_speed"):
        cdmp.fit(demo, n_basis=N, method="nlp", time_scale=KAPPA, limits=lim,
                 envelope=cdmp.Envelope(goal_speed=0.05))


def test_moving_goal_samples_are_constraints(demo, lstsq, peaks):
    """An envelope sample with a goal velocity was refused before; now it is one more scenario."""
    lim = cdmp.Limits(linear_velocity=0.95 * peaks["v"])
    d = np.array([0.0, -1.0, 0.0])
    env = cdmp.Envelope(time_scale=KAPPA, samples=({"goal_velocity": 0.04 * d, "goal_motion_duration": 3.0},))
    model = cdmp.fit(demo, n_basis=N, method="nlp", time_scale=KAPPA, limits=lim, envelope=env)
    tr = model.rollout(time_scale=KAPPA, dt=DENSE_DT, duration=10.0, goal_velocity=0.04 * d, goal_motion_duration=3.0)
    assert tr.speed.max() <= lim.linear_velocity * (1 + RTOL)


def test_weights_that_fail_the_envelope_check_are_refused(demo, peaks):
    lim = cdmp.Limits(linear_velocity=0.93 * peaks["v"])
    env = cdmp.Envelope(goal_speed=SPEED, time_scale=KAPPA)
    with pytest.raises(cdmp.SolverError, match="goal_velocity") as ei:
        # no derived scenario is allowed to be added: the first solve misses the worst direction
        cdmp.fit(demo, n_basis=N, method="nlp", time_scale=KAPPA, limits=lim, envelope=env,
                 nlp_options={"exchange_rounds": 0}, spatial_scaling="diagonal")
    assert ei.value.status == "envelope_check_failed"


def test_a_check_that_looks_for_tasks_stops_early_and_still_finds_them(lstsq, peaks):
    """``early`` (the exchange rounds before the deciding check) ends a limit's search once a start
    converged over the limit: fewer rollouts, the same verdict, a violating task to add."""
    from cdmp.fitting.constrained.probe import probe_envelope
    env = cdmp.Envelope(goal_speed=SPEED, time_scale=KAPPA)
    lim = {"linear_velocity": 0.93 * peaks["v"]}
    # (a budget in which the first start converges: 120 rollouts are not enough this far over)
    full = probe_envelope(lstsq, env, lim, "euclidean", 1.5, 0.01, DENSE_DT, 32, 400)
    early = probe_envelope(lstsq, env, lim, "euclidean", 1.5, 0.01, DENSE_DT, 32, 400, early=True)
    assert full.worst > 1 + 1e-6 and early.worst > 1 + 1e-6
    assert early.n_searched < full.n_searched / 2
    assert early.n_sampled == full.n_sampled


def test_violating_tasks_that_differ_only_in_when_the_goal_stops_are_added_once():
    """The same task up to its peak (the same dense peaks, only the goal's stop differs) is one
    constraint where it binds; another goal velocity, or other peaks, are kept."""
    from cdmp.fitting.constrained.driver import _distinct
    from cdmp.fitting.constrained.probe import Probe
    base = {"start_position": np.zeros(3), "goal_position": np.ones(3), "time_scale": 0.5,
            "goal_velocity": np.array([0.0, 0.05, 0.0])}
    sc = [{**base, "goal_motion_duration": 7.5, "name": "a"}, {**base, "goal_motion_duration": 6.0, "name": "b"},
          {**base, "goal_motion_duration": 5.0, "name": "c"},
          {**base, "goal_velocity": np.array([0.05, 0.0, 0.0]), "goal_motion_duration": 7.5, "name": "d"}]
    pk = [{"linear_velocity": 0.3}, {"linear_velocity": 0.3}, {"linear_velocity": 0.3 * (1 + 1e-9)},
          {"linear_velocity": 0.3}]
    pr = Probe(sc, pk, [1.01] * 4, 0, 0, 0)
    kept = _distinct(list(zip(pr.ratios, pr.scenarios)), pr)
    assert [s["name"] for s in kept] == ["a", "c", "d"]


# --------------------------------------------------------------------------- check_dt
def _cases(lstsq, peaks):
    g = lstsq.goal_position
    return {
        "goal_speed": (cdmp.Envelope(goal_speed=0.05, time_scale=KAPPA),
                       cdmp.Limits(linear_velocity=0.93 * peaks["v"])),
        "box_speed": (cdmp.Envelope(goal_box=(g - 0.02, g + 0.02), time_scale=KAPPA, goal_speed=0.05),
                      cdmp.Limits(linear_velocity=0.93 * peaks["v"], angular_velocity=0.9 * peaks["w"])),
    }


@pytest.mark.parametrize("case", ["goal_speed", "box_speed"])
def test_coarse_check_gives_the_verdict_and_weights_of_the_check_at_the_grid(demo, lstsq, peaks, case):
    env, lim = _cases(lstsq, peaks)[case]
    fits = {}
    for name, opts in (("default", {}), ("at dt", {"check_dt": 0.01})):
        fits[name] = cdmp.fit(demo, n_basis=N, method="nlp", time_scale=KAPPA, limits=lim, envelope=env,
                              nlp_options=opts)
    a, b = fits["default"], fits["at dt"]
    ea, eb = a.fit_info["envelope_check"], b.fit_info["envelope_check"]
    # the same verdict, reached the same way: rounds, tasks added, worst dense ratio per round
    assert len(ea["rounds"]) == len(eb["rounds"]) and ea["added_scenarios"] == eb["added_scenarios"]
    assert [r["worst_ratio"] for r in ea["rounds"]] == pytest.approx([r["worst_ratio"] for r in eb["rounds"]],
                                                                      rel=SAME)
    assert a.fit_info["scenario_names"] == b.fit_info["scenario_names"]
    for wa, wb in ((a.weights_position, b.weights_position), (a.weights_orientation, b.weights_orientation)):
        assert np.abs(wa - wb).max() <= SAME * np.abs(wb).max()
    for k in lim.items():
        assert a.fit_info["peak_envelope"][k[0]] <= k[1] * (1 + 1e-9)


def test_check_dt_is_validated(demo, lstsq, peaks):
    env, lim = _cases(lstsq, peaks)["goal_speed"]

    def opts(**kw):
        return check_options(lstsq, demo, lim, KAPPA, env, {}, dt=kw.pop("dt", 0.01), horizon=1.5,
                             trajectory_weight=0.0, ridge=None, norm="euclidean", solver="auto", verify_dt=None,
                             tol=1e-9, max_refinements=4, max_iter=500, ipopt_options=None, margins=None,
                             **kw)[2]

    assert opts().check_dt == 0.02
    assert opts(dt=0.04).check_dt == 0.04          # 2 dt would be coarser than MAX_GRID_DT
    assert opts(check_dt=0.03).check_dt == pytest.approx(0.03)
    for bad in (0.015, 0.005, 2 * MAX_GRID_DT, -0.01):
        with pytest.raises(cdmp.InvalidParameterError, match="check_dt"):
            opts(check_dt=bad)
