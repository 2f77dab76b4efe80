"""Issue #16: on time and smooth.

- Arrival: with the default preset a run toward a new static goal is at the goal when the phase
  ends (t = tau) and stays there, on real demonstrations that start and end moving.
- Smooth goal changes: the goal filter inside the model removes the velocity and acceleration
  steps of a goal that stops, starts or jumps; a start from rest has no acceleration step.
- Presets: ``preset="paper"`` is the paper exactly (and the old behaviour the issue measured).

Every emitted-pose check differentiates the sampled positions (and quaternions) themselves, with
the arm at rest before the first sample, at dt = 1 ms: what a position-controlled arm reads.
"""

import json
from types import SimpleNamespace

import numpy as np
import pytest

import cdmp
from cdmp import quaternion as Q
from cdmp.model.params import PRESET_VALUES

from conftest import pose_differences, robotasks_path

TASKS = ("openbox", "pouring", "bottle2shelf")
FRANKA = {"a": 13.0, "j": 6500.0, "alpha": 25.0, "jerk_w": 12500.0}


def new_goal(demo, rng):
    """10 cm along a random axis, 30 degrees about a random axis (issue #16)."""
    a, r = rng.normal(size=3), rng.normal(size=3)
    g = demo.position[-1] + 0.10 * a / np.linalg.norm(a)
    qg = Q.multiply(Q.from_rotation_vector(np.radians(30) * r / np.linalg.norm(r)), demo.orientation[-1])
    return g, qg


def errors_at(tr, k, g, qg):
    return float(np.linalg.norm(tr.position[k] - g)), float(Q.angle_between(tr.orientation[k], qg))


def emitted_derivatives(tr, dt):
    """Norms of the finite differences of the emitted poses with the arm at rest before the first
    sample (:func:`conftest.pose_differences`): linear velocity, acceleration, jerk, then angular."""
    d = pose_differences(tr.position, tr.orientation, dt)
    return tuple(np.linalg.norm(x, axis=1) for part in ("linear", "angular") for x in d[part])


@pytest.fixture(scope="module")
def demos():
    return {(t, i): cdmp.Demonstration.from_robotasks(robotasks_path(t), i) for t in TASKS for i in range(9)}


@pytest.mark.parametrize("N", [10, 50])
def test_new_goals_are_reached_when_the_phase_ends(demos, N):
    """Must show 1: every demo of openbox, pouring, bottle2shelf, a new goal each: <= 1 mm and
    10 mrad at t = tau, <= 0.1 mm and 1 mrad at 1.5 tau, peak speed <= 2x the demonstration's
    scaled by the distance ratio and tau_d/tau. The paper preset misses the 1.5 tau target on
    the same runs (it is what the issue measured)."""
    rng = np.random.default_rng(16 + N)
    dt = 0.002
    worst_paper = 0.0
    for (task, i), demo in demos.items():
        g, qg = new_goal(demo, rng)
        for preset in ("cdmp", "paper") if N == 10 else ("cdmp",):
            m = cdmp.fit(demo, n_basis=N, preset=preset)
            tau = float(m.rollout(goal_position=g, goal_orientation=qg, duration=dt, dt=dt).tau[0])
            tr = m.rollout(goal_position=g, goal_orientation=qg, duration=1.5 * tau + 2 * dt, dt=dt)
            assert np.allclose(tr.tau, tau, rtol=1e-9)                      # a static goal keeps tau
            e1 = errors_at(tr, int(round(tau / dt)), g, qg)
            e15 = errors_at(tr, int(round(1.5 * tau / dt)), g, qg)
            if preset == "paper":
                worst_paper = max(worst_paper, e15[0] / 1e-4, e15[1] / 1e-3)
                continue
            assert e1[0] <= 1e-3 and e1[1] <= 10e-3, (task, i, e1)
            assert e15[0] <= 1e-4 and e15[1] <= 1e-3, (task, i, e15)
            ratio = np.linalg.norm(g - demo.position[0]) / np.linalg.norm(demo.position[-1] - demo.position[0])
            expected = np.linalg.norm(demo.velocity, axis=1).max() * ratio * demo.duration / tau
            assert tr.speed.max() <= 2 * expected, (task, i, tr.speed.max(), expected)
    if N == 10:
        assert worst_paper > 1.0       # the paper's forcing term still pushes after tau


