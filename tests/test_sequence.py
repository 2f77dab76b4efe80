"""Sequences of primitives (issue #22, the "Sequences" half): cdmp.Sequence executed by cdmp.Planner.

Two real RoboTasks9 primitives -- the reach of "pan2stove" to where the pour starts, then
"pouring" -- chained with a moving intermediate goal: the executed reference keeps the contract
and every bound on the emitted poses (finite differences, at rest before the first step) across
the switch, passes the intermediate goal within the switch radius (the documented tolerance:
``Sequence.switch_radius`` / ``switch_angle``), reaches the final goal (<= 1 mm) sooner than the
same sequence with ``stop=True``. Plus: mismatched models are refused, ``stop=True`` stops, a goal
given to ``step`` overrides the sequence's, and the problem file runs through ``cdmp solve``.
"""

import json
import pathlib

import numpy as np
import pytest

import cdmp
from cdmp import quaternion as Q
from cdmp.app import cli
from cdmp.model.trajectory import Trajectory
from cdmp.online.sequence import REST_SPEED, STOP_TOLERANCE, SequencePlanner

from conftest import assert_solve_refuses, pose_differences, position_only_pair, robotasks_path

ROOT = pathlib.Path(__file__).resolve().parents[1]
PROBLEM = ROOT / "problems" / "robotasks_reach_pour_sequence.toml"
EPS = np.finfo(float).eps
DT = 0.001
#: the final goal counts as reached within these (m, rad), as the report's goal_reached
GOAL_TOL, GOAL_ANGLE_TOL = 1e-3, 1e-3
#: a Panda-safe set of bounds whose acceleration and jerk parts bind on these demonstrations
LIMITS = cdmp.Limits(linear_velocity=0.25, angular_velocity=1.0, linear_acceleration=1.0,
                     angular_acceleration=5.0, linear_jerk=20.0, angular_jerk=100.0)
#: the intermediate goal moves at this velocity (m/s) for GOAL_MOTION s from the start
GOAL_VELOCITY, GOAL_MOTION = np.array([0.0, 0.015, 0.0]), 6.0


@pytest.fixture(scope="module")
def models():
    """reach (pan2stove demo 0) and pour (pouring demo 0), 10 s each."""
    return [cdmp.fit(cdmp.Demonstration.from_robotasks(robotasks_path(t), index=0), n_basis=20)
            for t in ("pan2stove", "pouring")]


def goals_of(models):
    """The reach ends where the pour's demonstration starts; the pour ends at its own goal."""
    reach, pour = models
    return [(pour.start_position, pour.start_orientation), (pour.goal_position, pour.goal_orientation)]


def run(models, stop=False, seconds=30.0, goal_velocity=GOAL_VELOCITY, goal_motion=GOAL_MOTION,
        override=None, limits=LIMITS, **seq_kw):
    """Step a sequence planner for ``seconds``: references, the goal given per step, the planner.
    The intermediate goal moves (given to ``step``, velocity included) while segment 0 is active;
    afterwards ``step()`` gets no goal (the sequence's own)."""
    goals = goals_of(models)
    seq = cdmp.Sequence(models, goals, stop=stop, **seq_kw)
    planner = cdmp.Planner(seq, limits=limits, dt=DT)
    planner.reset(models[0].start_position, models[0].start_orientation)
    g0 = goals[0][0] if override is None else override
    refs, G = [], []
    for k in range(int(round(seconds / DT))):
        if planner.segment == 0:
            t = k * DT
            g = g0 + goal_velocity * min(t, goal_motion)
            ref = planner.step(g, goals[0][1], goal_velocity=goal_velocity if t < goal_motion else np.zeros(3))
        else:
            g = goals[planner.segment][0]
            ref = planner.step()
        refs.append(ref)
        G.append(g)
    return refs, np.array(G), planner


def arrays(refs):
    return (np.array([r.position for r in refs]), np.array([r.orientation for r in refs]),
            np.array([r.velocity for r in refs]), np.array([r.angular_velocity for r in refs]),
            np.array([r.segment for r in refs]))


def rounding(P, order):
    return 4.0 * 2 ** order * EPS * max(1.0, np.abs(P).max()) / DT ** order


