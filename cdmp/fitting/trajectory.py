"""Trajectory-level least squares: the weights whose *rollout* reproduces the demonstration best.

``fit(..., objective="trajectory")``. The paper's regression (``objective="forcing"``, the
default) matches the forcing term to targets computed from the demonstration's
accelerations; the residual is then integrated twice by the DMP, so the reproduced
trajectory is not the best one the basis can give. Here the reproduction itself is the
residual.

Why this is a linear least-squares problem
------------------------------------------
Reproducing the demonstration (its own start pose and twist, goal and τ_d, the goal at
rest) keeps τ constant (τ(0) = τ_a, τ̇ = 0), so the phase is the same for any weights and
every error coordinate obeys the same linear system (DESIGN §1)::

    τ ė = z,   τ ż = -α_z (β_z e + z) - u,   u = v · φ(x),   v = S w

(``e`` = one axis of ``e_p`` or ``e_o``; ``S`` the reproduction's spatial scaling). The
model's RK4 step applied to a linear system with the input sampled at the four stage phases
is exactly ``s_{k+1} = M s_k + C [u_1, u_2, u_3, u_4]_k`` (``M``, ``C`` from the same RK4
formula), so the sampled rollout is ``e_k = free_k + G_k v``: ``free`` is the response to
the initial state, ``G`` (T x N) the response to each basis function, obtained with a
second-order recursive filter (``scipy.signal.lfilter``) over the stage-phase basis
matrices. Both reproduce ``model.rollout`` to rounding (see the tests). The weights
minimise ``sum_k |e_k - e_demo,k|^2`` per axis, ridge-regularised like ``lstsq``.

Orientation is fitted in ``e_o = 2 log(q_g * conj(q))`` coordinates (where the DMP is
linear): close to, but not exactly, the geodesic error. Demonstrations on a non-uniform time
grid, or longer than :data:`MAX_GRID` samples, are resampled (linear interpolation) onto a
uniform grid first; the rollout step of the fit is then that grid's.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..errors import InvalidParameterError
from .targets import rmse

if TYPE_CHECKING:
    from ..demonstration import Demonstration
    from ..model.params import DMPParams
    from ..model.primitive import CompositeDMP

__all__ = ["fit_trajectory_weights", "rk4_affine", "axis_system", "MAX_GRID"]

#: Largest number of samples the trajectory objective uses (memory: 4 N doubles each).
MAX_GRID = 10_001


def rk4_affine(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """One classical RK4 step of ``s' = A s + B u(t)`` with ``u`` given at the four stages.

    Returns ``M`` (n, n) and ``C`` (n, 4) with ``s_next = M s + C [u1, u2, u3, u4]`` exactly.
    """
    n = A.shape[0]

    def step(s, u):
        k1 = A @ s + B * u[0]
        k2 = A @ (s + h / 2 * k1) + B * u[1]
        k3 = A @ (s + h / 2 * k2) + B * u[2]
        k4 = A @ (s + h * k3) + B * u[3]
        return s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    M = np.stack([step(e, np.zeros(4)) for e in np.eye(n)], axis=1)
    C = np.stack([step(np.zeros(n), e) for e in np.eye(4)], axis=1)
    return M, C


def axis_system(params: DMPParams, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """``A``, ``B`` of one error axis ``[e, z]' = A [e, z] + B u`` at constant τ (DESIGN §1).

    A small copy of the model's linear part, tied to :func:`cdmp.model.symbolic.build` by a
    parity test (its RK4 matrix equals the model step's Jacobian to rounding).
    """
    A = np.array([[0.0, 1.0 / tau], [-params.alpha_z * params.beta_z / tau, -params.alpha_z / tau]])
    return A, np.array([0.0, -1.0 / tau])


def _filters(M):
    """Numerators (from state rows e, z) and denominator of ``e_k`` for ``s_{k+1} = M s_k + d_k``."""
    den = np.array([1.0, -np.trace(M), np.linalg.det(M)])
    return np.array([0.0, 1.0, -M[1, 1]]), np.array([0.0, 0.0, M[0, 1]]), den


def _response(b_e, b_z, den, D0, D1):
    """``e_k`` of ``s_{k+1} = M s_k + [D0_k; D1_k]`` from ``s_0 = 0``: one recursive filter
    over the combined numerator terms (``b_e`` and ``b_z`` share the denominator)."""
    from scipy.signal import lfilter  # loaded when used: 'import cdmp' stays light
    X = np.zeros_like(D0)
    X[1:] += b_e[1] * D0[:-1]
    X[2:] += b_e[2] * D0[:-2] + b_z[2] * D1[:-2]
    return lfilter([1.0], den, X, axis=0)


def _grid(demo):
    """Uniform sample times (from 0) and whether the demonstration already lies on them."""
    t = demo.t - demo.t[0]
    steps = np.diff(t)
    uniform = np.ptp(steps) <= 1e-9 * steps[0]
    if uniform and demo.n_samples <= MAX_GRID:
        return t, True
    return np.linspace(0.0, t[-1], min(demo.n_samples, MAX_GRID)), False


def _reproduction_start(model: CompositeDMP, demo: Demonstration, tg: np.ndarray,
                        h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parameters, goal input and initial state of the reproduction, as ``model.rollout``
    builds them (the demonstration's start pose and twist, its goal at rest)."""
    ori = model.has_orientation
    P = model.param_vector()
    z3 = np.zeros(3)
    U = model.goal_sequence(tg[:1], model.goal_position, model.goal_orientation if ori else None,
                            z3, z3, None, h)
    pose0 = np.concatenate([demo.position[0], demo.orientation[0]]) if ori else demo.position[0]
    twist0 = (np.concatenate([demo.velocity[0], demo.angular_velocity[0]]) if ori
              else demo.velocity[0])
    (s0,) = model.compiled("init_state")(pose0, twist0, U[:, 0], P)
    return P, U, s0.ravel()


def fit_trajectory_weights(model: CompositeDMP, demo: Demonstration, ridge: float,
                           Phi_demo: np.ndarray | None = None,
                           end_weight: float = 0.0) -> tuple[np.ndarray, np.ndarray | None, dict]:
    """Weights minimising the reproduction's squared error (see the module docstring).

    Parameters
    ----------
    model : CompositeDMP whose layout (centres, widths, gains, start, goal) is set
    demo : the Demonstration it was laid out from
    ridge : relative ridge (times ``trace(G^T G) / N``)
    end_weight : extra weight of the last sample, as a share of all samples (0: plain least
        squares; 1: the endpoint at tau_d counts as much as the whole path, which makes it
        nearly exact at a few per cent more RMSE)
    Phi_demo : optional basis matrix at the demonstration's phases ``exp(-alpha_x t / tau)``
        (the fit has it already); used for the first RK4 stage when the grid is the
        demonstration's (the RK4 phase equals it to ~1e-13 relative)

    Returns
    -------
    W_p (3, N), W_o (3, N) or None, and a dict with the predicted reproduction RMSE
    (``trajectory_rmse_position`` in m, ``trajectory_rmse_orientation`` in rad of ``e_o``)
    and the grid used (``trajectory_dt``, ``trajectory_samples``).
    """
    pr = model.params
    ori = model.has_orientation
    tg, on_grid = _grid(demo)
    T = tg.shape[0]
    h = float(tg[1] - tg[0])
    P, U, s0 = _reproduction_start(model, demo, tg, h)
    SL = model.structure.state
    tau = float(s0[SL.index("tau")])
    if not (np.isfinite(tau) and tau > 0):
        raise InvalidParameterError(f"the reproduction's tau is {tau}; check the demonstration")
    # phase at the RK4 stages (tau constant): x_{k+1} = r x_k
    ah = -pr.alpha_x / tau * h
    x1 = (1 + ah + ah**2 / 2 + ah**3 / 6 + ah**4 / 24) ** np.arange(T)
    stages = [x1, x1 * (1 + ah / 2), x1 * (1 + ah / 2 * (1 + ah / 2)),
              x1 * (1 + ah * (1 + ah / 2 * (1 + ah / 2)))]
    M, C = rk4_affine(*axis_system(pr, tau), h)
    b_e, b_z, den = _filters(M)
    D0 = D1 = 0.0
    for j, x in enumerate(stages):
        Phi = Phi_demo if (j == 0 and on_grid and Phi_demo is not None) else model.basis_matrix(x)
        D0 = D0 + C[0, j] * Phi
        D1 = D1 + C[1, j] * Phi
    G = _response(b_e, b_z, den, D0, D1)                                    # (T, N)
    del D0, D1
    # response to the initial state: an impulse one step before the first sample
    pairs = [("e_p", "z_p")] + ([("e_o", "z_o")] if ori else [])
    E0 = np.zeros((T + 1, 3 * len(pairs)))
    Z0 = np.zeros_like(E0)
    E0[0] = np.concatenate([s0[SL[e]] for e, _ in pairs])
    Z0[0] = np.concatenate([s0[SL[z]] for _, z in pairs])
    free = _response(b_e, b_z, den, E0, Z0)[1:]
    # targets: e of the demonstration on the grid
    target = [model.goal_position - demo.position]
    if ori:
        target.append(demo.orientation_error(model.goal_orientation)[0])
    target = np.hstack(target)
    if not on_grid:
        t = demo.t - demo.t[0]
        target = np.stack([np.interp(tg, t, c) for c in target.T], axis=1)
    wr = np.ones(T)
    wr[-1] += end_weight * T
    GtG = G.T @ (wr[:, None] * G)
    lam = ridge * np.trace(GtG) / GtG.shape[0]
    rhs = G.T @ (wr[:, None] * (target - free))
    V = np.linalg.solve(GtG + lam * np.eye(GtG.shape[0]), rhs).T                # (D, N)
    resid = free + G @ V.T - target
    Sp, So = model.compiled("scaling")(U[:, 0], P)
    W_p = np.linalg.lstsq(Sp, V[:3], rcond=None)[0]
    W_o = np.linalg.lstsq(So, V[3:], rcond=None)[0] if ori else None
    info = {"trajectory_rmse_position": rmse(np.linalg.norm(resid[:, :3], axis=1)),
            "trajectory_rmse_orientation": rmse(np.linalg.norm(resid[:, 3:], axis=1)) if ori else None,
            "trajectory_dt": h, "trajectory_samples": T}
    return W_p, W_o, info
