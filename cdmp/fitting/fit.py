"""``cdmp.fit``: one demonstration in, a fitted :class:`~cdmp.CompositeDMP` out."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import quaternion as Q
from ..choices import FIT_METHODS, OBJECTIVES
from ..demonstration import Demonstration
from ..errors import InvalidParameterError
from ..model.params import DMPParams
from ..model.primitive import CompositeDMP
from ..validate import choice, number
from .targets import basis_layout, fit_gd, fit_lstsq, forcing_targets, rmse, scaling_mask

if TYPE_CHECKING:
    from ..limits import Envelope, Limits

__all__ = ["fit"]


def fit(demo: Demonstration, n_basis: int = 10, method: str = "lstsq", limits: Limits | dict | None = None,
        time_scale: float = 1.0, envelope: Envelope | None = None, *, objective: str = "forcing",
        end_weight: float = 0.0, epochs: int = 300, lr_position: float = 0.1, lr_orientation: float = 0.15,
        nlp_options: dict | None = None, **dmp_params: Any) -> CompositeDMP:
    """Fit a composite DMP to one demonstration.

    Parameters
    ----------
    demo : Demonstration (position-only demonstrations give a position-only model), or a list
        of demonstrations of one skill: aligned to a common phase, one weight vector fitted per
        demonstration, the model carries their mean and ``weight_covariance`` (see
        :mod:`cdmp.fitting.multi`; keywords ``align="dtw"|"none"`` and ``max_misalignment``)
    n_basis : N basis functions per degree of freedom
    method : ``"lstsq"`` (ridge-regularised batch regression of the forcing targets, the
        default), ``"gd"`` (the paper's RBFNN gradient descent, ``epochs`` sweeps with learning
        rates ``lr_position`` = lambda_1 and ``lr_orientation`` = lambda_2) or ``"nlp"``
        (constrained fit: ``limits`` hold at ``time_scale`` and over ``envelope``; see
        :mod:`cdmp.fitting.constrained`)
    objective : for ``lstsq``: ``"forcing"`` (the paper's eqs. 27-28: regress the forcing
        targets, the default) or ``"trajectory"`` (the weights whose rollout, started like the
        demonstration, reproduces it best in the least-squares sense; exact, since that
        rollout is linear in the weights; see :mod:`cdmp.fitting.trajectory`)
    end_weight : ``objective="trajectory"``: extra weight of the final sample as a share of
        all samples (0, the default: plain least squares; 0.1-1 pulls the pose at ``tau_d``
        onto the demonstration's end at a few per cent more RMSE)
    nlp_options : dict of keyword options of :func:`cdmp.fitting.constrained.fit_constrained` for
        ``method="nlp"`` (``dt``, ``horizon``, ``trajectory_weight``, ``norm``, ``solver``, ...)
    **dmp_params : fields of :class:`DMPParams` (alpha_z, beta_z, gamma, rho, ...)

    Returns
    -------
    CompositeDMP, with ``fit_info`` holding the method, time and forcing-term RMSE.
    """
    if isinstance(demo, (list, tuple)):             # several demonstrations: cdmp.fitting.multi
        from .multi import MULTI_KEYS, fit_many
        multi = {k: dmp_params.pop(k) for k in MULTI_KEYS if k in dmp_params}
        return fit_many(demo, dict(n_basis=n_basis, method=method, limits=limits, time_scale=time_scale,
                                   envelope=envelope, objective=objective, end_weight=end_weight,
                                   epochs=epochs, lr_position=lr_position, lr_orientation=lr_orientation,
                                   nlp_options=nlp_options, **dmp_params), **multi)
    if any(k in dmp_params for k in ("align", "max_misalignment")):
        raise InvalidParameterError("align and max_misalignment apply to several demonstrations; "
                                    "pass a list: cdmp.fit([demo_1, demo_2, ...], align=...)")
    t0 = time.perf_counter()
    params = _check_request(demo, n_basis, method, objective, dmp_params)
    model = _empty_model(demo, params)
    ori = demo.has_orientation
    x, F_p, F_o = forcing_targets(model, demo)
    Phi = model.basis_matrix(x)
    F = F_p if not ori else np.hstack([F_p, F_o])
    info = {"method": method, "objective": objective if method == "lstsq" else "forcing",
            "n_samples": demo.n_samples}
    if method == "gd":
        epochs = number(epochs, "epochs", integer=True, positive=True)
        lr = [number(lr_position, "lr_position", positive=True)] * 3
        lr += [number(lr_orientation, "lr_orientation", positive=True)] * 3 if ori else []
        W = fit_gd(Phi, F, lr, epochs)
        info.update(epochs=epochs, lr_position=lr_position, lr_orientation=lr_orientation)
    elif objective == "trajectory":
        from .trajectory import fit_trajectory_weights  # scipy.signal: loaded when used
        end_weight = number(end_weight, "end_weight", nonneg=True)
        W_p, W_o, traj_info = fit_trajectory_weights(model, demo, params.ridge, Phi, end_weight)
        W = W_p if not ori else np.vstack([W_p, W_o])
        info.update(traj_info)
    else:
        W = fit_lstsq(Phi, F, params.ridge)
    model.weights_position = W[:3]
    if ori:
        model.weights_orientation = W[3:]
    resid = F - Phi @ W.T
    info["forcing_rmse_position"] = rmse(resid[:, :3])
    info["forcing_rmse_orientation"] = rmse(resid[:, 3:]) if ori else None
    model.fit_info = info
    if method == "nlp":
        from .constrained import fit_constrained  # scipy.sparse, OSQP: loaded when used
        model = fit_constrained(model, demo, limits=limits, time_scale=time_scale, envelope=envelope,
                                **(nlp_options or {}))
    model.fit_info["seconds"] = time.perf_counter() - t0
    return model


def _check_request(demo, n_basis, method, objective, dmp_params) -> DMPParams:
    """The validated DMP parameters of a fit request (every input checked before any work)."""
    if not isinstance(demo, Demonstration):
        raise InvalidParameterError(f"demo must be a cdmp.Demonstration, got {type(demo).__name__}")
    unknown = set(dmp_params) - set(DMPParams.names())
    if unknown:
        raise InvalidParameterError(f"unknown DMP parameter(s) {sorted(unknown)}; "
                                    f"valid: {sorted(DMPParams.names())}")
    params = DMPParams(n_basis=n_basis, **dmp_params)
    choice(method, FIT_METHODS, "method")
    choice(objective, OBJECTIVES, "objective")
    if objective == "trajectory" and method != "lstsq":
        raise InvalidParameterError(
            f"objective='trajectory' is a form of method='lstsq', not of {method!r}; "
            "use method='lstsq' (nlp takes a trajectory term through nlp_options)")
    if demo.n_samples < params.n_basis:
        raise InvalidParameterError(
            f"{demo.n_samples} samples cannot determine {params.n_basis} basis functions; "
            "use fewer basis functions or a denser demonstration")
    return params


def _empty_model(demo: Demonstration, params: DMPParams) -> CompositeDMP:
    """A model with the demonstration's start, goal, duration and basis, and zero weights."""
    c, h = basis_layout(params)
    ori = demo.has_orientation
    p0, g = demo.position[0], demo.position[-1]
    q0 = demo.orientation[0] if ori else None
    qg = demo.orientation[-1] if ori else None
    N = params.n_basis
    tol = params.zero_displacement_tol
    return CompositeDMP(params, np.zeros((3, N)), np.zeros((3, N)) if ori else None, c, h,
                        demo.duration, p0, g, q0, qg, scaling_mask(g - p0, tol),
                        scaling_mask(Q.log_error(qg, q0), tol) if ori else None)
