"""The symbolic model: outputs are consistent derivatives; compiled == interpreted; state round trips."""

import numpy as np
import pytest

import cdmp
from cdmp import quaternion as Q
from cdmp.model.compiled import compile_function


def synthetic_demo(ori=True, T=600, dur=3.0):
    t = np.linspace(0, dur, T)
    s = t / dur
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5
    p = np.stack([0.3 * mj, 0.1 * np.sin(np.pi * s), 0.05 * mj], 1)
    q = Q.from_rotation_vector(np.stack([1.2 * mj, 0.3 * np.sin(np.pi * s), -0.2 * mj], 1)) if ori else None
    return cdmp.Demonstration(t, p, q)


@pytest.fixture(scope="module")
def model():
    return cdmp.fit(synthetic_demo(), n_basis=15)


def test_outputs_are_consistent_derivatives(model):
    """velocity = d/dt position, acceleration = d/dt velocity, omega = 2 vec(qdot q*),
    omega_dot = d/dt omega — checked by central differences on a fine moving-goal rollout."""
    dt = 1e-3
    tr = model.rollout(goal_position=model.goal_position + [0.05, -0.02, 0.03], goal_velocity=[0.02, 0, 0.01],
                       goal_angular_velocity=[0.1, -0.05, 0.2], goal_motion_duration=1.0, duration=3.0, dt=dt)
    c = slice(2, -2)
    fd = lambda y: np.gradient(y, dt, axis=0)  # noqa: E731
    # exclude the samples next to the goal's stop (its velocity jumps there)
    keep = np.abs(tr.t - 1.0) > 3 * dt
    keep[:2] = keep[-2:] = False
    assert np.abs(fd(tr.position) - tr.velocity)[keep].max() < 1e-5
    assert np.abs(fd(tr.velocity) - tr.acceleration)[keep].max() < 1e-4
    w_fd = 2 * Q.multiply(fd(tr.orientation), Q.conjugate(tr.orientation))[:, 1:]
    assert np.abs(w_fd - tr.angular_velocity)[keep].max() < 1e-4      # O(dt^2) truncation
    assert np.abs(fd(tr.angular_velocity) - tr.angular_acceleration)[keep].max() < 1e-3
    assert np.allclose(np.linalg.norm(tr.orientation, axis=1), 1, atol=1e-12)
    del c


@pytest.mark.parametrize("name", ["step", "init_state", "output"])
def test_compiled_equals_interpreted(model, name, rng):
    fn = getattr(model.symbolic, name)
    comp, interp = compile_function(fn), compile_function(fn, compile=False)
    assert interp.backend == "interpreted"
    for _ in range(20):
        args = []
        for i in range(fn.n_in()):
            shape = fn.size_in(i)
            a = rng.uniform(0.1, 1.0, size=shape)
            args.append(a)
        if name != "init_state":
            args[-1] = model.param_vector()
        else:
            args[-1] = model.param_vector()
            args[0][3:7, 0] = Q.normalize(args[0][3:7, 0])
        for x, y in zip(comp(*args), interp(*args)):
            assert np.allclose(x, y, rtol=1e-12, atol=1e-12)
    if comp.backend != "compiled":
        pytest.fail("no C compiler: the compiled path was not exercised")


def test_basis_is_normalised_everywhere_and_compiled_truncation_is_invisible(model):
    """phi(x) / G(x) sums to 1 at every phase where the gate G is open, also far below the last
    centre (no underflow to a zero forcing term); the compiled basis (terms below exp(-40)
    relative dropped) matches the exact normalised RBFs to 1e-15. The paper's gate is G(x) = x;
    the finite gate G(x) = (x - x_e)+ / (1 - x_e) is exactly 0 from x_e = exp(-alpha_x) down."""
    x = np.concatenate([np.geomspace(1e-8, 1.0, 400), [0.0]])
    c, h = model.centers, model.widths
    a = h[None] * (x[:, None] - c[None]) ** 2
    psi = np.exp(a.min(1, keepdims=True) - a)
    for gating in ("phase", "finite"):
        m = cdmp.CompositeDMP.from_dict({**model.to_dict(), "params": {**model.to_dict()["params"], "gating": gating}})
        Phi = m.basis_matrix(x)
        x_e = m.params.x_end
        gate = np.maximum(x - x_e, 0.0) / (1.0 - x_e)
        exact = gate[:, None] * psi / psi.sum(1, keepdims=True)
        assert np.abs(Phi - exact).max() < 1e-15
        open_ = gate > 0
        assert np.allclose(Phi[open_].sum(1) / gate[open_], 1.0, rtol=1e-14)
        assert np.all(Phi[~open_] == 0.0) and (gating == "finite") == (~open_[:-1]).any()
        if gating == "phase":
            assert np.argmax(Phi[0]) == m.params.n_basis - 1      # late phase: the last RBF