def _task_norm(m, g, qg):
    """|W e| of the task from the model's start toward (g, qg) (paper eq. 21)."""
    e = np.concatenate([g - m.start_position, m.params.rho * Q.log_error(qg, m.start_orientation)])
    return float(np.linalg.norm(e))


def test_static_goals_arrive_by_kappa_tau_d(demos):
    """The default tau reference ("initial"): for a static goal tau = kappa tau_d min(1, |W e| /
    |W e_d|) (nearer goals faster, as in the paper; farther ones on time), so every run is at its
    goal at t = kappa tau_d (<= 1 mm, 10 mrad: what movement_primitives' DMP does); the paper's
    reference arrives after it, at tau = kappa tau_d |W e| / |W e_d|. Goals nearer and farther
    than the demonstrated one, kappa 1 and 1.5."""
    rng = np.random.default_rng(1616)
    dt = 0.002
    late = 0
    for task in TASKS:
        demo = demos[(task, 1)]
        models = {ref: cdmp.fit(demo, tau_reference=ref) for ref in ("initial", "demonstration")}
        nd = _task_norm(models["initial"], demo.position[-1], demo.orientation[-1])
        for scale, kappa in ((0.5, 1.0), (2.0, 1.0), (3.0, 1.5)):
            g = demo.position[0] + scale * (demo.position[-1] - demo.position[0]) + 0.05 * rng.normal(size=3)
            qg = Q.multiply(Q.from_rotation_vector(0.3 * rng.normal(size=3)), demo.orientation[-1])
            for ref, m in models.items():
                ratio = _task_norm(m, g, qg) / nd
                want = kappa * m.tau_d * np.clip(min(1.0, ratio) if ref == "initial" else ratio, 0.1, 10.0)
                tr = m.rollout(goal_position=g, goal_orientation=qg, time_scale=kappa, dt=dt,
                               duration=kappa * m.tau_d * max(ratio, 1.0) * 1.2)
                assert np.allclose(tr.tau, want, rtol=1e-12), (task, ref, scale, tr.tau[0], want)
                pos, ang = errors_at(tr, int(round(kappa * m.tau_d / dt)), g, qg)
                if ref == "initial":
                    assert pos <= 1e-3 and ang <= 10e-3, (task, scale, pos, ang)
                else:
                    late += pos > 1e-3
    assert late >= 3          # the paper's law: every farther goal is still on its way at kappa tau_d


def test_a_goal_moving_away_still_slows_the_motion(demos):
    """With the "initial" reference a goal that moves away from where it was at the start raises
    tau as in the paper: tau_a = kappa tau_d |W e(t)| / max(|W e_d|, |W e(0)|), followed through
    tau' = -gamma (tau - tau_a) + tau_a'; the motion still reaches the goal where it stops."""
    demo = demos[("pouring", 2)]
    m = cdmp.fit(demo)
    g0 = demo.position[0] + 2.0 * (demo.position[-1] - demo.position[0])     # farther than demonstrated
    v = 0.1 * (g0 - demo.position[0]) / np.linalg.norm(g0 - demo.position[0])
    dt, T = 0.002, 2.0
    tr = m.rollout(goal_position=g0, goal_orientation=demo.orientation[-1], goal_velocity=v,
                   goal_motion_duration=T, dt=dt, duration=T + 3 * m.tau_d)
    n0 = _task_norm(m, g0, demo.orientation[-1])
    assert abs(tr.tau[0] - m.tau_d) <= 1e-12 * m.tau_d            # on time for the start's task
    g_end = g0 + T * v
    assert tr.tau[-1] == pytest.approx(m.tau_d * _task_norm(m, g_end, demo.orientation[-1]) / n0, rel=1e-3)
    assert tr.tau[-1] > 1.03 * m.tau_d                            # (|W e| is mostly the pour's rotation)
    assert np.linalg.norm(tr.position[-1] - g_end) <= 1e-3


