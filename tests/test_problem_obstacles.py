"""``[[obstacles]]`` in problem files (issue #17): parsing every shape, bad tables, overrides,
``cdmp check``, and ``cdmp solve`` reporting what it planned (checked here with the test's own geometry)."""

import json
import math
import pathlib

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import cdmp
from cdmp.app import cli, report
from cdmp.app.obstacle_tables import OBSTACLE_TOLERANCE, signed_distances
from cdmp.app.plot_obstacles import plane_polygon
from cdmp.app.problem import apply_overrides, load_problem, problem_from_dict
from cdmp.app.schema import MAX_OBSTACLES, OBSTACLE_SCHEMA
from cdmp.errors import ProblemError
from cdmp.model.trajectory import Trajectory
from cdmp.online import obstacles as online_obstacles

ROOT = pathlib.Path(__file__).resolve().parents[1]
PROBLEM = ROOT / "problems" / "paper_fig7_obstacle.toml"
DEMO = '[demo]\nbuiltin = "paper_fig7"\n'

EVERY_SHAPE = '''
[[obstacles]]
shape = "sphere"
center = [0.42, 0.04, 0.35]
radius = 0.03
[[obstacles]]
shape = "capsule"
a = [0.40, -0.2, 0.1]
b = [0.40, -0.2, 0.2]
radius = 0.02
velocity = [0.0, 0.01, 0.0]
margin = 0.005
[[obstacles]]
shape = "box"
lower = [0.6, 0.3, 0.0]
upper = [0.7, 0.4, 0.1]
[[obstacles]]
shape = "box"
lower = [0.2, -0.3, 0.1]
upper = [0.7, 0.4, 0.6]
keep = "in"
margin = 0.01
[[obstacles]]
shape = "halfspace"
normal = [0.0, 0.0, -2.0]
offset = -0.2
'''


