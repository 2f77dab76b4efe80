"""Trajectory-level least squares: the weights whose *rollout* reproduces the demonstration best.

``fit(..., objective="trajectory")``. The paper's regression (``objective="forcing"``, the
default) matches the forcing term to targets computed from the demonstration's
accelerations; the residual is then integrated twice by the DMP, so the reproduced
trajectory is not the best one the basis can give. Here the reproduction itself is the
residual.

Why this is a linear least-squares problem: the reproduction is a linear system in the
weights (:mod:`cdmp.fitting.reproduction`), so the sampled rollout is ``e_k = free_k + G_k v``:
``free`` is the response to the initial state, ``G`` (T x N) the response to each basis
function, obtained with a second-order recursive filter (``scipy.signal.lfilter``) over the
stage-phase basis matrices. Both reproduce ``model.rollout`` to rounding (see the tests). The
weights minimise ``sum_k |e_k - e_demo,k|^2`` per axis, ridge-regularised like ``lstsq``, subject
to the boundary conditions of :mod:`cdmp.fitting.boundary` when asked.

Orientation is fitted in ``e_o = 2 log(q_g * conj(q))`` coordinates (where the DMP is
linear): close to, but not exactly, the geodesic error. Demonstrations on a non-uniform time
grid, or longer than :data:`MAX_GRID` samples, are resampled (linear interpolation) onto a
uniform grid first; the rollout step of the fit is then that grid's.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .boundary import boundary_rows, solve_constrained
from .reproduction import MAX_GRID, axis_system, reproduction, response, rk4_affine
from .targets import rmse

if TYPE_CHECKING:
    from ..demonstration import Demonstration
    from ..model.primitive import CompositeDMP

__all__ = ["fit_trajectory_weights", "rk4_affine", "axis_system", "MAX_GRID"]


def fit_trajectory_weights(model: CompositeDMP, demo: Demonstration, ridge: float,
                           Phi_demo: np.ndarray | None = None,
                           end_weight: float = 0.0, boundary: bool = False,
                           ) -> tuple[np.ndarray, np.ndarray | None, dict]:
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
    boundary : subject to the boundary conditions of :mod:`cdmp.fitting.boundary`

    Returns
    -------
    W_p (3, N), W_o (3, N) or None, and a dict with the predicted reproduction RMSE
    (``trajectory_rmse_position`` in m, ``trajectory_rmse_orientation`` in rad of ``e_o``)
    and the grid used (``trajectory_dt``, ``trajectory_samples``).
    """
    ori = model.has_orientation
    rep = reproduction(model, demo, Phi_demo)
    tg, on_grid, h, T = rep.t, rep.on_grid, rep.h, rep.t.shape[0]
    free, G = response(rep)                                                 # (T, D), (T, N)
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
    H = GtG + lam * np.eye(GtG.shape[0])
    if boundary:
        V = solve_constrained(H, rhs, *boundary_rows(rep, model))                # (D, N)
    else:
        V = np.linalg.solve(H, rhs).T
    resid = free + G @ V.T - target
    Sp, So = model.compiled("scaling")(rep.U[:, 0], rep.P)
    W_p = np.linalg.lstsq(Sp, V[:3], rcond=None)[0]
    W_o = np.linalg.lstsq(So, V[3:], rcond=None)[0] if ori else None
    info = {"trajectory_rmse_position": rmse(np.linalg.norm(resid[:, :3], axis=1)),
            "trajectory_rmse_orientation": rmse(np.linalg.norm(resid[:, 3:], axis=1)) if ori else None,
            "trajectory_dt": h, "trajectory_samples": T}
    return W_p, W_o, info
