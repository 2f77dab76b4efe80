"""The reproduction as a linear system in the weights (shared by the trajectory objective and
the boundary conditions of the fit).

Reproducing the demonstration (its own start pose and twist, goal and τ_d, the goal at
rest) keeps τ constant (τ(0) = τ_a, τ̇ = 0), so the phase is the same for any weights and
every error coordinate obeys the same linear system (DESIGN §1)::

    τ ė = z,   τ ż = -α_z (β_z e + z) - u,   u = v · φ(x),   v = S w

(``e`` = one axis of ``e_p`` or ``e_o``; ``S`` the reproduction's spatial scaling). The
model's RK4 step applied to a linear system with the input sampled at the four stage phases
is exactly ``s_{k+1} = M s_k + C [u_1, u_2, u_3, u_4]_k`` (``M``, ``C`` from the same RK4
formula). :class:`Reproduction` holds ``M``, ``C``, the stage phases, the combined input
matrices ``D_k = C [Φ_1; Φ_2; Φ_3; Φ_4]_k`` (2 x N per step) and the initial state; every
sampled quantity of the reproduction is then affine in ``v``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InvalidParameterError

if TYPE_CHECKING:
    from ..demonstration import Demonstration
    from ..model.params import DMPParams
    from ..model.primitive import CompositeDMP

__all__ = ["Reproduction", "reproduction", "rk4_affine", "axis_system", "response", "MAX_GRID"]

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


@dataclass
class Reproduction:
    """The reproduction's linear system on the fit grid (see the module docstring)."""

    t: np.ndarray            # (T,) grid from 0
    h: float                 # grid step, s
    on_grid: bool            # the demonstration lies on the grid
    tau: float
    x_last: float            # the phase at the last sample (the RK4 phase, as the rollout's)
    M: np.ndarray            # (2, 2)
    D0: np.ndarray           # (T, N): e-row of D_k
    D1: np.ndarray           # (T, N): z-row of D_k
    s0: np.ndarray           # model state at t = 0
    P: np.ndarray            # parameter vector
    U: np.ndarray            # goal input (n_goal, 1)
    pairs: list              # [("e_p", "z_p"), ("e_o", "z_o")]
    layout: object           # the model's state layout

    def initial(self) -> tuple[np.ndarray, np.ndarray]:
        """``e(0)``, ``z(0)`` of every axis (D,) from the model state."""
        return (np.concatenate([self.s0[self.layout[e]] for e, _ in self.pairs]),
                np.concatenate([self.s0[self.layout[z]] for _, z in self.pairs]))

    def end_rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The state at the last sample as ``e_T = fe + Ge v``, ``z_T = fz + Gz v`` (every axis):
        ``fe``, ``fz`` (D,) the free response, ``Ge``, ``Gz`` (N,) the input response (the same
        for every axis)."""
        T = self.t.shape[0]
        Mp = np.empty((T - 1, 2, 2))           # M^j, j = 0 .. T-2
        R = np.eye(2)
        for j in range(T - 1):
            Mp[j] = R
            R = R @ self.M
        # s_{T-1} = M^{T-1} s_0 + sum_{k=0}^{T-2} M^{T-2-k} D_k v
        Dk = np.stack([self.D0[:T - 1], self.D1[:T - 1]], axis=1)        # (T-1, 2, N)
        G = np.einsum("kab,kbn->an", Mp[::-1], Dk)
        e0, z0 = self.initial()
        free = R @ np.vstack([e0, z0])                                   # R = M^{T-1}
        return free[0], free[1], G[0], G[1]


def reproduction(model: CompositeDMP, demo: Demonstration, Phi_demo: np.ndarray | None = None) -> Reproduction:
    """The reproduction of ``demo`` by ``model`` (its start pose and twist, its goal at rest, τ_d)
    as a linear system on the fit grid (:func:`_grid`)."""
    pr = model.params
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
    D0 = D1 = 0.0
    for j, x in enumerate(stages):
        Phi = Phi_demo if (j == 0 and on_grid and Phi_demo is not None) else model.basis_matrix(x)
        D0 = D0 + C[0, j] * Phi
        D1 = D1 + C[1, j] * Phi
    pairs = [("e_p", "z_p")] + ([("e_o", "z_o")] if model.has_orientation else [])
    return Reproduction(tg, h, on_grid, tau, float(x1[-1]), M, D0, D1, s0, P, U, pairs, SL)


def response(rep: Reproduction) -> tuple[np.ndarray, np.ndarray]:
    """Sampled ``e_k = free_k + G_k v`` of every axis: ``free`` (T, D), ``G`` (T, N)."""
    b_e, b_z, den = _filters(rep.M)
    G = _response(b_e, b_z, den, rep.D0, rep.D1)
    T = rep.t.shape[0]
    e0, z0 = rep.initial()
    # response to the initial state: an impulse one step before the first sample
    E0 = np.zeros((T + 1, e0.shape[0]))
    Z0 = np.zeros_like(E0)
    E0[0], Z0[0] = e0, z0
    free = _response(b_e, b_z, den, E0, Z0)[1:]
    return free, G
