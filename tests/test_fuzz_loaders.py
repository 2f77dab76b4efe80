"""Fuzzing the file loaders (issue 8): whatever the bytes, only CdmpError subclasses escape."""

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import cdmp

FUZZ = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

csv_like = st.one_of(
    st.binary(max_size=400),
    st.text(alphabet="t,xyzqw0123456789.-e\n nanif", max_size=400).map(lambda s: s.encode()),
    st.lists(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=3)),
                      min_size=0, max_size=9), max_size=30)
    .map(lambda rows: ("t,x,y,z,qw,qx,qy,qz\n" + "\n".join(",".join(map(str, r)) for r in rows)).encode()),
)


def _expect_cdmp_error_or_ok(fn):
    try:
        fn()
    except cdmp.CdmpError:
        pass


@FUZZ
@given(data=csv_like)
def test_csv_loader_fuzz(tmp_path, data):
    p = tmp_path / "f.csv"
    p.write_bytes(data)
    _expect_cdmp_error_or_ok(lambda: cdmp.Demonstration.from_csv(p))


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.floats(allow_nan=False), st.integers(), st.text(max_size=5)),
    lambda c: st.one_of(st.lists(c, max_size=5), st.dictionaries(st.text(max_size=8), c, max_size=5)),
    max_leaves=30)


@FUZZ
@given(data=st.one_of(st.binary(max_size=300), json_values.map(lambda v: json.dumps(v).encode())))
def test_model_loader_fuzz(tmp_path, data):
    p = tmp_path / "m.json"
    p.write_bytes(data)
    _expect_cdmp_error_or_ok(lambda: cdmp.CompositeDMP.load(p))


@FUZZ
@given(field=st.sampled_from(["params", "weights_position", "centers", "tau_d", "start_position",
                              "goal_orientation", "mask_position", "version"]),
       value=json_values)
def test_model_loader_field_corruption(tmp_path, field, value):
    """A valid model with one field replaced by arbitrary JSON loads or fails cleanly."""
    t = np.linspace(0, 1, 50)
    demo = cdmp.Demonstration(t, np.stack([t, t**2, 0 * t], 1))
    d = cdmp.fit(demo, n_basis=6).to_dict()
    d[field] = value
    p = tmp_path / "m.json"
    p.write_text(json.dumps(d))
    _expect_cdmp_error_or_ok(lambda: cdmp.CompositeDMP.load(p))


@FUZZ
@given(data=st.binary(max_size=600))
def test_npy_and_npz_loaders_fuzz(tmp_path, data):
    for name, loader in (("f.npy", cdmp.Demonstration.from_robotasks), ("f.npz", cdmp.Demonstration.from_npz)):
        p = tmp_path / name
        p.write_bytes(data)
        _expect_cdmp_error_or_ok(lambda loader=loader, p=p: loader(p))


def test_npy_with_pickled_objects_is_refused(tmp_path):
    p = tmp_path / "obj.npy"
    np.save(p, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    try:
        cdmp.Demonstration.from_robotasks(p)
    except cdmp.InvalidDemonstrationError as e:
        assert "pickle" in str(e).lower() or "cannot read" in str(e)
    else:
        raise AssertionError("an object array must not load")


def test_atomic_write_keeps_usual_permissions_and_no_temp_files(tmp_path):
    import os
    import stat

    from cdmp.io import atomic_write_json
    target = tmp_path / "out" / "r.json"
    atomic_write_json(target, {"a": 1})
    mode = stat.S_IMODE(os.stat(target).st_mode)
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask
    assert [p.name for p in target.parent.iterdir()] == ["r.json"]
    with pytest.raises(cdmp.CdmpError, match="jsonable"):     # refused: nothing half-written
        atomic_write_json(target, {"bad": float("nan")})
    assert target.read_text().strip() == '{\n  "a": 1\n}'
    assert [p.name for p in target.parent.iterdir()] == ["r.json"]
