"""Fitting targets and the unconstrained weight fits (paper eqs. 27-34, signs of DESIGN §1).

:func:`forcing_targets` turns a demonstration into forcing-term targets; :func:`fit_lstsq`
(ridge regression) and :func:`fit_gd` (the paper's RBFNN gradient descent) regress them.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .. import quaternion as Q
from ..demonstration import Demonstration
from ..model.params import DMPParams
from ..model.primitive import CompositeDMP

__all__ = ["basis_layout", "scaling_mask", "forcing_targets", "fit_lstsq", "fit_gd", "rmse", "reproduction_rmse"]


def rmse(residual: npt.ArrayLike) -> float:
    """Root mean square of every entry of ``residual``: ``sqrt(mean(r²))`` (the one RMSE of cdmp;
    pass per-sample error norms or angles for a vector RMSE)."""
    return float(np.sqrt(np.mean(np.square(residual))))


def reproduction_rmse(model: CompositeDMP, demo: Demonstration, time_scale: float = 1.0,
                      dt: float | None = None) -> tuple[float, float | None]:
    """RMSE of the model replayed with the demonstration's own start, goal and (scaled) τ.

    The rollout (at ``dt``, default the demonstration's median sample spacing times
    ``time_scale``, at most 1 ms) is interpolated at the time-scaled sample times.

    Returns
    -------
    rmse_position : m (of the Euclidean error); rmse_orientation : rad (geodesic angle), or
    None without orientation
    """
    t = (demo.t - demo.t[0]) * time_scale
    if dt is None:
        dt = float(min(1e-3, np.median(np.diff(t))))
    tr = model.rollout(time_scale=time_scale, duration=t[-1], dt=dt)
    p = np.column_stack([np.interp(t, tr.t, tr.position[:, i]) for i in range(3)])
    rp = rmse(np.linalg.norm(p - demo.position, axis=1))
    if not model.has_orientation:
        return rp, None
    q = Q.normalize(np.column_stack([np.interp(t, tr.t, tr.orientation[:, i]) for i in range(4)]))
    return rp, rmse(Q.angle_between(q, demo.orientation))


def basis_layout(params: DMPParams) -> tuple[np.ndarray, np.ndarray]:
    """Centres ``c_i = exp(-alpha_x (i-1)/(N-1))`` and widths from neighbour spacing."""
    N = params.n_basis
    c = np.exp(-params.alpha_x * np.arange(N) / (N - 1))
    dc = np.abs(np.diff(c))
    h = params.width_factor / np.concatenate([dc, dc[-1:]]) ** 2
    return c, h


def scaling_mask(disp: npt.ArrayLike, tol: float) -> np.ndarray:
    return (np.abs(disp) >= tol).astype(float)


def forcing_targets(model: CompositeDMP, demo: Demonstration) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Phases and forcing-term targets of a demonstration (paper eqs. 27-28, signs of DESIGN §1).

    Returns
    -------
    x : (T,) phases; F_p : (T, 3); F_o : (T, 3) or None
    """
    pr = model.params
    t = demo.t - demo.t[0]
    tau = model.tau_d
    x = np.exp(-pr.alpha_x * t / tau)
    S = model.compiled("scaling_demo")(model.param_vector())
    Spd, Sod = np.asarray(S[0]), np.asarray(S[1])
    g = model.goal_position
    rhs = tau**2 * demo.acceleration - pr.alpha_z * (pr.beta_z * (g - demo.position) - tau * demo.velocity)
    F_p = np.linalg.solve(Spd, rhs.T).T
    F_o = None
    if model.has_orientation:
        e, de, dde = demo.orientation_error(model.goal_orientation)
        if pr.orientation_target == "omega":
            de, dde = -demo.angular_velocity, -demo.angular_acceleration
        rhs_o = -(tau**2 * dde + pr.alpha_z * (pr.beta_z * e + tau * de))
        F_o = np.linalg.solve(Sod, rhs_o.T).T
    return x, F_p, F_o


def fit_lstsq(Phi: np.ndarray, F: np.ndarray, ridge: float,
              constraints: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Ridge regression of ``F`` (T, D) on ``Phi`` (T, N): ``W`` (D, N); with ``constraints``
    ``(A, B)`` subject to ``A w_i = b_i`` per column (:func:`cdmp.fitting.boundary.solve_constrained`)."""
    A = Phi.T @ Phi
    H = A + ridge * np.trace(A) / A.shape[0] * np.eye(A.shape[0])
    if constraints is not None:
        from .boundary import solve_constrained
        return solve_constrained(H, Phi.T @ F, *constraints)
    return np.linalg.solve(H, Phi.T @ F).T    # (D, N)


def fit_gd(Phi: np.ndarray, F: np.ndarray, lr: npt.ArrayLike, epochs: int, momentum: float = 0.9) -> np.ndarray:
    """The paper's RBFNN gradient descent on the eq. 29 error (full batch, Nesterov momentum).

    Minimises ``E(w) = 1/(2T) sum_k (f_d,k - w.phi_k)^2`` per degree of freedom with
    ``epochs`` gradient steps of size ``lr / L`` and Nesterov momentum, in Jacobi-scaled
    weights (each basis column scaled to unit mean square: the phase gate makes the late
    columns ~x² smaller, which would otherwise stall plain gradient descent). ``L`` is the
    largest eigenvalue of the scaled ``Phi^T Phi / T``, so the paper's rates 0.1 / 0.15 are
    stable for any N. Each epoch uses every sample once.
    """
    T, N = Phi.shape
    d = 1.0 / np.sqrt(np.maximum(np.einsum("ij,ij->j", Phi, Phi) / T, 1e-300))
    Ps = Phi * d                                        # Jacobi-scaled basis: unit diagonal
    A = Ps.T @ Ps / T
    B = F.T @ Ps / T                                    # (D, N)
    L = float(np.linalg.eigvalsh(A)[-1])
    step = np.asarray(lr, float).reshape(-1, 1) / L
    W = np.zeros((F.shape[1], N))
    V = np.zeros_like(W)
    for _ in range(int(epochs)):
        look = W + momentum * V
        V = momentum * V - step * (look @ A - B)
        W = W + V
    return W * d