def write(tmp_path, text, name="p.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def one_line_problem_error(tmp_path, text):
    with pytest.raises(ProblemError) as e:
        load_problem(write(tmp_path, text + DEMO if text.startswith("obstacles =") else DEMO + text))
    msg = str(e.value)
    assert "\n" not in msg and isinstance(e.value, cdmp.CdmpError)
    return msg


def own_clearance(table, P, t):
    """The test's own geometry of one [[obstacles]] table (minus its margin) at points P, times t."""
    Q = P - t[:, None] * np.asarray(table.get("velocity", [0.0, 0.0, 0.0]))
    m = table.get("margin", 0.0)
    if table["shape"] == "sphere":
        return np.linalg.norm(Q - table["center"], axis=1) - table["radius"] - m
    if table["shape"] == "capsule":
        a, b = np.asarray(table["a"]), np.asarray(table["b"])
        u = np.clip((Q - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
        return np.linalg.norm(Q - a - u[:, None] * (b - a), axis=1) - table["radius"] - m
    if table["shape"] == "halfspace":
        n = np.asarray(table["normal"])
        return (table["offset"] - Q @ n) / np.linalg.norm(n) - m
    lo, hi = np.asarray(table["lower"]), np.asarray(table["upper"])
    inside = np.all((Q >= lo) & (Q <= hi), axis=1)
    out = np.linalg.norm(Q - np.clip(Q, lo, hi), axis=1)
    depth = np.minimum(Q - lo, hi - Q).min(axis=1)
    d = np.where(inside, -depth, out)
    return (d if table.get("keep", "out") == "out" else -d) - m


# --------------------------------------------------------------------------- parsing
def test_every_shape_parses_into_the_library_shapes(tmp_path):
    p = load_problem(write(tmp_path, DEMO + EVERY_SHAPE))
    shapes = p.make_obstacles()
    assert [type(s) for s in shapes] == [cdmp.Sphere, cdmp.Capsule, cdmp.Box, cdmp.Box, cdmp.HalfSpace]
    sph, cap, box, ws, hs = shapes
    np.testing.assert_array_equal(sph.center, [0.42, 0.04, 0.35])
    assert sph.radius == 0.03 and sph.margin == 0.0 and not sph.velocity.any()
    np.testing.assert_array_equal(cap.velocity, [0, 0.01, 0]) and cap.margin == 0.005
    assert box.keep == "out" and ws.keep == "in" and ws.margin == 0.01
    np.testing.assert_allclose(hs.normal, [0, 0, -1])
    assert hs.offset == pytest.approx(-0.1)                   # -2 z <= -0.2  <=>  -z <= -0.1
    # the report keeps the tables as written (plain data), and they validate again
    d = p.to_dict()
    assert [t["shape"] for t in d["obstacles"]] == ["sphere", "capsule", "box", "box", "halfspace"]
    assert d["obstacles"][4]["normal"] == [0.0, 0.0, -2.0]
    again = problem_from_dict({"demo": d["demo"], "obstacles": d["obstacles"]})
    assert [s.to_dict() for s in again.make_obstacles()] == [s.to_dict() for s in shapes]


def test_no_obstacles_is_an_empty_list():
    p = problem_from_dict({"demo": {"builtin": "paper_fig7"}})
    assert p.obstacles == [] and p.make_obstacles() == [] and "obstacles" not in p.to_dict()
    assert problem_from_dict({"demo": {"builtin": "paper_fig7"}, "obstacles": []}).obstacles == []


def test_schema_shapes_are_the_library_shapes():
    assert set(OBSTACLE_SCHEMA) == set(online_obstacles.SHAPES)
    keep = OBSTACLE_SCHEMA["box"]["keep"]
    for k in online_obstacles.KEEPS:
        assert keep(k) == k


SPHERE = '[[obstacles]]\nshape = "sphere"\ncenter = [0.4, 0.0, 0.3]\n'
BAD_TABLES = [
    ("wrong shape name", '[[obstacles]]\nshape = "spere"\ncenter = [0, 0, 0]\nradius = 0.1\n',
     "obstacles[0].shape", "did you mean 'sphere'"),
    ("missing shape", '[[obstacles]]\ncenter = [0, 0, 0]\nradius = 0.1\n', "obstacles[0].shape", "missing"),
    ("missing radius", SPHERE, "obstacles[0].radius", "missing; a sphere needs center, radius"),
    ("negative radius", SPHERE + "radius = -0.05\n", "obstacles[0].radius", "must be > 0 m"),
    ("zero radius", SPHERE + "radius = 0\n", "obstacles[0].radius", "must be > 0 m"),
    ("nan radius", SPHERE + "radius = nan\n", "obstacles[0].radius", "finite"),
    ("nan center", '[[obstacles]]\nshape = "sphere"\ncenter = [0.4, nan, 0.3]\nradius = 0.1\n',
     "obstacles[0].center", "finite"),
    ("inf offset", '[[obstacles]]\nshape = "halfspace"\nnormal = [0, 0, 1]\noffset = inf\n',
     "obstacles[0].offset", "finite"),
    ("center of 2", '[[obstacles]]\nshape = "sphere"\ncenter = [0.4, 0.0]\nradius = 0.1\n',
     "obstacles[0].center", "3 values"),
    ("lower > upper", '[[obstacles]]\nshape = "box"\nlower = [0, 0, 0.5]\nupper = [1, 1, 0.4]\n',
     "obstacles[0].upper", "exceeds upper"),
    ("unknown keep", '[[obstacles]]\nshape = "box"\nlower = [0, 0, 0]\nupper = [1, 1, 1]\nkeep = "inside"\n',
     "obstacles[0].keep", "must be one of 'out', 'in'"),
    ("keep-in margin without room", '[[obstacles]]\nshape = "box"\nlower = [0, 0, 0]\nupper = [1, 1, 0.01]\n'
     'keep = "in"\nmargin = 0.01\n', "obstacles[0]", "leaves no room"),
    ("zero normal", '[[obstacles]]\nshape = "halfspace"\nnormal = [0, 0, 0]\noffset = 0.0\n',
     "obstacles[0].normal", "nonzero"),
    ("negative margin", SPHERE + "radius = 0.1\nmargin = -0.01\n", "obstacles[0].margin", ">= 0 m"),
    ("key of another shape", SPHERE + "radius = 0.1\nnormal = [0, 0, 1]\n", "obstacles[0].normal",
     "not a key of a sphere"),
    ("misspelt key", SPHERE + "radius = 0.1\nvelocty = [0, 0, 1]\n", "obstacles[0].velocty",
     "did you mean 'velocity'"),
    ("string radius", SPHERE + 'radius = "0.1"\n', "obstacles[0].radius", "must be a number"),
    ("second table bad", SPHERE + "radius = 0.1\n" + SPHERE, "obstacles[1].radius", "missing"),
    ("a table, not an array", '[obstacles]\nshape = "sphere"\n', "obstacles", "[[obstacles]]"),
    ("not tables", "obstacles = [1, 2]\n", "obstacles[0]", "must be a table"),
    ("a number", "obstacles = 3\n", "obstacles", "array of tables"),
    ("misspelt", '[[obstacle]]\nshape = "sphere"\n', "obstacle", "did you mean 'obstacles'"),
]


@pytest.mark.parametrize("what,text,field,fragment", BAD_TABLES, ids=[b[0] for b in BAD_TABLES])
def test_bad_obstacle_tables_name_the_field(tmp_path, what, text, field, fragment):
    msg = one_line_problem_error(tmp_path, text)
    assert f": {field}: " in msg and fragment in msg, msg


def test_too_many_obstacles(tmp_path):
    text = "".join(f"{SPHERE}radius = 0.01\n" for _ in range(MAX_OBSTACLES + 1))
    assert "at most" in one_line_problem_error(tmp_path, text)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.dictionaries(st.sampled_from(["shape", "center", "radius", "a", "b", "lower", "upper", "keep",
                                                 "normal", "offset", "velocity", "margin", "zz"]),
                                st.none() | st.booleans() | st.floats(allow_nan=True) | st.integers(-3, 3)
                                | st.sampled_from(list(OBSTACLE_SCHEMA) + ["in", "out"])
                                | st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
                                max_size=6), max_size=3)
       | st.integers() | st.text(max_size=5))
def test_fuzz_obstacle_tables_only_problem_errors(obstacles):
    try:
        p = problem_from_dict({"demo": {"builtin": "paper_fig7"}, "obstacles": obstacles})
    except ProblemError as e:
        assert "\n" not in str(e)
    else:
        for s in p.make_obstacles():
            assert isinstance(s, online_obstacles.Shape)


# --------------------------------------------------------------------------- the report's geometry
def test_signed_distances_against_the_planner_clearance_and_analytic_values(tmp_path):
    shapes = load_problem(write(tmp_path, DEMO + EVERY_SHAPE)).make_obstacles()
    rng = np.random.default_rng(0)
    P = rng.uniform([0.1, -0.4, -0.1], [0.8, 0.5, 0.7], (300, 3))
    d = signed_distances(shapes, P)
    for j, s in enumerate(shapes):
        c = s.clearance(P)                    # the planner's compiled barrier rows
        out = c > 0                           # both agree outside (inside a keep-out box the rows saturate)
        np.testing.assert_allclose(d[out, j], c[out], atol=1e-12)
        assert np.all((d[:, j] > 0) == (c > 0))
    # analytic: the sphere's centre is its radius deep; a point 1 cm above the floor z = 0.1
    assert signed_distances(shapes[:1], [[0.42, 0.04, 0.35]])[0, 0] == pytest.approx(-0.03)
    assert signed_distances(shapes[4:], [[0.0, 0.0, 0.11]])[0, 0] == pytest.approx(0.01)
    # inside the keep-out box: minus the depth; the moving capsule at t = 10 s has moved 10 cm
    assert signed_distances(shapes[2:3], [[0.65, 0.32, 0.05]])[0, 0] == pytest.approx(-0.02)
    q = np.array([[0.40, -0.1, 0.15]])
    assert signed_distances(shapes[1:2], q, [10.0])[0, 0] == pytest.approx(-0.025)
    assert signed_distances(shapes[1:2], q, [0.0])[0, 0] == pytest.approx(0.1 - 0.025)


def test_plane_polygon_clips_to_the_view_box():
    P = plane_polygon([0, 0, 1], 0.5, np.zeros(3), np.ones(3))
    assert P.shape == (4, 3) and np.allclose(P[:, 2], 0.5)
    assert plane_polygon([0, 0, 1], 2.0, np.zeros(3), np.ones(3)) is None
    T = plane_polygon([1, 1, 1], 0.5, np.zeros(3), np.ones(3))           # a corner cut: a triangle
    assert T.shape == (3, 3) and np.allclose(T.sum(axis=1), 0.5)


# --------------------------------------------------------------------------- overrides
def test_set_obstacles_replaces_the_whole_list():
    item = 'obstacles=[{shape = "sphere", center = [0.4, 0.0, 0.3], radius = 0.03}, ' \
           '{shape = "halfspace", normal = [0, 0, -1], offset = 0.0}]'
    d = apply_overrides({"demo": {"builtin": "paper_fig7"}, "obstacles": [{"shape": "box"}]}, [item])
    p = problem_from_dict(d)
    assert [s.kind for s in p.make_obstacles()] == ["sphere", "halfspace"]
    assert problem_from_dict(apply_overrides(d, ["obstacles=[]"])).obstacles == []


@pytest.mark.parametrize("item,fragment", [("obstacles.radius=0.1", "replaced as a whole"),
                                           ("obstacles[0].radius=0.1", "replaced as a whole"),
                                           ("obstacles=3", "array of inline tables"),
                                           ("obstacles=sphere", "array of inline tables")])
def test_bad_obstacle_overrides(item, fragment):
    with pytest.raises(ProblemError) as e:
        apply_overrides({"demo": {"builtin": "paper_fig7"}}, [item])
    assert fragment in str(e.value) and "\n" not in str(e.value)


def test_set_obstacles_bad_table_is_validated(capsys):
    code = cli.main(["check", "--set", 'obstacles=[{shape = "sphere", center = [0, 0, 0], radius = -1}]'])
    _, err = capsys.readouterr()
    assert code == 1 and "obstacles[0].radius: must be > 0 m" in err


# --------------------------------------------------------------------------- cdmp check
def test_check_validates_obstacles_against_the_start_and_goal(tmp_path, capsys):
    code = cli.main(["check", str(PROBLEM)])
    out, err = capsys.readouterr()
    assert code == 0 and "obstacles 1 (sphere)" in out and "warning" not in err
    # a sphere around the start: exit 1 naming the obstacle
    start = cdmp.app.builtin.demonstration("paper_fig7").position[0].tolist()
    bad = write(tmp_path, f'{DEMO}[[obstacles]]\nshape = "sphere"\ncenter = {start}\nradius = 0.02\n')
    code = cli.main(["check", str(bad)])
    _, err = capsys.readouterr()
    assert code == 1 and "obstacles[0]" in err and "start position" in err and err.count("\n") == 1
    # a sphere around the goal: a warning (the plan would stop at its surface); --strict fails
    goal = cdmp.app.builtin.demonstration("paper_fig7").position[-1].tolist()
    near = write(tmp_path, f'{DEMO}[[obstacles]]\nshape = "sphere"\ncenter = {goal}\nradius = 0.02\n', "g.toml")
    code = cli.main(["check", str(near)])
    _, err = capsys.readouterr()
    assert code == 0 and "final goal" in err and "blocked" in err
    assert cli.main(["check", str(near), "--strict"]) == 1


# --------------------------------------------------------------------------- cdmp solve
OBSTACLE_KEYS = ("obstacles", "obstacles_enforced", "min_obstacle_distance", "obstacle_distances",
                 "obstacle_violations", "blocked_steps", "infeasible_steps")


def test_solve_obstacle_problem_reports_what_it_planned(tmp_path, capsys):
    code = cli.main(["solve", str(PROBLEM), "--out", str(tmp_path), "--save-trajectory", "--json", "--strict"])
    out, err = capsys.readouterr()
    assert code == 0, err
    rep = json.loads(out)
    plan = rep["plan"]
    for k in OBSTACLE_KEYS:
        assert k in plan, k
    assert plan["obstacles"] == 1 and plan["obstacles_enforced"] is True
    assert plan["obstacle_violations"] == 0 and plan["blocked_steps"] == 0 and plan["infeasible_steps"] == 0
    assert plan["min_obstacle_distance"] >= 0 and plan["limit_violations"] == 0 and plan["goal_reached"]
    # the report's numbers, recomputed with the test's own geometry from the emitted trajectory
    tr = Trajectory.from_csv(tmp_path / "trajectory.csv")
    table = rep["problem"]["obstacles"][0]
    d = own_clearance(table, tr.position, tr.t - tr.t[0])
    assert plan["min_obstacle_distance"] == pytest.approx(d.min(), abs=1e-9)
    assert plan["obstacle_distances"] == [pytest.approx(d.min(), abs=1e-9)]
    assert plan["obstacle_violations"] == int(np.sum(d < -OBSTACLE_TOLERANCE)) == 0
    # the sphere was on the way: the same problem without it enters it
    model = cdmp.CompositeDMP.load(tmp_path / "model.json")
    free_problem = load_problem(PROBLEM, ["obstacles=[]"])
    free_traj, free = report.plan_stage(model, free_problem, free_problem.make_limits())
    assert free["obstacles"] == 0 and free["min_obstacle_distance"] is None and free["obstacle_violations"] == 0
    assert own_clearance(table, free_traj.position, free_traj.t).min() < -0.01
    # printed, and drawn
    assert "clearance.png" in rep["figures"] and (tmp_path / "clearance.png").stat().st_size > 15_000
    code = cli.main(["solve", str(PROBLEM), "--out", str(tmp_path / "h"), "--no-plots"])
    out, _ = capsys.readouterr()
    assert "1 obstacle(s), kept out by the filter: min clearance" in out and "0 pose(s) inside" in out


def test_moving_obstacle_and_every_shape_through_solve(tmp_path):
    """A capsule crossing the path, a floor, a workspace box and a keep-out box: the report's
    geometry follows the moving shape in time, nothing is entered, the figures draw every shape."""
    text = PROBLEM.read_text().replace('dt = 0.001', 'dt = 0.002').replace('duration = 10.0', 'duration = 5.0')
    text += '''
[[obstacles]]
shape = "capsule"
a = [0.38, -0.10, 0.25]
b = [0.38, -0.10, 0.40]
radius = 0.015
velocity = [0.0, 0.05, 0.0]
[[obstacles]]
shape = "halfspace"
normal = [0.0, 0.0, -1.0]
offset = -0.2
[[obstacles]]
shape = "box"
lower = [0.25, -0.3, 0.15]
upper = [0.7, 0.35, 0.45]
keep = "in"
[[obstacles]]
shape = "box"
lower = [0.5, -0.1, 0.2]
upper = [0.6, 0.0, 0.3]
'''
    p = load_problem(write(tmp_path, text, "many.toml"))
    rep = report.solve(p, tmp_path / "o", save_trajectory=True)
    plan = rep["plan"]
    assert plan["obstacles"] == 5 and plan["obstacle_violations"] == 0 and plan["min_obstacle_distance"] >= 0
    tr = Trajectory.from_csv(tmp_path / "o" / "trajectory.csv")
    d = np.column_stack([own_clearance(t, tr.position, tr.t) for t in rep["problem"]["obstacles"]])
    np.testing.assert_allclose(plan["obstacle_distances"], d.min(axis=0), atol=1e-9)
    assert plan["obstacle_distances"][1] < 0.01           # the capsule crossed where the point went
    # the capsule moved: measured at t = 0 only, the distances would differ
    d0 = own_clearance(rep["problem"]["obstacles"][1], tr.position, 0 * tr.t)
    assert abs(d0.min() - d[:, 1].min()) > 1e-4
    for name in ("path.png", "clearance.png"):
        assert (tmp_path / "o" / name).stat().st_size > 15_000


def test_certificate_states_what_the_filter_guarantees_about_obstacles(tmp_path):
    """Static sphere, filter: keep-out and the linear jerk bound by construction (the braking
    distance), the certificate holds; the unfiltered DMP's sampled depth is at least the nominal
    task's own depth; a moving shape is not certified, nor is the jerk bound then."""
    p = load_problem(PROBLEM, ["task.dt=0.002"])
    rep = report.solve(p, None)
    cert = rep["certificate"]
    assert cert["verdict"]["obstacles"] == "by construction" and cert["holds"]
    assert p.make_limits().linear_jerk is not None and cert["verdict"]["linear_jerk"] == "by construction"
    assert "braking distance" in cert["statements"]["linear_jerk"]
    raw = cert["dmp"]
    free = load_problem(PROBLEM, ["task.dt=0.002", "task.filter=none"])
    depth = -report.solve(free, None)["plan"]["min_obstacle_distance"]
    assert depth > 0.01                                   # the nominal task goes through the sphere
    assert raw["verdict"]["obstacles"] == "violated" and not raw["holds"]
    assert raw["peak"]["obstacle_penetration"] >= depth - 1e-9
    assert raw["obstacle_scenarios"] >= 10
    free_v = report.solve(load_problem(PROBLEM, ["task.dt=0.002", "limits.linear_velocity=1e9"]), None)
    assert free_v["certificate"]["verdict"]["obstacles"] == "by construction"
    moving = PROBLEM.read_text() + '\n[[obstacles]]\nshape = "sphere"\ncenter = [0.2, 0.5, 0.5]\nradius = 0.01\n' \
        'velocity = [0.0, 0.01, 0.0]\n'
    mc = report.solve(load_problem(write(tmp_path, moving, "m.toml"), ["task.dt=0.002"]), None)["certificate"]
    assert mc["verdict"]["obstacles"] == "not certified" and not mc["holds"]
    assert mc["verdict"]["linear_jerk"] == "relaxed near obstacles"


def test_a_tight_jerk_bound_slides_around_the_sphere():
    """The problem's 20 m/s³ linear jerk bound: the point slides around the sphere (it stalled
    there, oscillating, before the braking-distance condition) and reaches the moving goal, every
    bound held on the emitted samples (docs/obstacles.md)."""
    p = load_problem(PROBLEM, ["task.duration=6.0"])
    assert p.make_limits().linear_jerk == 20.0
    plan = report.solve(p, None)["plan"]
    assert plan["obstacle_violations"] == 0 and plan["limit_violations"] == 0 and plan["min_obstacle_distance"] >= 0
    assert plan["goal_reached"] and plan["blocked_steps"] == 0 and plan["infeasible_steps"] == 0


def test_filter_none_measures_but_does_not_avoid(tmp_path, capsys):
    code = cli.main(["solve", str(PROBLEM), "--out", str(tmp_path), "--no-plots", "--json", "--strict",
                     "--set", "task.filter=none", "--set", "task.dt=0.002"])
    out, err = capsys.readouterr()
    plan = json.loads(out)["plan"]
    assert plan["obstacles_enforced"] is False and plan["obstacle_violations"] > 0
    assert plan["min_obstacle_distance"] < 0
    assert "measured but not avoided" in err
    assert code == 1 and "enters an obstacle" in err


def test_rollout_planner_has_no_blocked_information():
    p = load_problem(PROBLEM, ["task.dt=0.005"])
    rep = report.solve(p, None, planner=report.rollout_planner, certifier=report.nominal_rollout_check)
    assert rep["plan"]["blocked_steps"] is None and rep["plan"]["obstacles_enforced"] is False
    assert rep["plan"]["obstacle_violations"] > 0              # the open-loop rollout goes through it
    assert math.isfinite(rep["plan"]["min_obstacle_distance"])