def test_rollout_chunk_shares_one_parameter_vector(model):
    """The chunked rollout passes one P to all its steps: its work memory is a few step
    buffers, not K copies of P (CasADi's mapaccum maps every input, which had copied the
    parameter vector 256 times per call)."""
    import casadi as ca

    from cdmp.model.primitive import CHUNK
    fn = model.symbolic.rollout_chunk(CHUNK)
    n_p = model.symbolic.layout.size
    st = model.structure
    own = CHUNK * (st.n_state + st.n_out) + 50 * n_p     # the outputs, plus step scratch
    assert fn.sz_w() < own, (fn.sz_w(), own)
    mapped = model.symbolic.step.mapaccum("acc", CHUNK)
    wrapped = ca.Function("m", fn.mx_in(), mapped(*fn.mx_in()))
    assert wrapped.sz_w() > own         # the bound above catches the copy it guards against


def test_init_state_reproduces_pose_and_twist(model, rng):
    """init_state inverts the output map: outputs at the initial state give back the pose and twist."""
    P = model.param_vector()
    f_init, f_out = model.compiled("init_state"), model.compiled("output")
    for _ in range(20):
        p = rng.normal(size=3) * 0.2
        q = Q.normalize(rng.normal(size=4))
        v, w = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.5
        u = np.concatenate([rng.normal(size=3), rng.normal(size=3) * 0.05, Q.normalize(rng.normal(size=4)),
                            rng.normal(size=3) * 0.1])
        (s,) = f_init(np.concatenate([p, q]), np.concatenate([v, w]), u, P)
        (y,) = f_out(s, u, P)
        y = y.ravel()
        assert np.allclose(y[0:3], p, atol=1e-12) and np.allclose(y[3:6], v, atol=1e-12)
        assert Q.angle_between(y[9:13], q) < 1e-7
        assert np.allclose(y[13:16], w, atol=1e-9)


def test_position_only_model_matches_composite_position():
    d = synthetic_demo()
    dp = cdmp.Demonstration(d.t, d.position)
    m_full, m_pos = cdmp.fit(d, n_basis=12), cdmp.fit(dp, n_basis=12)
    a = m_full.rollout(goal_position=[0.4, 0.1, 0.0], dt=0.005)
    b = m_pos.rollout(goal_position=[0.4, 0.1, 0.0], dt=0.005)
    # the tau law weighs orientation too, so compare with tau adaptation off
    m_full2 = cdmp.fit(d, n_basis=12, tau_adaptation=False)
    m_pos2 = cdmp.fit(dp, n_basis=12, tau_adaptation=False)
    a = m_full2.rollout(goal_position=[0.4, 0.1, 0.0], dt=0.005)
    b = m_pos2.rollout(goal_position=[0.4, 0.1, 0.0], dt=0.005)
    assert b.orientation is None
    assert np.abs(a.position - b.position).max() < 1e-12
    with pytest.raises(cdmp.InvalidInputError, match="position-only"):
        m_pos.rollout(goal_orientation=[1, 0, 0, 0])


def _tiny_function(tag):
    import casadi as ca
    x = ca.SX.sym("x")
    return ca.Function(f"cdmp_test_{tag}", [x], [ca.exp(-x**2) + ca.sin(x)])