def test_boundary_conditions_hold_on_the_reproduction(demos):
    """The fitted reproduction (from rest, the demonstration's goal and tau_d) has zero
    acceleration at its first sample and is at the goal at rest from t = tau_d on, to rounding;
    the forcing term is exactly 0 there (finite gate)."""
    demo = demos[("pouring", 3)]
    m = cdmp.fit(demo, n_basis=10)
    dt = 1e-3
    tr = m.rollout(dt=dt, duration=1.3 * demo.duration)
    k = int(round(demo.duration / dt))
    assert np.linalg.norm(tr.position[k:] - demo.position[-1], axis=1).max() <= 1e-9
    assert Q.angle_between(tr.orientation[k:], demo.orientation[-1]).max() <= 1e-9
    assert np.abs(tr.velocity[k:]).max() <= 1e-9 and np.abs(tr.angular_velocity[k:]).max() <= 1e-8
    fp, fo = m.forcing(m.phase(tr.t[k:]))
    assert np.abs(fp).max() <= 1e-12 and np.abs(fo).max() <= 1e-12
    # from rest: no acceleration at t = 0 (the paper's fit starts with one)
    assert np.linalg.norm(tr.acceleration[0]) <= 1e-9 and np.linalg.norm(tr.angular_acceleration[0]) <= 1e-8
    paper = cdmp.fit(demo, n_basis=10, preset="paper").rollout(dt=dt, duration=dt)
    assert np.linalg.norm(paper.acceleration[0]) > 1e-3


def test_every_reproduction_from_rest_is_within_a_franka_jerk_limit(demos):
    """Must show 2 (second half): no planner limit set, dt = 1 ms, at rest before the start."""
    for (task, i), demo in demos.items():
        tr = cdmp.fit(demo).rollout(dt=1e-3, duration=1.2 * demo.duration)
        _, a, j, _, al, jw = emitted_derivatives(tr, 1e-3)
        assert j.max() <= FRANKA["j"] and a.max() <= FRANKA["a"], (task, i, j.max())
        assert jw.max() <= FRANKA["jerk_w"] and al.max() <= FRANKA["alpha"], (task, i, jw.max())


@pytest.mark.parametrize("task", TASKS)
def test_a_goal_that_moves_then_stops_causes_no_acceleration_spike(demos, task):
    """Must show 2: the paper's Fig. 4 situation on a real demonstration (the goal moves at
    5 cm/s and turns at 0.1 rad/s for 2 s, then stops): the emitted poses' acceleration stays
    <= 2 m/s^2 and the jerk within a Franka's limits at dt = 1 ms, and the goal is reached to
    1 mm. Without the goal filter (the paper) the stop is a velocity step: ~50 m/s^2."""
    demo = demos[(task, 0)]
    dt = 1e-3
    kw = dict(goal_velocity=[0.0, 0.05, 0.0], goal_angular_velocity=[0.0, 0.0, 0.1], goal_motion_duration=2.0,
              dt=dt)
    g_end = demo.position[-1] + [0.0, 0.1, 0.0]
    q_end = Q.multiply(Q.from_rotation_vector([0.0, 0.0, 0.2]), demo.orientation[-1])
    peaks = {}
    for preset in ("cdmp", "paper"):
        m = cdmp.fit(demo, preset=preset)
        tr = m.rollout(duration=2.0 + 2.5 * demo.duration, **kw)
        _, a, j, _, al, jw = emitted_derivatives(tr, dt)
        peaks[preset] = a.max()
        if preset == "cdmp":
            assert a.max() <= 2.0 and j.max() <= FRANKA["j"], (a.max(), j.max())
            assert al.max() <= FRANKA["alpha"] and jw.max() <= FRANKA["jerk_w"], (al.max(), jw.max())
            assert np.linalg.norm(tr.position[-1] - g_end) <= 1e-3
            assert Q.angle_between(tr.orientation[-1], q_end) <= 1e-3
            # the model's reported acceleration is that of its poses (the filtered goal's included)
            k = slice(5, None)
            fd = np.diff(tr.velocity, axis=0)[k] / dt
            assert np.abs(fd - tr.acceleration[k][: fd.shape[0]]).max() <= 0.02 * max(a.max(), 1e-3)
    assert peaks["paper"] > 10.0 * peaks["cdmp"]


