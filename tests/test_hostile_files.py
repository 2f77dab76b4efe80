"""Hostile and broken files (issue 21): every case reaches a clean one-line error (exit 1) or
succeeds -- never an internal error (exit 3) -- invalid models are refused, outputs are all or
nothing, and the compiled cache repairs what is broken."""

import json
import os
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import cdmp
from cdmp.app import cli
from cdmp.app.builtin import demonstration
from cdmp.choices import ROBOT_NAMES
from cdmp.io import staged_dir
from cdmp.model import compiled
from cdmp.online.robot import ROBOTS

from conftest import ROOT

PROBLEMS = ROOT / "problems"
BASE = """
[demo]
builtin = "paper_fig4"
[dmp]
n_basis = 10
[limits]
linear_velocity = 0.25
[task]
duration = 4.0
dt = 0.004
"""


def code_of(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert code != cli.EXIT_INTERNAL, err
    return code, err


def problem_file(tmp_path, text, name="p.toml"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


# ------------------------------------------------------------------ problem files
@pytest.mark.parametrize("text, needle", [
    (BASE.replace("n_basis = 10", "n_basis = " + "9" * 401), "n_basis"),
    (BASE.replace("duration = 4.0", "duration = " + "1" * 401), "duration"),
    (BASE + "[envelope]\ngoal_speed = " + "[" * 5000 + "]" * 5000 + "\n", "nested"),
    (BASE + "[envelope]\ngoal_speed = " + "{a=" * 3000 + "1" + "}" * 3000 + "\n", "nested"),
    (BASE.replace("n_basis = 10", "n_basis = " + "7" * 5000), "n_basis|value"),
    ('[demo]\nlasa = "__class__"\n', "LASA|lasa"),
    (BASE + '[robot]\nname = "r2d2"\n', "robot.name"),
])
def test_bad_problem_values_exit_1_naming_the_field(tmp_path, capsys, text, needle):
    code, err = code_of(capsys, "check", problem_file(tmp_path, text))
    assert code == cli.EXIT_INPUT and err.count("\n") == 1
    assert any(n in err for n in needle.split("|")), err


@pytest.mark.parametrize("override", ["dmp.n_basis=" + "9" * 401, "task.dt=" + "[" * 3000 + "]" * 3000])
def test_bad_overrides_exit_1(capsys, override):
    code, err = code_of(capsys, "check", "--set", override)
    assert code == cli.EXIT_INPUT, err


def test_robot_names_are_one_list():
    assert set(ROBOTS) == set(ROBOT_NAMES)


# ------------------------------------------------------------------ data files
def _pouring_array():
    t = np.linspace(0, 1, 50)
    p = np.stack([t, t ** 2, np.sin(t)], 1) * 10
    q = np.tile([1.0, 0.0, 0.0, 0.0], (50, 1))
    return np.concatenate([p, q], 1)[None]


def _demo_problem(tmp_path, name, extra=""):
    return problem_file(tmp_path, f'[demo]\nfile = "{name}"\n{extra}\n[task]\nduration = 2.0\n')


def test_npz_named_npy_and_npy_named_npz(tmp_path, capsys):
    np.savez(tmp_path / "a.npz", t=np.linspace(0, 1, 50), position=_pouring_array()[0, :, :3])
    os.rename(tmp_path / "a.npz", tmp_path / "a.npy")
    code, err = code_of(capsys, "check", _demo_problem(tmp_path, "a.npy"))
    assert code == cli.EXIT_INPUT and "npz" in err
    np.save(tmp_path / "b.npy", _pouring_array())
    os.rename(tmp_path / "b.npy", tmp_path / "b.npz")
    code, err = code_of(capsys, "check", _demo_problem(tmp_path, "b.npz"))
    assert code == cli.EXIT_INPUT and "npy" in err


@pytest.mark.parametrize("kind", ["str", "complex"])
def test_non_real_arrays_are_refused(tmp_path, capsys, kind):
    a = _pouring_array()
    a = a.astype(str) if kind == "str" else a.astype(complex) * (1 + 1j)
    np.save(tmp_path / "a.npy", a)
    np.savez(tmp_path / "b.npz", t=np.linspace(0, 1, 50), position=a[0, :, :3])
    for name in ("a.npy", "b.npz"):
        code, err = code_of(capsys, "check", _demo_problem(tmp_path, name))
        assert code == cli.EXIT_INPUT and "real numbers" in err, err


def test_truncated_npz(tmp_path, capsys):
    np.savez(tmp_path / "a.npz", t=np.linspace(0, 1, 500), position=np.random.default_rng(0).normal(size=(500, 3)))
    data = (tmp_path / "a.npz").read_bytes()
    (tmp_path / "a.npz").write_bytes(data[: len(data) // 2])
    code, err = code_of(capsys, "check", _demo_problem(tmp_path, "a.npz"))
    assert code == cli.EXIT_INPUT and "a.npz" in err


def test_csv_with_a_byte_order_mark_is_read(tmp_path):
    demo = demonstration("paper_fig4")
    demo.to_csv(tmp_path / "d.csv")
    (tmp_path / "b.csv").write_bytes(b"\xef\xbb\xbf" + (tmp_path / "d.csv").read_bytes())
    back = cdmp.Demonstration.from_csv(tmp_path / "b.csv")
    assert np.array_equal(back.position, demo.position)


def test_complex_arrays_given_directly_are_refused():
    t = np.linspace(0, 1, 20)
    with pytest.raises(cdmp.InvalidDemonstrationError, match="complex"):
        cdmp.Demonstration(t, np.stack([t, t, t], 1) * (1 + 1j))


# ------------------------------------------------------------------ model files
@pytest.fixture(scope="module")
def model_dict():
    return cdmp.fit(demonstration("paper_fig7"), n_basis=10).to_dict()


@pytest.mark.parametrize("edit, needle", [
    (lambda d: d.update(widths=[-1.0] * 10), "widths"),
    (lambda d: d.update(widths=[0.0] * 10), "widths"),
    (lambda d: d.update(centers=[0.5] * 10), "centers"),
    (lambda d: d.update(mask_position=[5.0, -3.0, 0.5]), "mask_position"),
    (lambda d: d.update(goal_orientation=[2.0, 0.0, 0.0, 0.0]), "goal_orientation"),
    (lambda d: d["params"].update(n_basis=2000), "n_basis"),
    (lambda d: d.update(tau_d=0.0), "tau_d"),
])
def test_invalid_models_are_refused(model_dict, edit, needle):
    d = json.loads(json.dumps(model_dict))
    edit(d)
    with pytest.raises(cdmp.ModelFileError, match=needle):
        cdmp.CompositeDMP.from_dict(d)


@pytest.mark.parametrize("text", ["[" * 100_000, '{"format": ' + "1" * 5000 + "}"])
def test_hostile_model_json(tmp_path, capsys, text):
    p = tmp_path / "m.json"
    p.write_text(text)
    code, err = code_of(capsys, "plan", p, "--out", tmp_path / "t.csv")
    assert code == cli.EXIT_INPUT and "m.json" in err


def test_plan_shorter_than_one_step(tmp_path, capsys, model_dict):
    p = tmp_path / "m.json"
    p.write_text(json.dumps(model_dict))
    code, err = code_of(capsys, "plan", p, "--duration", "1e-6", "--out", tmp_path / "t.csv")
    assert code == cli.EXIT_INPUT and "duration" in err
    assert not (tmp_path / "t.csv").exists()


# ------------------------------------------------------------------ outputs
def test_fit_out_does_not_overwrite_another_file(tmp_path, capsys):
    target = tmp_path / "notes.txt"
    target.write_text("my notes")
    code, err = code_of(capsys, "fit", problem_file(tmp_path, BASE), "--out", target)
    assert code == cli.EXIT_INPUT and "notes.txt" in err and "not overwritten" in err
    assert target.read_text() == "my notes"


def test_solve_out_on_a_file_fails_before_any_work(tmp_path, capsys):
    target = tmp_path / "out"
    target.write_text("x")
    code, err = code_of(capsys, "solve", problem_file(tmp_path, BASE), "--out", target, "--no-plots")
    assert code == cli.EXIT_INPUT and "is a file" in err
    assert "fitting" not in err            # no progress line: it stopped before the fit


def test_write_errors_name_the_target(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        if os.access(folder, os.W_OK):     # root ignores the mode: use a path under a file instead
            (tmp_path / "f").write_text("")
            target = tmp_path / "f" / "r.json"
        else:
            target = folder / "r.json"
        with pytest.raises(cdmp.OutputError, match="r.json") as e:
            cdmp.io.atomic_write_json(target, {"a": 1})
        assert ".tmp-" not in str(e.value)
    finally:
        folder.chmod(0o700)


def test_output_folder_is_all_or_nothing(tmp_path):
    out = tmp_path / "result"
    with pytest.raises(KeyboardInterrupt):
        with staged_dir(out) as tmp:
            (tmp_path / "result.log").write_text("")
            open(os.path.join(tmp, "model.json"), "w").close()
            raise KeyboardInterrupt            # Ctrl-C after the model, before the report
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["result.log"]
    out.mkdir()
    (out / "report.json").write_text("old")
    with pytest.raises(RuntimeError):
        with staged_dir(out) as tmp:
            open(os.path.join(tmp, "report.json"), "w").write("new")
            raise RuntimeError("figure failed")
    assert (out / "report.json").read_text() == "old"
    with staged_dir(out) as tmp:
        open(os.path.join(tmp, "report.json"), "w").write("new")
    assert (out / "report.json").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result", "result.log"]


# ------------------------------------------------------------------ the compiled cache
_LATER_RUN = """
import warnings, casadi as ca
from cdmp.model import compiled
x = ca.SX.sym("x")
fn = ca.Function("{name}", [x], [{k} * x + ca.sin(x)])
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    f = compiled.compile_function(fn)
print(f.backend, repr(f(0.3)[0].item()), sum("rebuilding" in str(w.message) for w in caught))
"""


def _later_run(tmp_path, name, k):
    """A later process using the cache (in-process, the dynamic loader would hand back the
    library it already mapped under that path)."""
    env = dict(os.environ, CDMP_CACHE_DIR=str(tmp_path), PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", _LATER_RUN.format(name=name, k=k)], capture_output=True,
                       text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    backend, value, rebuilt = r.stdout.split()
    return backend, float(value), int(rebuilt)


@pytest.mark.parametrize("damage", ["truncate", "no symbol", "other function"])
def test_broken_cached_library_is_rebuilt_once(tmp_path, damage):
    if compiled.compiler() is None:
        pytest.skip("no C compiler on this machine")     # the interpreted path is tested elsewhere
    name = f"cdmp_t_{damage.replace(' ', '_')}"
    assert _later_run(tmp_path, name, 2.0) == ("compiled", 2.0 * 0.3 + np.sin(0.3), 0)
    (lib,) = [p for p in tmp_path.iterdir() if p.suffix == ".so"]
    if damage == "truncate":
        bad = lib.read_bytes()[:100]
    else:                   # the library of another function, or of other code under this name
        _later_run(tmp_path, name if damage == "other function" else "cdmp_t_other", 5.0)
        (other,) = [p for p in tmp_path.iterdir() if p.suffix == ".so" and p != lib]
        bad = other.read_bytes()
    lib.write_bytes(bad)
    backend, value, rebuilt = _later_run(tmp_path, name, 2.0)
    assert (backend, rebuilt) == ("compiled", 1) and value == pytest.approx(2.0 * 0.3 + np.sin(0.3), rel=1e-15)
    assert _later_run(tmp_path, name, 2.0)[2] == 0          # repaired: no second warning


# ------------------------------------------------------------------ fuzz: exit 0/1, never 3
@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(cut=st.integers(0, len(BASE)), junk=st.text(max_size=40), pos=st.integers(0, len(BASE)))
def test_problem_loader_fuzz(tmp_path, capsys, cut, junk, pos):
    text = BASE[:cut] + junk + BASE[cut:] if pos % 2 else BASE[:pos] + junk + BASE[cut:]
    code_of(capsys, "check", problem_file(tmp_path, text, "fuzz.toml"))


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(["centers", "widths", "tau_d", "mask_position", "weights_position",
                            "start_orientation", "version", "params.n_basis", "params.alpha_z",
                            "params.spatial_scaling", "params"]),
       value=st.one_of(st.none(), st.booleans(), st.integers(-10**30, 10**30), st.floats(allow_nan=True),
                       st.text(max_size=5), st.lists(st.floats(-2, 2), max_size=12)))
def test_model_loader_fuzz(tmp_path, model_dict, key, value):
    d = json.loads(json.dumps(model_dict))
    section, _, name = key.rpartition(".")
    (d[section] if section else d)[name] = value
    p = tmp_path / "fuzz.json"
    p.write_text(json.dumps(d))
    try:
        cdmp.CompositeDMP.load(p)
    except cdmp.CdmpError:
        pass


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=300), kind=st.sampled_from(["a.npy", "a.npz", "a.csv"]))
def test_data_file_fuzz_through_the_command(tmp_path, capsys, data, kind):
    if kind == "a.npz" and data[:1] == b"Z":       # a valid zip header, then random members
        buf = tmp_path / "z.npz"
        with zipfile.ZipFile(buf, "w") as z:
            z.writestr("t.npy", data)
        data = buf.read_bytes()
    (tmp_path / kind).write_bytes(data)
    code_of(capsys, "check", _demo_problem(tmp_path, kind))
