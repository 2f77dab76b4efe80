"""Demonstration validation, repairs and the differentiator."""


import numpy as np
import pytest

import cdmp
from cdmp import quaternion as Q
from cdmp.demonstration import local_polynomial_derivatives
from cdmp.errors import InvalidDemonstrationError


def simple(T=50, ori=True):
    t = np.linspace(0, 2, T)
    p = np.stack([t, t**2, np.sin(t)], 1) * 0.1
    q = Q.from_rotation_vector(np.stack([0.3 * t, 0.1 * t, 0 * t], 1)) if ori else None
    return t, p, q


def test_differentiator_exact_for_cubics_nonuniform(rng):
    t = np.sort(rng.uniform(0, 3, 200))
    t = np.unique(t)
    y = np.stack([1 + 2 * t - t**2 + 0.5 * t**3, -t**3], 1)
    ys, dy, ddy = local_polynomial_derivatives(t, y)
    assert np.allclose(ys, y, atol=1e-9)
    assert np.allclose(dy, np.stack([2 - 2 * t + 1.5 * t**2, -3 * t**2], 1), atol=1e-7)
    assert np.allclose(ddy, np.stack([-2 + 3 * t, -6 * t], 1), atol=1e-5)


@pytest.mark.parametrize("T,window", [(5, 5), (9, 9), (12, 9), (200, 9), (200, 21)])
def test_uniform_grid_path_is_the_local_fit(rng, T, window):
    """The uniform-grid (Savitzky-Golay) path equals a per-sample cubic fit to the same window."""
    t = 0.3 + 0.01 * np.arange(T)
    y = rng.normal(size=(T, 2))
    ys, dy, ddy = local_polynomial_derivatives(t, y, window)
    w = min(window, T if T % 2 else T - 1)
    for k in range(T):
        a = min(max(k - w // 2, 0), T - w)
        c = np.polynomial.polynomial.polyfit(t[a:a + w] - t[k], y[a:a + w], 3)
        assert np.allclose([ys[k], dy[k], ddy[k]], [c[0], c[1], 2 * c[2]], rtol=1e-9, atol=1e-9)


def test_differentiator_reduces_noise(rng):
    t = np.linspace(0, 10, 1000)
    y = np.sin(t)[:, None]
    noisy = y + rng.normal(scale=1e-3, size=y.shape)
    _, dy, _ = local_polynomial_derivatives(t, noisy)
    naive = np.gradient(noisy[:, 0], t)
    assert np.std(dy[:, 0] - np.cos(t)) < 0.5 * np.std(naive - np.cos(t))


def test_derivatives_of_a_known_motion():
    t = np.linspace(0, 2, 400)
    w = np.array([0.3, -0.2, 0.5])
    q = Q.from_rotation_vector(t[:, None] * w[None, :])        # constant angular velocity
    p = np.stack([t**2, t, 0 * t], 1)
    d = cdmp.Demonstration(t, p, q)
    assert np.allclose(d.velocity, np.stack([2 * t, 1 + 0 * t, 0 * t], 1), atol=1e-8)
    assert np.allclose(d.acceleration[:, 0], 2, atol=1e-6)
    assert np.allclose(d.angular_velocity, w, atol=1e-7)
    assert np.allclose(d.angular_acceleration, 0, atol=1e-5)


@pytest.mark.parametrize("mutate,match", [
    (lambda t, p, q: (t, np.where(np.arange(50)[:, None] == 7, np.nan, p), q), "non-finite.*sample 7"),
    (lambda t, p, q: (t, p[:-1], q), "samples"),
    (lambda t, p, q: (np.concatenate([t[:5], t[4:5], t[6:]]), p, q), "strictly increasing"),
    (lambda t, p, q: (t[::-1], p, q), "strictly increasing"),
    (lambda t, p, q: (t[:3], p[:3], q[:3]), "at least 5"),
    (lambda t, p, q: (t, p[:, :2], q), r"shape \(T, 3\)"),
    (lambda t, p, q: (t, p, q * 0), "norm"),
    (lambda t, p, q: (t, p, q * 1.2), "norm"),
    (lambda t, p, q: (t, np.zeros_like(p), np.tile(q[:1], (50, 1))), "standstill"),
    (lambda t, p, q: (t, p, np.vstack([q[:20], Q.multiply(Q.from_rotation_vector([0, 2.0, 0]), q[20:])])),
     "jumps.*samples 19 and 20"),
])
def test_bad_demonstrations_raise_specific_errors(mutate, match):
    t, p, q = mutate(*simple())
    with pytest.raises(InvalidDemonstrationError, match=match):
        cdmp.Demonstration(t, p, q)


def test_slightly_non_unit_is_normalised():
    t, p, q = simple()
    d = cdmp.Demonstration(t, p, q * (1 + 0.5 * cdmp.demonstration.UNIT_NORM_TOLERANCE))
    assert np.allclose(np.linalg.norm(d.orientation, axis=1), 1, atol=1e-15)


def test_sign_chatter_fixed_with_warning():
    t, p, q = simple()
    bad = q.copy()
    bad[[3, 10, 11, 30]] *= -1
    with pytest.warns(cdmp.CdmpWarning, match="fixed 6 quaternion sign flip"):
        d = cdmp.Demonstration(t, p, bad)
    assert d.n_flips == 6
    assert np.allclose(d.orientation, q)


def test_start_equals_goal_is_accepted():
    t = np.linspace(0, 2, 100)
    p = np.stack([np.sin(np.pi * t), np.sin(2 * np.pi * t), 0 * t], 1) * 0.1   # a loop
    d = cdmp.Demonstration(t, p)
    assert np.allclose(d.position[0], d.position[-1], atol=1e-12)


def test_csv_round_trip(tmp_path):
    d = cdmp.Demonstration(*simple())
    path = tmp_path / "demo.csv"
    d.to_csv(path)
    e = cdmp.Demonstration.from_csv(path)
    assert np.allclose(e.t, d.t) and np.allclose(e.position, d.position)
    assert np.allclose(e.orientation, d.orientation)


@pytest.mark.parametrize("text,match", [
    ("", "empty"), ("a,b,c\n1,2,3\n", "lacks column"), ("t,x,y,z\n0,1,2,oops\n", "line 2"),
    ("t,x,y,z,qw\n0,0,0,0,1\n", "qw,qx,qy,qz"),
])
def test_malformed_csv(tmp_path, text, match):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InvalidDemonstrationError, match=match):
        cdmp.Demonstration.from_csv(path)


def test_missing_file():
    with pytest.raises(InvalidDemonstrationError, match="no such file"):
        cdmp.Demonstration.from_csv("/nonexistent/demo.csv")


def test_robotasks_loader_units(data_dir):
    d = cdmp.Demonstration.from_robotasks(data_dir / "robotasks9" / "pouring.npy", 0)
    raw = np.load(data_dir / "robotasks9" / "pouring.npy")[0]
    assert np.allclose(d.position, raw[:, :3] * 0.01)
    assert d.n_samples == 1000 and d.duration == pytest.approx(10.0)
    with pytest.raises(InvalidDemonstrationError, match="out of range"):
        cdmp.Demonstration.from_robotasks(data_dir / "robotasks9" / "pouring.npy", 9)


def test_lasa_loader():
    d = cdmp.Demonstration.from_lasa("Angle", 0)
    assert d.orientation is None and np.all(d.position[:, 2] == 0)
    assert np.abs(d.position).max() < 0.1            # mm -> m
    with pytest.raises(InvalidDemonstrationError, match="unknown LASA shape"):
        cdmp.Demonstration.from_lasa("NoSuchShape")
