"""Quaternion identities (issue 2, must-show 1)."""

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from cdmp import quaternion as Q

ANGLES = [0.0, 1e-8, 1e-4, 0.5, 2.0, np.pi - 1e-6]


def random_quats(rng, n):
    return Q.normalize(rng.normal(size=(n, 4)))


def axis_angle(rng, angle):
    a = rng.normal(size=3)
    return Q.from_rotation_vector(angle * a / np.linalg.norm(a))


def same_rotation(a, b, tol):
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < tol


def test_exp_log_round_trip_random(rng):
    q = random_quats(rng, 1000)
    back = Q.exp(Q.log(q))
    assert np.all(np.minimum(np.abs(back - q).max(1), np.abs(back + q).max(1)) < 1e-12)


@pytest.mark.parametrize("angle", ANGLES)
def test_exp_log_round_trip_at_angles(rng, angle):
    q = axis_angle(rng, angle)
    assert same_rotation(Q.exp(Q.log(q)), q, 1e-12)
    r = Q.to_rotation_vector(q)
    assert np.linalg.norm(r) == pytest.approx(angle, rel=1e-9, abs=1e-15)


def test_log_is_hemisphere_invariant(rng):
    q = random_quats(rng, 200)
    assert np.allclose(Q.log(q), Q.log(-q), atol=1e-14)
    assert np.all(np.linalg.norm(Q.to_rotation_vector(q), axis=1) <= np.pi + 1e-12)


def _fd_jacobian(f, x, h):
    J = np.zeros((f(x).size, x.size))
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        J[:, i] = (f(x + e) - f(x - e)) / (2 * h)
    return J


@pytest.mark.parametrize("angle", ANGLES)
def test_log_jacobian_finite_and_matches_fd(rng, angle):
    """CasADi's exact Jacobian of 2 log is finite at every angle and equals central FD."""
    qs = ca.SX.sym("q", 4)
    J = ca.Function("J", [qs], [ca.jacobian(Q.to_rotation_vector(qs), qs)])
    q = axis_angle(rng, angle)
    Jx = np.array(J(q))
    assert np.isfinite(Jx).all()
    q = q if q[0] >= 0 else -q
    h = min(1e-6, q[0] / 10)            # stay inside the hemisphere w >= 0 near pi
    Jfd = _fd_jacobian(lambda v: Q.to_rotation_vector(v), q, h)
    assert np.abs(Jx - Jfd).max() < 1e-5


@pytest.mark.parametrize("angle", [0.0, 1e-8, 1e-4, 1.0, 3.0])
def test_exp_jacobian_smooth(rng, angle):
    vs = ca.SX.sym("v", 3)
    J = ca.Function("J", [vs], [ca.jacobian(Q.exp(vs), vs)])
    v = rng.normal(size=3)
    v = angle / 2 * v / np.linalg.norm(v)
    Jx = np.array(J(v))
    assert np.isfinite(Jx).all()
    assert np.abs(Jx - _fd_jacobian(Q.exp, v, 1e-6)).max() < 1e-6


def test_series_branch_is_continuous_across_threshold():
    """Values just below and above the series threshold agree to rounding."""
    for t2 in (Q.SMALL_ANGLE_SQ * (1 - 1e-9), Q.SMALL_ANGLE_SQ * (1 + 1e-9)):
        v = np.array([np.sqrt(t2), 0, 0])
        assert np.abs(Q.exp(v) - [np.cos(v[0]), np.sin(v[0]), 0, 0]).max() < 1e-16
        q = np.array([np.cos(0.3e-3), np.sin(0.3e-3), 0, 0])
        assert np.abs(Q.log(q) - [0.3e-3, 0, 0]).max() < 1e-18


def test_numpy_and_casadi_agree(rng):
    qa, qb = ca.SX.sym("a", 4), ca.SX.sym("b", 4)
    v = ca.SX.sym("v", 3)
    F = ca.Function("F", [qa, qb, v], [Q.multiply(qa, qb), Q.conjugate(qa), Q.log(qa), Q.exp(v),
                                       Q.log_error(qa, qb), Q.rotate(qa, v)])
    for angle in ANGLES + [None] * 20:
        a = random_quats(rng, 1)[0] if angle is None else axis_angle(rng, angle)
        b = random_quats(rng, 1)[0]
        x = rng.normal(size=3) * (1.0 if angle is None else angle)
        outs = [np.array(o).ravel() for o in F(a, b, x)]
        ref = [Q.multiply(a, b), Q.conjugate(a), Q.log(a), Q.exp(x), Q.log_error(a, b), Q.rotate(a, x)]
        for o, r in zip(outs, ref):
            assert np.abs(o - r).max() < 1e-12


def test_pinocchio_order_round_trip(rng):
    for q in random_quats(rng, 50):
        xyzw = Q.to_xyzw(q)
        pq = pin.Quaternion(xyzw[3], xyzw[0], xyzw[1], xyzw[2])   # constructor is (w, x, y, z)
        assert np.allclose(pq.coeffs(), xyzw, atol=1e-15)           # coeffs() is [x, y, z, w]
        assert np.allclose(Q.from_xyzw(pq.coeffs()), q, atol=1e-15)
        assert np.allclose(pq.toRotationMatrix(), Q.to_matrix(q), atol=1e-12)


def test_matrix_round_trip_and_rotate(rng):
    q = random_quats(rng, 100)
    assert np.all(np.minimum(np.abs(Q.from_matrix(Q.to_matrix(q)) - q).max(1),
                             np.abs(Q.from_matrix(Q.to_matrix(q)) + q).max(1)) < 1e-12)
    v = rng.normal(size=(100, 3))
    assert np.allclose(Q.rotate(q, v), np.einsum("kij,kj->ki", Q.to_matrix(q), v), atol=1e-12)


def test_make_continuous_counts_flips(rng):
    r = np.cumsum(rng.normal(scale=0.01, size=(100, 3)), axis=0)
    q = Q.from_rotation_vector(r)
    flipped = q.copy()
    flipped[10:20] *= -1
    flipped[50] *= -1
    fixed, n = Q.make_continuous(flipped)
    assert n == 4
    assert np.allclose(fixed, q) or np.allclose(fixed, -q)


def test_slerp_endpoints_and_constant_speed(rng):
    a, b = random_quats(rng, 2)
    s = np.linspace(0, 1, 11)
    path = Q.slerp(a, b, s)
    assert same_rotation(path[0], a, 1e-12) and same_rotation(path[-1], b, 1e-12)
    steps = Q.angle_between(path[1:], path[:-1])
    assert np.allclose(steps, steps[0], rtol=1e-9)