def check_emitted(refs, limits):
    """The contract and every bound on the emitted poses' first, second and third differences;
    returns the peaks and the per-step linear acceleration norms."""
    P, Qs, V, W, _ = arrays(refs)
    gap = np.linalg.norm(P[1:] - (P[:-1] + DT * V[:-1]), axis=1)
    assert gap.max() <= 1e-12 * limits.linear_velocity * DT + 2 * EPS * np.abs(P).max(), gap.max()
    ang = Q.angle_between(Qs[1:], Q.multiply(Q.from_rotation_vector(DT * W[:-1]), Qs[:-1]))
    assert ang.max() <= 1e-12 * limits.angular_velocity * DT + 1e-14, ang.max()
    assert np.min(np.sum(Qs[1:] * Qs[:-1], axis=1)) >= 0.0
    names = {"linear": ("linear_velocity", "linear_acceleration", "linear_jerk"),
             "angular": ("angular_velocity", "angular_acceleration", "angular_jerk")}
    peaks, norms = {}, {}
    for part, series in pose_differences(P, Qs, DT).items():
        for order, (name, s) in enumerate(zip(names[part], series), start=1):
            n = np.linalg.norm(s, axis=1)
            peaks[name], norms[name] = n.max(), n
            slack = rounding(P, order) * (1.0 if part == "linear" else 4.0)
            if getattr(limits, name) is not None:
                assert n.max() <= getattr(limits, name) * (1 + 1e-9) + slack, (name, n.max())
    return peaks, norms


def total_time(refs, goal):
    """s from the start until the pose stays within GOAL_TOL / GOAL_ANGLE_TOL of the final goal."""
    P, Qs, *_ = arrays(refs)
    out = (np.linalg.norm(P - goal[0], axis=1) > GOAL_TOL) | (Q.angle_between(Qs, goal[1]) > GOAL_ANGLE_TOL)
    assert not out[-1], "the final goal is not reached"
    return (np.flatnonzero(out)[-1] + 1) * DT


# --------------------------------------------------------------------------- must show 2
def test_two_real_primitives_with_a_moving_intermediate_goal(models):
    refs, G, planner = run(models)
    P, Qs, V, W, seg = arrays(refs)
    # one switch, segment 0 then 1, and the reported time is the sequence's
    assert len(planner.switches) == 1 and isinstance(planner, cdmp.Planner)
    ks = int(np.flatnonzero(seg == 1)[0])
    assert np.all(seg[:ks] == 0) and np.all(seg[ks:] == 1)
    assert refs[ks].t == pytest.approx(ks * DT) and planner.switches[0]["t"] == pytest.approx(ks * DT)
    # the arm did not halt: it passed the intermediate goal moving, and never came to rest around the
    # switch (the pour reverses the reach's direction, so its speed dips ~0.4 s later; measured 2.9 mm/s)
    speed = np.linalg.norm(np.diff(P, axis=0), axis=1) / DT
    assert speed[ks - 50:ks + 50].min() > 10 * REST_SPEED
    assert speed[ks - 1000:ks + 1000].min() > REST_SPEED
    # the contract and every bound on the emitted poses, all steps (the switch included)
    peaks, norms = check_emitted(refs, LIMITS)
    # continuous velocity: the twist steps at the switch by at most a_max dt
    assert np.linalg.norm(V[ks] - V[ks - 1]) <= LIMITS.linear_acceleration * DT * (1 + 1e-9)
    assert np.linalg.norm(W[ks] - W[ks - 1]) <= LIMITS.angular_acceleration * DT * (1 + 1e-9)
    # the acceleration before and after the switch (second differences at ks - 1, ks, ks + 1)
    assert norms["linear_acceleration"][ks - 2:ks + 2].max() <= LIMITS.linear_acceleration * (1 + 1e-9) + 1e-6
    # the intermediate goal (moving: the goal given at each step) was passed within the radius
    seq = planner.sequence
    d = np.linalg.norm(P[1:ks + 1] - G[:ks], axis=1)          # pose after each segment-0 step vs its goal
    assert d.min() <= seq.switch_radius[0] and planner.switches[0]["distance"] <= seq.switch_radius[0]
    assert planner.switches[0]["angle"] <= seq.switch_angle[0]
    assert np.linalg.norm(G[ks - 1] - goals_of(models)[0][0]) > seq.switch_radius[0]    # the goal had moved
    # the final goal reached <= 1 mm, sooner than stop-and-go
    final = goals_of(models)[1]
    assert np.linalg.norm(P[-1] - final[0]) <= GOAL_TOL and Q.angle_between(Qs[-1], final[1]) <= GOAL_ANGLE_TOL
    t_seq = total_time(refs, final)
    refs_stop, _, planner_stop = run(models, stop=[True, False])
    check_emitted(refs_stop, LIMITS)
    t_stop = total_time(refs_stop, final)
    assert t_seq < t_stop, (t_seq, t_stop)
    assert planner_stop.switches[0]["t"] > planner.switches[0]["t"]