def test_compiler_rejecting_march_native_still_compiles(tmp_path, monkeypatch):
    """A C compiler without -march=native (e.g. an old clang, a cross compiler) builds the
    portable library instead of falling back to the slow interpreted path."""
    import shutil
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        pytest.fail("no C compiler: the compiled path cannot be exercised")
    cc = tmp_path / "picky-cc"
    cc.write_text("#!/bin/sh\nfor a in \"$@\"; do [ \"$a\" = -march=native ] && exit 1; done\n"
                  f"exec {gcc} \"$@\"\n")
    cc.chmod(0o755)
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("CDMP_CACHE_DIR", str(tmp_path / "cache"))
    cf = compile_function(_tiny_function("picky"))
    assert cf.backend == "compiled"
    assert np.isclose(cf(0.3)[0].item(), np.exp(-0.09) + np.sin(0.3), rtol=1e-14)


def test_portable_and_native_builds_are_cached_apart(tmp_path, monkeypatch):
    """CDMP_PORTABLE=1 builds without -march=native under another cache key, so a cache folder
    shared between machines never serves a CPU-specific library to the wrong one."""
    import os

    from cdmp.model import compiled
    monkeypatch.setenv("CDMP_CACHE_DIR", str(tmp_path))
    fn = _tiny_function("flags")
    a = compile_function(fn)
    compiled.forget_loaded()                          # forget the in-process copy
    monkeypatch.setenv("CDMP_PORTABLE", "1")
    b = compile_function(fn)
    libs = sorted(os.listdir(tmp_path))
    assert a.backend == b.backend == "compiled"
    assert len(libs) == 2 and a.lib_path != b.lib_path, libs
    assert np.isclose(a(0.7)[0].item(), b(0.7)[0].item(), rtol=1e-15)


def test_a_function_object_compiled_once_is_not_hashed_again(tmp_path, monkeypatch):
    """The same casadi.Function object (the lru-cached builders' output) gets the same compiled
    callable without being serialised and hashed again (that cost ~4 ms per function at every
    set_obstacles); forget_loaded forgets it; an equal but new object is hashed and finds it."""
    from cdmp.model import compiled
    monkeypatch.setenv("CDMP_CACHE_DIR", str(tmp_path))
    fn = _tiny_function("memo")
    a = compile_function(fn)
    calls = []
    real = compiled.hashlib.sha256
    monkeypatch.setattr(compiled.hashlib, "sha256", lambda *x: calls.append(1) or real(*x))
    assert compile_function(fn) is a and not calls
    assert compile_function(_tiny_function("memo")) is a and len(calls) == 1     # by content
    compiled.forget_loaded()
    b = compile_function(fn)
    assert b is not a and len(calls) >= 2 and b.backend == a.backend == "compiled"


def _use_broken_compiler(tmp_path, monkeypatch):
    """CC is a compiler that always fails (saying 'cc: internal error'); a fresh cache."""
    from cdmp.model import compiled
    cc = tmp_path / "broken-cc"
    cc.write_text("#!/bin/sh\necho 'cc: internal error' >&2\nexit 1\n")
    cc.chmod(0o755)
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("CDMP_CACHE_DIR", str(tmp_path / "cache"))
    compiled.forget_loaded()


def test_broken_compiler_falls_back_to_interpreted_with_one_warning(tmp_path, monkeypatch):
    from cdmp.errors import CdmpWarning
    _use_broken_compiler(tmp_path, monkeypatch)
    with pytest.warns(CdmpWarning, match="interpreted"):
        cf = compile_function(_tiny_function("broken"))
    assert cf.backend == "interpreted"
    assert np.isclose(cf(0.3)[0].item(), np.exp(-0.09) + np.sin(0.3), rtol=1e-14)


def test_forced_compilation_raises_compilation_error(tmp_path, monkeypatch):
    """``compile=True`` is documented to force: a failing compiler raises CompilationError
    (``compile=None`` falls back to interpreted code, tested above)."""
    import casadi as ca

    from cdmp.model import compiled
    _use_broken_compiler(tmp_path, monkeypatch)
    x = ca.SX.sym("x")
    fn = ca.Function("cdmp_forced_test", [x], [x * 3.0])
    with pytest.raises(cdmp.CompilationError, match="internal error"):
        compiled.compile_function(fn, compile=True)
    f = compiled.compile_function(fn, compile=False)
    assert f.backend == "interpreted" and f(2.0)[0].item() == 6.0


@pytest.fixture(autouse=True)
def _fresh_compile_state():
    """Tests here change CC and CDMP_CACHE_DIR: no loaded library outlives its test."""
    from cdmp.model import compiled
    yield
    compiled.forget_loaded()
