"""The objective of the constrained fit: the paper's eq. 29 forcing error plus the trajectory term.

``J_f = (|Phi W^T - F|^2 + lambda |W|^2) / |F|^2`` per part (position, orientation), relative
to the lstsq targets ``F`` (:func:`cdmp.fitting.targets.forcing_targets`), minimised exactly
by the lstsq weights. ``J_traj`` is the mean squared position error (relative to the
demonstrated squared displacement) or log-orientation error of the nominal grid rollout
against the time-scaled demonstration, weighted by ``mu``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ...demonstration import Demonstration
from ...model.primitive import CompositeDMP
from .rollout import AffineRollout

__all__ = ["forcing_objective", "quad_forcing", "demo_at", "position_trajectory_term",
           "orientation_objective", "orientation_quadratic"]


def forcing_objective(model: CompositeDMP, targets: tuple, ridge: float) -> dict:
    """Quadratic forcing-term objective per part.

    Parameters
    ----------
    targets : ``(x, F_p, F_o)`` of :func:`~cdmp.fitting.targets.forcing_targets`
    ridge : relative ridge (``lambda = ridge * trace(Phi^T Phi) / N``, as lstsq)

    Returns
    -------
    {"position": (H (N,N), Phi^T F (N,3), F^T F, scale), "orientation": ... (with orientation)}
    """
    x, F_p, F_o = targets
    Phi = model.basis_matrix(x)
    A = Phi.T @ Phi
    lam = ridge * np.trace(A) / A.shape[0]
    H = A + lam * np.eye(A.shape[0])
    parts = {"position": F_p}
    if F_o is not None:
        parts["orientation"] = F_o
    out = {}
    for k, F in parts.items():
        scale = max(float(np.sum(F * F)), 1e-300)
        out[k] = (H, Phi.T @ F, float(np.sum(F * F)), scale)
    return out


def quad_forcing(obj: tuple) -> tuple[np.ndarray, np.ndarray, float]:
    """``J(w) = (sum_i w_i^T H w_i - 2 w_i^T b_i + F^T F) / scale`` as ``(Hq (3N,3N), q (3N,), c)``
    with ``J = w^T Hq w + 2 q^T w + c``."""
    H, PtF, FtF, scale = obj
    Hq = np.kron(np.eye(3), H) / scale
    q = -PtF.T.ravel() / scale
    return Hq, q, FtF / scale


def demo_at(demo: Demonstration, t: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Demonstrated positions (T, 3) and log-errors to the goal (T, 3) or None at demo times
    ``t`` (clamped to the demonstration)."""
    td = demo.t - demo.t[0]
    tt = np.clip(t, 0, td[-1])
    p = np.stack([np.interp(tt, td, demo.position[:, i]) for i in range(3)], axis=1)
    eo = None
    if demo.has_orientation:
        e, _, _ = demo.orientation_error()
        eo = np.stack([np.interp(tt, td, e[:, i]) for i in range(3)], axis=1)
    return p, eo


def position_trajectory_term(ar: AffineRollout, pd: np.ndarray, demo: Demonstration,
                             mu: float) -> tuple[np.ndarray, np.ndarray, float]:
    """``mu J_traj`` of the position part as ``(dH, dq, dc)`` in the form of :func:`quad_forcing`.

    ``ar``: the nominal grid rollout; ``pd`` (K, 3): the demonstrated positions at its samples.
    """
    n = ar.weights.length("w_p")
    G = ar.Gp[:, ar.gp["position"]]                                   # (K, 3, n)
    c = ar.Y0[ar.structure.output["position"]].T - G @ ar.w0[ar.weights["w_p"]] - pd
    sc = max(float(np.mean(np.sum((demo.position - demo.position[-1]) ** 2, axis=1))), 1e-12)
    Kn = G.shape[0]
    Gf = G.reshape(-1, n)
    return (mu / (Kn * sc) * Gf.T @ Gf, mu / (Kn * sc) * Gf.T @ c.ravel(),
            mu / (Kn * sc) * float(c.ravel() @ c.ravel()))


def orientation_quadratic(obj: tuple, ar: AffineRollout, eod: np.ndarray | None,
                          mu: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The orientation objective of :func:`orientation_objective` (quadratic in ``w``: ``e_o``
    is affine in it) as ``(Hq, q, c)`` in the form of :func:`quad_forcing`."""
    Ho, qo, co = quad_forcing(obj)
    if mu > 0:
        A = ar.Ao[:, ar.ao["e_o"]].reshape(-1, ar.weights.length("w_o"))
        e0 = (ar.S0[ar.structure.state["e_o"]].T - eod).ravel() - A @ ar.w0[ar.weights["w_o"]]
        f = mu / (ar.K * max(float(np.mean(np.sum(eod ** 2, axis=1))), 1e-12))
        Ho, qo, co = Ho + f * A.T @ A, qo + f * A.T @ e0, co + f * float(e0 @ e0)
    return Ho, qo, co


def orientation_objective(obj: tuple, w: ca.MX, ar: AffineRollout, eod: np.ndarray | None, mu: float) -> ca.MX:
    """The orientation objective ``J_f + mu J_traj`` as a CasADi expression of ``w`` (3N,).

    ``obj``: the orientation entry of :func:`forcing_objective`; ``ar``: the nominal grid
    rollout; ``eod`` (K, 3): demonstrated log-errors at its samples (used when ``mu > 0``).
    """
    Ho, qo, co = quad_forcing(obj)
    J = ca.bilin(ca.DM(Ho), w, w) + 2 * ca.dot(ca.DM(qo), w) + co
    if mu > 0:
        A = ar.Ao[:, ar.ao["e_o"]].reshape(-1, ar.weights.length("w_o"))
        e0 = ar.S0[ar.structure.state["e_o"]].T - eod
        err = ca.DM(e0.ravel()) + ca.mtimes(ca.DM(A), w - ca.DM(ar.w0[ar.weights["w_o"]]))
        sco = max(float(np.mean(np.sum(eod ** 2, axis=1))), 1e-12)
        J = J + mu / (ar.K * sco) * ca.sumsqr(err)
    return J