def test_goal_still_moving_at_the_switch(models):
    """The intermediate goal moves through the switch (1 cm/s, never stops while segment 0 runs)."""
    v = np.array([0.0, 0.01, 0.0])
    refs, G, planner = run(models, goal_velocity=v, goal_motion=np.inf)
    P, *_ = arrays(refs)
    check_emitted(refs, LIMITS)
    ks = int(round(planner.switches[0]["t"] / DT))
    assert np.linalg.norm(P[ks] - G[ks - 1]) <= planner.sequence.switch_radius[0] + LIMITS.linear_velocity * DT
    assert np.linalg.norm(P[-1] - goals_of(models)[1][0]) <= GOAL_TOL


def test_stop_true_stops_at_the_intermediate_goal(models):
    refs, G, planner = run(models, stop=True)
    P, *_ = arrays(refs)
    ks = int(round(planner.switches[0]["t"] / DT))
    speed = np.linalg.norm(np.diff(P, axis=0), axis=1) / DT
    assert speed[ks - 1] <= REST_SPEED * (1 + 1e-9)                 # the last step of segment 0: at rest
    assert np.linalg.norm(P[ks] - G[ks - 1]) <= STOP_TOLERANCE
    assert planner.switches[0]["speed"] <= REST_SPEED
    check_emitted(refs, LIMITS)


def test_step_goal_overrides_the_sequence_goal(models):
    """A goal given to step() is the one the segment goes to (and hands over at); None is the sequence's."""
    seq_goal = goals_of(models)[0][0]
    other = seq_goal + np.array([0.06, -0.05, 0.03])
    refs, _, planner = run(models, override=other, goal_velocity=np.zeros(3))
    p_sw = planner.switches[0]["position"]
    r = planner.sequence.switch_radius[0]
    assert np.linalg.norm(p_sw - other) <= r < np.linalg.norm(p_sw - seq_goal)
    refs_none, _, planner_none = run(models, goal_velocity=np.zeros(3))
    assert np.linalg.norm(planner_none.switches[0]["position"] - seq_goal) <= r
    # step() without arguments in segment 0 goes to the sequence's goal as well
    seq = cdmp.Sequence(models, goals_of(models))
    p = cdmp.Planner(seq, limits=LIMITS, dt=DT)
    p.reset(models[0].start_position, models[0].start_orientation)
    for _ in range(1000):
        a = p.step()
    b = refs_none[999]
    assert np.allclose(a.position, b.position, atol=1e-12)


def test_mismatched_models_and_bad_sequences_are_refused(models):
    reach, pour = models
    demo = cdmp.Demonstration.from_robotasks(robotasks_path("pouring"), index=0)
    position_only = cdmp.fit(cdmp.Demonstration(demo.t, demo.position), n_basis=10)
    goals = goals_of(models)
    with pytest.raises(cdmp.InvalidParameterError, match="same structure"):
        cdmp.Sequence([reach, position_only], goals)
    with pytest.raises(cdmp.InvalidParameterError, match="2 .position, orientation. pairs"):
        cdmp.Sequence(models, goals[:1])
    with pytest.raises(cdmp.InvalidParameterError, match="orientation"):
        cdmp.Sequence(models, [(goals[0][0], None), goals[1]])
    with pytest.raises(cdmp.InvalidParameterError, match="stop"):
        cdmp.Sequence(models, goals, stop=["yes", False])
    with pytest.raises(cdmp.InvalidParameterError, match="switch_radius"):
        cdmp.Sequence(models, goals, switch_radius=-0.01)
    with pytest.raises(cdmp.InvalidParameterError):
        cdmp.Sequence([], [])
    seq = cdmp.Sequence(models, goals)
    p = cdmp.Planner(seq, limits=LIMITS, dt=DT)
    assert type(p) is SequencePlanner and isinstance(p, cdmp.Planner)
    with pytest.raises(cdmp.InvalidInputError, match="reset"):
        p.step()
    with pytest.raises(cdmp.CdmpError, match="robot"):
        cdmp.Planner(seq, limits=LIMITS, robot=object())
    with pytest.raises(cdmp.CdmpError, match="safety filter"):
        cdmp.Planner(seq, limits=LIMITS, filter="none", obstacles=[cdmp.Sphere([0.4, 0.0, 0.3], 0.05)])