def test_goal_filter_is_the_analytic_third_order_filter():
    """A goal that jumps by d at t = 0 (tau fixed): the filtered goal follows
    d (1 - e^{-wt} (1 + wt + (wt)^2/2)), w = a_g / tau, for position and for a rotation about a
    fixed axis; a goal moving at constant velocity is followed without lag."""
    t = np.linspace(0.0, 3.0, 301)
    p = np.stack([0.2 * np.sin(np.pi * t / 3), 0.1 * t, 0 * t], 1)
    qd = Q.from_rotation_vector(np.stack([0 * t, 0 * t, 0.4 * t / 3], 1))
    m = cdmp.fit(cdmp.Demonstration(t, p, qd), tau_adaptation=False, goal_filter=15.0)
    st = m.structure
    S, G = st.state, st.goal
    dt, n = 1e-3, 2000
    g0, q0 = m.goal_position, m.goal_orientation
    d, ang = np.array([0.03, -0.02, 0.01]), 0.3
    P = m.param_vector()
    u0 = G.pack(position=g0, velocity=np.zeros(3), orientation=q0, angular_velocity=np.zeros(3))
    (s,) = m.compiled("init_state")(np.concatenate([m.start_position, m.start_orientation]), np.zeros(6), u0, P)
    q1 = Q.multiply(Q.from_rotation_vector([ang, 0, 0]), q0)
    U = np.tile(G.pack(position=g0 + d, velocity=np.zeros(3), orientation=q1, angular_velocity=np.zeros(3))[:, None],
                (1, n))
    _, _, X = m.roll(np.asarray(s).ravel(), U, dt, P, states=True)
    w = 15.0 / (m.tau_d)
    tt = np.arange(n) * dt
    shape = 1 - np.exp(-w * tt) * (1 + w * tt + (w * tt) ** 2 / 2)
    assert np.abs(X[S["g_f"]].T - (g0 + shape[:, None] * d)).max() <= 1e-9
    qf = X[S["qg_f"]].T
    got = np.array([Q.log_error(qf[k] / np.linalg.norm(qf[k]), q0)[0] for k in range(0, n, 50)])
    assert np.abs(got - ang * shape[::50]).max() <= 1e-8
    # constant goal velocity from the start: no lag
    tr = m.rollout(goal_velocity=[0.02, 0.0, 0.01], goal_angular_velocity=[0, 0.05, 0], dt=dt, duration=2.0)
    U = m.goal_sequence(tr.t, g0, q0, np.array([0.02, 0.0, 0.01]), np.array([0, 0.05, 0]), None, dt)
    Y, _, X = m.roll(np.asarray(m.compiled("init_state")(
        np.concatenate([m.start_position, m.start_orientation]), np.zeros(6), U[:, 0], P)[0]).ravel(), U, dt, P,
        states=True)
    assert np.abs(X[S["g_f"]] - U[G["position"]]).max() <= 1e-12
    assert Q.angle_between(X[S["qg_f"]].T, U[G["orientation"]].T).max() <= 1e-9


def test_presets():
    """preset="paper" is the paper's fit exactly; explicit arguments override a preset; a model
    file written before the gate and the goal filter existed loads as the paper's model."""
    t = np.linspace(0.0, 2.0, 201)
    demo = cdmp.Demonstration(t, np.stack([0.3 * t, 0.1 * np.sin(t), 0 * t], 1))
    paper = cdmp.fit(demo, preset="paper")
    explicit = cdmp.fit(demo, preset="cdmp", **{k: v for k, v in PRESET_VALUES["paper"].items()})
    assert paper.params == explicit.params
    assert np.array_equal(paper.weights_position, explicit.weights_position)
    assert (paper.params.spatial_scaling, paper.params.gating, paper.params.goal_filter) == ("diagonal", "phase", 0)
    assert paper.fit_info["objective"] == "forcing" and not paper.fit_info["boundary"]
    default = cdmp.fit(demo)
    assert default.fit_info["preset"] == "cdmp" and default.fit_info["boundary"]
    assert cdmp.fit(demo, preset="paper", spatial_scaling="rotation").params.spatial_scaling == "rotation"
    assert paper.params.tau_reference == "demonstration" and default.params.tau_reference == "initial"
    d = paper.to_dict()
    for k in ("gating", "goal_filter", "tau_reference"):
        del d["params"][k]
    old = cdmp.CompositeDMP.from_dict(json.loads(json.dumps(d)))
    assert old.params == paper.params


