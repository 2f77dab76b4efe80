"""Problem files: parsing, validation (one-line errors naming the field), demo sources, built-ins."""

import pathlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import cdmp
from cdmp.app import builtin
from cdmp.app.problem import apply_overrides, builtin_problem, load_problem, problem_from_dict, read_problem_data
from cdmp.errors import ProblemError

from conftest import robotasks_path

ROOT = pathlib.Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"
POURING = robotasks_path("pouring")

FIG7_TASK = """
[demo]
builtin = "paper_fig7"
[task]
goal_position = [0.55, 0.12, 0.35]
dt = 0.002
duration = 6.0
"""


def write(tmp_path, text, name="p.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def one_line_error(fn, *args):
    with pytest.raises(ProblemError) as e:
        fn(*args)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


# --------------------------------------------------------------------------- built-in problems
@pytest.mark.parametrize("name,file", [("paper_fig4", "paper_fig4_moving_goal.toml"),
                                       ("paper_fig6", "paper_fig6_orientation_time_scaling.toml"),
                                       ("paper_fig7", "paper_fig7_composite_moving_goal.toml")])
def test_problem_files_match_the_builtin_problems(name, file):
    a = builtin_problem(name).to_dict()
    b = load_problem(PROBLEMS / file).to_dict()
    a.pop("source"), b.pop("source")
    assert a == b


def test_default_problem_is_fig7():
    assert builtin_problem().name == "paper_fig7_composite_moving_goal"


def test_minimum_jerk_time_law():
    u = np.linspace(0, 1, 2001)
    s = builtin.minimum_jerk(u)
    ds, dds = np.gradient(s, u), np.gradient(np.gradient(s, u), u)
    assert s[0] == 0 and s[-1] == pytest.approx(1.0)
    assert np.all(np.diff(s) >= 0)
    assert abs(ds[0]) < 1e-5 and abs(ds[-1]) < 1e-5           # starts and ends at rest
    assert abs(dds[1]) < 0.1 and abs(dds[-2]) < 0.1 and abs(dds).max() > 5
    assert ds.max() == pytest.approx(1.875, rel=1e-4)         # peak 15/8 at u = 1/2


@pytest.mark.parametrize("name", list(builtin.DEMONSTRATIONS))
def test_builtin_demonstrations_are_smooth_rest_to_rest(name):
    d = builtin.demonstration(name)
    assert (d.orientation is None) == (name == "paper_fig4")
    v = np.linalg.norm(d.velocity, axis=1)
    assert v[0] < 1e-3 * v.max() and v[-1] < 1e-3 * v.max()
    # curved: the path leaves the straight start -> goal line
    chord = d.position[-1] - d.position[0]
    off = np.cross(d.position - d.position[0], chord / np.linalg.norm(chord))
    assert np.linalg.norm(off, axis=1).max() > 0.005
    if d.orientation is not None:
        assert np.allclose(np.linalg.norm(d.orientation, axis=1), 1.0)
        w = np.linalg.norm(d.angular_velocity, axis=1)
        assert w[0] < 1e-2 * w.max() and w[-1] < 1e-2 * w.max()
        # the axis of rotation changes along the motion (not a single-axis slerp)
        ax = d.angular_velocity[w > 0.2 * w.max()]
        ax = ax / np.linalg.norm(ax, axis=1, keepdims=True)
        assert np.degrees(np.arccos(np.clip(ax @ ax[0], -1, 1))).max() > 10


def test_unknown_builtin_demonstration_suggests_nearest(tmp_path):
    msg = one_line_error(load_problem, write(tmp_path, '[demo]\nbuiltin = "paper_fig8"\n'))
    assert "demo.builtin" in msg and "paper_fig" in msg


# --------------------------------------------------------------------------- unknown keys
def test_unknown_key_names_key_and_nearest(tmp_path):
    p = write(tmp_path, FIG7_TASK.replace("goal_position", "goal_postion"))
    msg = one_line_error(load_problem, p)
    assert "task.goal_postion" in msg and "'goal_position'" in msg and str(p) in msg


def test_unknown_section_names_nearest(tmp_path):
    msg = one_line_error(load_problem, write(tmp_path, FIG7_TASK + "[limit]\nlinear_velocity = 0.2\n"))
    assert "[limit]" in msg and "'limits'" in msg


def test_unknown_key_without_near_match_lists_valid_keys(tmp_path):
    msg = one_line_error(load_problem, write(tmp_path, FIG7_TASK + "[fit]\nzzz = 1\n"))
    assert "fit.zzz" in msg and "method" in msg and "epochs" in msg


# --------------------------------------------------------------------------- field validation
BAD_FIELDS = [
    ("task", "dt", "-0.001", "task.dt", "> 0"),
    ("task", "dt", "0.0", "task.dt", "> 0"),
    ("task", "dt", '"fast"', "task.dt", "number"),
    ("task", "dt", "nan", "task.dt", "finite"),
    ("task", "goal_position", "[0.5, 0.1]", "task.goal_position", "3 values"),
    ("task", "goal_position", '[0.5, "a", 0.1]', "task.goal_position", "number"),
    ("task", "goal_position", "0.5", "task.goal_position", "list of 3"),
    ("task", "goal_orientation", "[2.0, 0.0, 0.0, 0.0]", "task.goal_orientation", "unit quaternion"),
    ("task", "goal_orientation", "[0.0, 0.0, 0.0, 0.0]", "task.goal_orientation", "unit quaternion"),
    ("task", "start_orientation", "[1.0, 0.0, 0.0]", "task.start_orientation", "4 values"),
    ("task", "time_scale", "-1", "task.time_scale", "> 0"),
    ("task", "duration", "0", "task.duration", "> 0"),
    ("task", "filter", '"qpp"', "task.filter", "'qp'"),
    ("task", "goal_motion_duration", "-2", "task.goal_motion_duration", ">= 0"),
    ("dmp", "n_basis", "1", "dmp.n_basis", ">= 2"),
    ("dmp", "n_basis", "10.5", "dmp.n_basis", "integer"),
    ("dmp", "alpha_z", "-60", "dmp.alpha_z", "> 0"),
    ("dmp", "spatial_scaling", '"diag"', "dmp.spatial_scaling", "'diagonal'"),
    ("dmp", "tau_adaptation", "1", "dmp.tau_adaptation", "true or false"),
    ("fit", "method", '"lstsqq"', "fit.method", "did you mean 'lstsq'"),
    ("fit", "epochs", "0", "fit.epochs", ">= 1"),
    ("limits", "linear_velocity", "0", "limits.linear_velocity", "> 0"),
    ("limits", "angular_velocity", "-1.0", "limits.angular_velocity", "> 0"),
    ("envelope", "goal_box", "[[0.6, 0, 0], [0.5, 1, 1]]", "envelope.goal_box", "exceeds"),
    ("envelope", "goal_box", "[[0.6, 0, 0]]", "envelope.goal_box", "lower"),
    ("envelope", "time_scale", "[2.0, 1.0]", "envelope.time_scale", "min <= max"),
    ("envelope", "goal_rotation", "4.0", "envelope.goal_rotation", "<= 3.14"),
    ("demo", "index", "-1", "demo.index", ">= 0"),
    ("demo", "window", "3", "demo.window", ">= 5"),
]


@pytest.mark.parametrize("section,key,value,field,fragment", BAD_FIELDS)
def test_bad_field_is_one_line_error_naming_the_field(tmp_path, section, key, value, field, fragment):
    text = FIG7_TASK
    if f"[{section}]" in text:
        text = text.replace(f"[{section}]\n", f"[{section}]\n{key} = {value}\n")
        text = "\n".join(line for line in text.splitlines()
                         if not (line.startswith(f"{key} =") and line != f"{key} = {value}"))
    else:
        text += f"\n[{section}]\n{key} = {value}\n"
    msg = one_line_error(load_problem, write(tmp_path, text))
    assert field in msg and fragment in msg, msg


def test_slightly_non_unit_quaternion_is_normalised(tmp_path):
    p = load_problem(write(tmp_path, FIG7_TASK + "goal_orientation = [1.005, 0.0, 0.0, 0.0]\n"))
    assert np.linalg.norm(p.task["goal_orientation"]) == pytest.approx(1.0, abs=1e-15)


@pytest.mark.parametrize("text,field", [
    ("[task]\ndt = 0.01\n", "[demo]"),
    ('[demo]\nbuiltin = "paper_fig7"\nlasa = "Angle"\n', "demo"),
    ('[demo]\nbuiltin = "paper_fig7"\nindex = 2\n', "demo.index"),
    ('[demo]\nbuiltin = "paper_fig7"\n[task]\ngoal_motion_duration = 2.0\n', "task.goal_motion_duration"),
    ('[demo]\nbuiltin = "paper_fig7"\n[task]\nduration = 1.0\ndt = 2.0\n', "task.dt"),
    ('[demo]\nbuiltin = "paper_fig7"\n[task]\nduration = 1000.0\ndt = 1e-5\n', "task.dt"),
    ('[demo]\nbuiltin = "paper_fig7"\n[robot]\nname = "panda"\nurdf = "a.urdf"\n', "robot"),
    ('[demo]\nbuiltin = "paper_fig7"\n[robot]\nurdf = "missing.urdf"\n', "robot.urdf"),
    ('demo = "paper_fig7"\n', "demo"),
    ('title = "x"\n[demo]\nbuiltin = "paper_fig7"\n', "title"),
    ('[demo]\nbuiltin = "paper_fig7"\n[task.sub]\ndt = 1\n', "task.sub"),
])
def test_structural_errors_name_the_field(tmp_path, text, field):
    msg = one_line_error(load_problem, write(tmp_path, text))
    assert f"{field}:" in msg or f"{field} " in msg, msg


def test_not_toml_or_not_a_file(tmp_path):
    msg = one_line_error(load_problem, write(tmp_path, "[demo\nbuiltin = 1\n"))
    assert "not valid TOML" in msg
    assert "no such problem file" in one_line_error(load_problem, tmp_path / "nope.toml")
    assert "folder" in one_line_error(load_problem, tmp_path)
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe[demo]\n")
    assert "UTF-8" in one_line_error(load_problem, tmp_path / "bin.toml")
    (tmp_path / "big.toml").write_bytes(b"#" * (2 << 20))
    assert "larger than" in one_line_error(load_problem, tmp_path / "big.toml")


# --------------------------------------------------------------------------- demonstration sources
def _demo():
    return builtin.demonstration("paper_fig7")


def test_csv_source_with_relative_path_and_scale(tmp_path, monkeypatch):
    d = _demo()
    (tmp_path / "data").mkdir()
    (tmp_path / "probs").mkdir()
    d.to_csv(tmp_path / "data" / "demo.csv")
    p = write(tmp_path / "probs", '[demo]\nfile = "../data/demo.csv"\nposition_scale = 2.0\n')
    monkeypatch.chdir(tmp_path / "data")                  # paths are relative to the file, not cwd
    got = load_problem(p).load_demonstration()
    np.testing.assert_allclose(got.position, 2.0 * d.position, rtol=1e-12)
    np.testing.assert_allclose(got.orientation, d.orientation, atol=1e-12)


def test_npz_source(tmp_path):
    d = _demo()
    np.savez(tmp_path / "demo.npz", t=d.t, position=d.position, orientation=d.orientation)
    got = load_problem(write(tmp_path, '[demo]\nfile = "demo.npz"\n')).load_demonstration()
    np.testing.assert_allclose(got.position, d.position)
    assert got.duration == pytest.approx(d.duration)


def test_npy_source_index_scale_duration(tmp_path):
    a = np.stack([np.hstack([_demo().position * 100 * (k + 1), _demo().orientation]) for k in range(2)])
    np.save(tmp_path / "tasks.npy", a)
    got = load_problem(write(tmp_path, '[demo]\nfile = "tasks.npy"\nindex = 1\nduration = 6.0\n')
                       ).load_demonstration()
    np.testing.assert_allclose(got.position, 2.0 * _demo().position, rtol=1e-12)  # default cm -> m
    assert got.duration == pytest.approx(6.0)


def test_robotasks_pouring_path_resolves():
    p = load_problem(PROBLEMS / "robotasks_pouring_safe.toml")
    assert pathlib.Path(p.path(p.demo["file"])) == POURING.resolve()
    d = p.load_demonstration()
    assert d.n_samples == 1000 and d.duration == pytest.approx(10.0)
    assert np.abs(d.position).max() < 2.0                  # metres, not centimetres


def test_lasa_source():
    p = load_problem(PROBLEMS / "lasa_angle.toml")
    d = p.load_demonstration()
    assert d.orientation is None and np.allclose(d.position[:, 2], 0.0)


@pytest.mark.parametrize("content,fragment", [
    (None, "no such file"),
    ("shape", "shape"),
    ("index", "out of range"),
    ("text", "cannot read"),
])
def test_bad_demo_files_name_demo_file(tmp_path, content, fragment):
    text = '[demo]\nfile = "demo.npy"\n'
    if content == "shape":
        np.save(tmp_path / "demo.npy", np.zeros((2, 100, 5)))
    elif content == "index":
        np.save(tmp_path / "demo.npy", np.stack([np.hstack([_demo().position, _demo().orientation])]))
        text += "index = 3\n"
    elif content == "text":
        (tmp_path / "demo.npy").write_text("not numpy")
    msg = one_line_error(lambda: load_problem(write(tmp_path, text)).load_demonstration())
    assert "demo.file" in msg and fragment in msg, msg


def test_bad_csv_demo_names_field_and_line(tmp_path):
    (tmp_path / "d.csv").write_text("t,x,y,z\n0,0,0,0\n0.1,1,oops,0\n")
    msg = one_line_error(lambda: load_problem(write(tmp_path, '[demo]\nfile = "d.csv"\n')).load_demonstration())
    assert "demo.file" in msg and "line 3" in msg


def test_duration_only_for_npy(tmp_path):
    _demo().to_csv(tmp_path / "d.csv")
    msg = one_line_error(load_problem, write(tmp_path, '[demo]\nfile = "d.csv"\nduration = 3.0\n'))
    assert "demo.duration" in msg


def test_orientation_task_fields_rejected_for_position_only_demo():
    p = builtin_problem("paper_fig4", ["task.goal_orientation=[1.0, 0.0, 0.0, 0.0]"])
    model = cdmp.fit(p.load_demonstration(), n_basis=6)
    msg = one_line_error(p.rollout_kwargs, model)
    assert "task.goal_orientation" in msg


# --------------------------------------------------------------------------- overrides
def test_overrides_set_typed_values():
    d = apply_overrides({"demo": {"builtin": "paper_fig7"}},
                        ["task.dt=0.005", "fit.method=gd", "task.goal_position=[0.5, 0.1, 0.3]",
                         'dmp.spatial_scaling="rotation"', "dmp.tau_adaptation=false"])
    assert d["task"] == {"dt": 0.005, "goal_position": [0.5, 0.1, 0.3]}
    assert d["fit"]["method"] == "gd" and d["dmp"] == {"spatial_scaling": "rotation",
                                                       "tau_adaptation": False}
    p = problem_from_dict(d)
    assert p.fit_options()["method"] == "gd"


@pytest.mark.parametrize("item", ["task.dt", "dt=0.1", "a.b.c=1", ".x=1"])
def test_bad_overrides(item):
    one_line_error(apply_overrides, {}, [item])


# --------------------------------------------------------------------------- fuzz
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.text(max_size=300))
def test_fuzz_problem_text_only_problem_errors(tmp_path, text):
    p = tmp_path / "f.toml"
    p.write_text(text, encoding="utf-8")
    try:
        load_problem(p)
    except ProblemError as e:
        assert "\n" not in str(e)


_values = st.recursive(st.none() | st.booleans() | st.integers(-5, 5) | st.floats(allow_nan=True)
                       | st.text(max_size=8),
                       lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c, max_size=3),
                       max_leaves=10)
_keys = st.sampled_from(["demo", "dmp", "fit", "limits", "task", "envelope", "robot", "name", "x"])
_fields = st.sampled_from(sorted({k for s in cdmp.app.problem.SCHEMA.values() for k in s} | {"zz"}))


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(_keys, st.dictionaries(_fields, _values, max_size=4) | _values, max_size=5))
def test_fuzz_problem_dicts_only_problem_errors(data):
    try:
        problem_from_dict(data)
    except ProblemError as e:
        assert "\n" not in str(e)


def test_read_problem_data_returns_raw_table():
    d = read_problem_data(PROBLEMS / "paper_fig4_moving_goal.toml")
    assert d["demo"] == {"builtin": "paper_fig4"} and d["task"]["goal_velocity"] == [0.0, 0.05, 0.0]