@pytest.mark.parametrize("jerk", [False, True])
def test_obstacles_across_the_switch(models, jerk):
    """Obstacles with a sequence: a sphere on each segment's unconstrained path, a sphere crossing
    the second one's path at 2 cm/s and a floor under the motion. No emitted position enters a shape
    (distance >= radius to 1e-9 relative, at every step, the switch included), every bound holds on
    the poses, the moving sphere is handed over where it is at the switch (not where it started),
    and the final goal is reached."""
    limits = LIMITS if jerk else cdmp.Limits(0.25, 1.0, 1.0, 5.0)
    goals = goals_of(models)
    free, _, fp = run(models, goal_velocity=np.zeros(3), limits=limits)
    P0, _, _, _, seg = arrays(free)
    k0, k1 = np.flatnonzero(seg == 0), np.flatnonzero(seg == 1)
    c0, c1 = P0[k0[len(k0) // 2]], P0[k1[len(k1) // 3]]
    k2 = k1[2 * len(k1) // 3]
    c2 = P0[k2] - np.array([0.0, 0.02 * k2 * DT, 0.0])      # crosses there as the arm passes
    floor = P0[:, 2].min() - 0.01
    shapes = [cdmp.Sphere(c0, 0.02), cdmp.Sphere(c1, 0.02), cdmp.Sphere(c2, 0.015, velocity=[0.0, 0.02, 0.0]),
              cdmp.HalfSpace([0.0, 0.0, -1.0], -floor)]
    seq = cdmp.Sequence(models, goals)
    planner = cdmp.Planner(seq, limits=limits, dt=DT, obstacles=shapes)
    planner.reset(models[0].start_position, models[0].start_orientation)
    refs = [planner.step() for _ in range(int(30.0 / DT))]
    P = np.array([r.position for r in refs])
    t = np.arange(len(P)) * DT                              # the pose of step k, the shapes at step k
    for shape in shapes[:3]:
        centre = shape.center + np.outer(t, shape.velocity)
        d = np.linalg.norm(P - centre, axis=1)
        assert d.min() >= shape.radius * (1 - 1e-9), (shape, d.min())
    assert P[:, 2].min() >= floor * (1 - 1e-9) - 1e-12
    assert all(p.obstacle_filter.qp_steps > 0 for p in planner.segments)    # both had to go around
    check_emitted(refs, limits)
    sw = planner.switches[0]["t"]
    moved = [o for o in planner.obstacles if isinstance(o, cdmp.Sphere) and np.any(o.velocity)][0]
    np.testing.assert_allclose(moved.center, c2 + len(refs) * DT * np.array([0.0, 0.02, 0.0]), atol=1e-9)
    assert sw > 0 and planner.segment == 1
    total_time(refs, goals[1])


def test_the_start_twist_is_carried_into_the_next_segment(models):
    """At the switch the new segment starts from the executed pose and twist (and twist difference)."""
    refs, _, planner = run(models, goal_velocity=np.zeros(3))
    sw = planner.switches[0]
    ks = int(round(sw["t"] / DT))
    inner = planner.segments[1]
    assert np.allclose(refs[ks].position, sw["position"], atol=0) and np.allclose(sw["velocity"], refs[ks - 1].velocity)
    assert inner.model is models[1]
    np.testing.assert_allclose(refs[ks].acceleration, (refs[ks].velocity - refs[ks - 1].velocity) / DT, atol=1e-9)


# --------------------------------------------------------------------------- the problem file
def test_problem_file_solves_with_a_per_segment_report(tmp_path, capsys):
    code = cli.main(["solve", str(PROBLEM), "--out", str(tmp_path), "--save-trajectory", "--no-plots", "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    report = json.loads((tmp_path / "report.json").read_text())
    plan, seq = report["plan"], report["sequence"]
    assert plan["limit_violations"] == 0 and plan["goal_reached"] and report["certificate"]["holds"]
    assert len(seq) == 2 and [s["index"] for s in seq] == [0, 1]
    problem = report["problem"]["sequence"]
    tr = Trajectory.from_csv(tmp_path / "trajectory.csv")
    dt = plan["dt"]
    assert plan["switch_times"] == [seq[0]["switch_time"]] and seq[1]["start_time"] == seq[0]["switch_time"]
    ks = int(round(seq[0]["switch_time"] / dt))
    # the report tells the truth about the trajectory: the pass distance, the goal had moved
    s0 = problem[0]
    moved = np.minimum(tr.t, s0["goal_motion_duration"])
    g = np.add(s0["goal_position"], np.multiply.outer(moved, s0["goal_velocity"]))
    d = np.linalg.norm(tr.position - g, axis=1)           # to the moving intermediate goal, over the whole motion
    assert seq[0]["pass_distance"] == pytest.approx(d.min(), abs=1e-9)
    assert seq[0]["pass_distance"] <= s0["switch_radius"] < d[0]
    assert np.linalg.norm(g[ks] - g[0]) > s0["switch_radius"]       # the goal had moved farther than the radius
    assert seq[0]["switch_distance"] <= problem[0]["switch_radius"]
    assert seq[0]["fit"]["rmse_position"] > 0 and seq[1]["fit"]["rmse_position"] > 0
    assert report["fit"]["rmse_position"] == max(s["fit"]["rmse_position"] for s in seq)
    lim = report["problem"]["limits"]
    assert seq[0]["peak_linear_acceleration_at_switch"] <= lim["linear_acceleration"] * (1 + 1e-9)
    assert seq[0]["peak_angular_acceleration_at_switch"] <= lim["angular_acceleration"] * (1 + 1e-9)
    assert seq[0]["peak_linear_speed_at_switch"] <= lim["linear_velocity"] * (1 + 1e-9)
    assert seq[0]["peak_linear_speed_at_switch"] >= seq[0]["switch_speed"] - 1e-9
    a = np.linalg.norm(np.diff(tr.position, 2, axis=0), axis=1) / dt ** 2
    assert seq[0]["peak_linear_acceleration_at_switch"] >= a[ks - 2:ks + 1].max() - 1e-9
    ep = np.linalg.norm(tr.position[-1] - tr.goal_position[-1])
    assert ep == pytest.approx(plan["final_position_error"], abs=1e-12)
    assert sorted(report["files"]) == ["model_0.json", "model_1.json", "trajectory.csv"]


def test_problem_file_with_obstacles_keeps_out_across_the_switch(tmp_path, capsys):
    """[[obstacles]] with [[sequence]]: a sphere on the plain sequence's path, the filter keeps out
    of it (the report's own geometry and the written trajectory agree), every bound and the final
    goal as without it, and each segment's certificate carries the obstacle verdict."""
    plain = tmp_path / "plain"
    assert cli.main(["solve", str(PROBLEM), "--out", str(plain), "--save-trajectory", "--no-plots", "--quiet"]) == 0
    tr = Trajectory.from_csv(plain / "trajectory.csv")
    c = tr.position[int(0.3 * len(tr.t))]                     # on the reach, before the switch
    text = PROBLEM.read_text() + f"""
[[obstacles]]
shape = "sphere"
center = [{float(c[0])!r}, {float(c[1])!r}, {float(c[2])!r}]
radius = 0.02
"""
    path = tmp_path / "seq_obstacle.toml"
    path.write_text(text)
    out = tmp_path / "out"
    assert cli.main(["solve", str(path), "--out", str(out), "--save-trajectory", "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    plan = report["plan"]
    tr2 = Trajectory.from_csv(out / "trajectory.csv")
    d = np.linalg.norm(tr2.position - c, axis=1).min()
    assert d >= 0.02 * (1 - 1e-9) and plan["obstacle_violations"] == 0
    assert plan["min_obstacle_distance"] == pytest.approx(d - 0.02, abs=1e-9)
    assert np.linalg.norm(tr.position - c, axis=1).min() < 0.02            # the plain one went through it
    assert plan["limit_violations"] == 0 and plan["goal_reached"]
    assert all(seg["verdict"]["obstacles"] == "by construction" for seg in report["certificate"]["segments"])
    assert (out / "path.png").is_file()
    capsys.readouterr()
    assert cli.main(["check", str(path), "--json"]) == 0             # clearance of the *final* goal
    final = report["problem"]["sequence"][-1]["goal_position"]
    got = json.loads(capsys.readouterr().out)["demo"]["obstacles"]["goal_clearance"]
    assert got == pytest.approx(np.linalg.norm(np.subtract(final, c)) - 0.02, abs=1e-12)


def test_bad_sequence_problems_exit_1_with_one_line(tmp_path, capsys):
    text = PROBLEM.read_text()
    cases = {
        "demo_too": (text.replace("[dmp]", "[demo]\nbuiltin = \"paper_fig7\"\n[dmp]"), "[demo]"),
        "unknown": (text.replace("stop = false", "stopp = false"), "sequence[0].stopp"),
        "bad_demo_key": (text.replace("index = 0, position_scale", "indx = 0, position_scale", 1),
                         "sequence[0].demo.indx"),
        "missing_file": (text.replace("pouring.npy", "pourin.npy"), "sequence[1].demo.file"),
        "task_goal": (text.replace("dt = 0.002", "dt = 0.002\ngoal_position = [0, 0, 0]"), "task.goal_position"),
        "bad_radius": (text.replace("switch_radius = 0.02", "switch_radius = -1"), "sequence[0].switch_radius"),
    }
    assert_solve_refuses(cases, tmp_path, capsys)
    code = cli.main(["fit", str(PROBLEM), "--out", str(tmp_path / "m.json")])
    out, err = capsys.readouterr()
    assert code == 1 and "cdmp solve" in err


def test_position_only_sequence_keeps_the_contract():
    """Position-only models chain the same way (goals (position, None)); the contract and the
    linear bounds hold across the switch."""
    lin = cdmp.Limits(linear_velocity=0.25, linear_acceleration=1.0, linear_jerk=20.0)
    ms, seq = position_only_pair()
    p = cdmp.Planner(seq, limits=lin, dt=DT)
    p.reset(ms[0].start_position)
    refs = [p.step() for _ in range(int(25.0 / DT))]
    P = np.array([r.position for r in refs])
    V = np.array([r.velocity for r in refs])
    assert len(p.switches) == 1 and refs[-1].segment == 1 and refs[0].orientation is None
    gap = np.linalg.norm(P[1:] - (P[:-1] + DT * V[:-1]), axis=1)
    assert gap.max() <= 1e-12 * lin.linear_velocity * DT + 2 * EPS * np.abs(P).max()
    for order, (s, name) in enumerate(zip(pose_differences(P, None, DT)["linear"],
                                          ("linear_velocity", "linear_acceleration", "linear_jerk")), start=1):
        assert np.linalg.norm(s, axis=1).max() <= getattr(lin, name) * (1 + 1e-9) + rounding(P, order), name
    assert np.linalg.norm(P[-1] - ms[1].goal_position) <= GOAL_TOL


def test_a_shape_on_the_tool_at_the_switch_does_not_stop_the_loop(models):
    """A shape that has reached the tool when the next segment takes over (here set onto it just
    before the switch, as a moving obstacle's latest estimate may be) is handled as it is inside one
    primitive: the step reports it (``feasible`` False) and the motion moves out of it as fast as
    the bounds allow -- the switch must not raise as ``reset`` does at the start of a motion."""
    goals = goals_of(models)
    planner = cdmp.Planner(cdmp.Sequence(models, goals), limits=LIMITS, dt=DT, obstacles=[])
    planner.reset(models[0].start_position, models[0].start_orientation)
    refs, placed = [], None
    for _ in range(int(14.0 / DT)):
        ref = planner.step()
        refs.append(ref)
        if placed is None and np.linalg.norm(ref.position - goals[0][0]) < 0.0205:   # (switch radius 0.02)
            placed = cdmp.Sphere(ref.position + ref.velocity * DT, 0.01)
            planner.set_obstacles([placed])
    assert placed is not None and len(planner.switches) == 1
    P = np.array([r.position for r in refs])
    inside = np.linalg.norm(P - placed.center, axis=1) < placed.radius
    ks = int(round(planner.switches[0]["t"] / DT))
    assert inside[ks] and not inside[-1]          # on the tool at the switch; the tool left it
    assert not all(r.feasible for r in refs)
    with pytest.raises(cdmp.InvalidInputError, match="inside"):     # a *start* inside is still refused
        planner.reset(placed.center, models[0].start_orientation)
    # the speed and acceleration bounds hold throughout (inside a shape the jerk bound gives way to
    # leaving it, as inside one primitive: docs/obstacles.md)
    check_emitted(refs, cdmp.Limits(linear_velocity=0.25, angular_velocity=1.0, linear_acceleration=1.0,
                                    angular_acceleration=5.0))