@pytest.mark.parametrize("kw,match", [(dict(preset="fast"), "preset"),
                                      (dict(n_basis=4), "n_basis >= 6"),
                                      (dict(boundary="yes"), "boundary"),
                                      (dict(goal_filter=-1.0), "goal_filter"),
                                      (dict(gating="finite", basis="plain"), "gating"),
                                      (dict(gating="soft"), "gating"),
                                      (dict(tau_reference="goal"), "tau_reference")])
def test_bad_preset_arguments(kw, match):
    t = np.linspace(0.0, 1.0, 101)
    demo = cdmp.Demonstration(t, np.stack([t, t**2, 0 * t], 1))
    with pytest.raises(cdmp.InvalidParameterError, match=match):
        cdmp.fit(demo, **kw)


def test_planner_goal_jump_is_smooth(demos):
    """A goal that jumps by 10 cm and 0.3 rad mid-motion, through the planner without limits: the
    emitted poses keep a Franka's acceleration and jerk limits at dt = 1 ms with the goal filter;
    the paper's DMP (re-synced at the jump, so the pose does not jump) steps its acceleration."""
    demo = demos[("openbox", 0)]
    dt, n, k_jump = 1e-3, 4000, 1500
    g2 = demo.position[-1] + [0.1, 0.0, 0.0]
    q2 = Q.multiply(Q.from_rotation_vector([0.0, 0.3, 0.0]), demo.orientation[-1])
    jerk = {}
    for preset in ("cdmp", "paper"):
        m = cdmp.fit(demo, preset=preset)
        pl = cdmp.Planner(m, None, dt=dt, filter="none", time_scale=0.5)
        pl.reset(m.start_position, m.start_orientation)
        refs = [pl.step(*((m.goal_position, m.goal_orientation) if k < k_jump else (g2, q2))) for k in range(n)]
        run = SimpleNamespace(position=np.array([r.position for r in refs]),
                              orientation=np.array([r.orientation for r in refs]))
        _, a, j, _, al, jw = emitted_derivatives(run, dt)
        jerk[preset] = j.max()
        if preset == "cdmp":
            assert a.max() <= FRANKA["a"] and j.max() <= FRANKA["j"], (a.max(), j.max())
            assert al.max() <= FRANKA["alpha"] and jw.max() <= FRANKA["jerk_w"], (al.max(), jw.max())
    assert jerk["paper"] > 10 * jerk["cdmp"]


def test_problem_file_preset(tmp_path):
    """``[dmp] preset`` selects the preset; ``[fit] boundary`` and ``[dmp] tau_reference``
    override it; an unknown reference is refused with the choices."""
    from cdmp.app.fit_stage import fit_stage
    from cdmp.app.problem import builtin_problem
    for sets, want in ((["dmp.preset=\"paper\""], ("diagonal", False, "demonstration")),
                       ([], ("rotation", True, "initial")),
                       (["dmp.preset=\"paper\"", "fit.boundary=true"], ("diagonal", True, "demonstration")),
                       (["dmp.tau_reference=\"demonstration\""], ("rotation", True, "demonstration"))):
        p = builtin_problem("paper_fig4", sets)
        model, section = fit_stage(p, p.load_demonstration())
        got = (model.params.spatial_scaling, model.fit_info["boundary"], model.params.tau_reference)
        assert got == want, sets
    with pytest.raises(cdmp.ProblemError, match="tau_reference.*initial"):
        builtin_problem("paper_fig4", ["dmp.tau_reference=\"goal\""])
