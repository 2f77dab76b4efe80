"""``cdmp.fit``: one demonstration in, a fitted :class:`~cdmp.CompositeDMP` out."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import quaternion as Q
from ..choices import FIT_METHODS, OBJECTIVES, PRESETS
from ..demonstration import Demonstration
from ..errors import InvalidParameterError
from ..model.params import PRESET_VALUES, DMPParams
from ..model.primitive import CompositeDMP
from ..validate import choice, number
from .targets import basis_layout, fit_gd, fit_lstsq, forcing_targets, rmse, scaling_mask

if TYPE_CHECKING:
    from ..limits import Envelope, Limits

__all__ = ["fit"]


def fit(demo: Demonstration, n_basis: int | None = None, method: str = "lstsq", limits: Limits | dict | None = None,
        time_scale: float = 1.0, envelope: Envelope | None = None, *, preset: str = "cdmp",
        objective: str | None = None, end_weight: float = 0.0, boundary: bool | None = None, epochs: int = 300,
        lr_position: float = 0.1, lr_orientation: float = 0.15,
        nlp_options: dict | None = None, **dmp_params: Any) -> CompositeDMP:
    """Fit a composite DMP to one demonstration.

    Parameters
    ----------
    demo : Demonstration (position-only demonstrations give a position-only model), or a list
        of demonstrations of one skill: aligned to a common phase, one weight vector fitted per
        demonstration with these settings, the model carries their mean and ``weight_covariance``
        (see :mod:`cdmp.fitting.multi`; keywords ``align="dtw"|"none"`` and ``max_misalignment``)
    n_basis : N basis functions per degree of freedom (None: the preset's)
    preset : ``"cdmp"`` (the default: rotation scaling, finite forcing gate, goal filter,
        boundary conditions; chosen on held-out demonstrations, see docs/defaults.md) or
        ``"paper"`` (exactly the paper: Table 1, diagonal scaling, the forcing-term regression,
        no goal filter). Arguments given explicitly (``n_basis``, ``objective``, ``boundary``
        and DMP fields) override the preset's values (:data:`cdmp.model.params.PRESET_VALUES`)
    method : ``"lstsq"`` (ridge-regularised batch regression of the forcing targets, the
        default), ``"gd"`` (the paper's RBFNN gradient descent, ``epochs`` sweeps with learning
        rates ``lr_position`` = lambda_1 and ``lr_orientation`` = lambda_2) or ``"nlp"``
        (constrained fit: ``limits`` hold at ``time_scale`` and over ``envelope``; see
        :mod:`cdmp.fitting.constrained`)
    objective : for ``lstsq``: ``"forcing"`` (the paper's eqs. 27-28: regress the forcing
        targets) or ``"trajectory"`` (the weights whose rollout, started like the
        demonstration, reproduces it best in the least-squares sense; exact, since that
        rollout is linear in the weights; see :mod:`cdmp.fitting.trajectory`)
    end_weight : ``objective="trajectory"``: extra weight of the final sample as a share of
        all samples (0, the default: plain least squares; 0.1-1 pulls the pose at ``tau_d``
        onto the demonstration's end at a few per cent more RMSE)
    boundary : (None: the preset's) fit subject to boundary conditions (:mod:`cdmp.fitting.boundary`): the
        reproduction starts from rest without an acceleration step and is at its goal, at
        rest and without forcing, when the phase ends (t = τ_d); so is every run toward a
        static goal, at t = τ. False: the paper's unconstrained regression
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
                                   envelope=envelope, preset=preset, objective=objective, end_weight=end_weight,
                                   boundary=boundary, epochs=epochs, lr_position=lr_position,
                                   lr_orientation=lr_orientation, nlp_options=nlp_options, **dmp_params), **multi)
    if any(k in dmp_params for k in ("align", "max_misalignment")):
        raise InvalidParameterError("align and max_misalignment apply to several demonstrations; "
                                    "pass a list: cdmp.fit([demo_1, demo_2, ...], align=...)")
    t0 = time.perf_counter()
    n_basis, objective, boundary, dmp_params = _apply_preset(preset, method, n_basis, objective, boundary,
                                                             dmp_params)
    params = _check_request(demo, n_basis, method, objective, dmp_params)
    model = _empty_model(demo, params)
    ori = demo.has_orientation
    x, F_p, F_o = forcing_targets(model, demo)
    Phi = model.basis_matrix(x)
    F = F_p if not ori else np.hstack([F_p, F_o])
    info = {"method": method, "objective": objective if method == "lstsq" else "forcing",
            "n_samples": demo.n_samples, "preset": preset}
    if method == "gd":
        epochs = number(epochs, "epochs", integer=True, positive=True)
        lr = [number(lr_position, "lr_position", positive=True)] * 3
        lr += [number(lr_orientation, "lr_orientation", positive=True)] * 3 if ori else []
        W = fit_gd(Phi, F, lr, epochs)
        info.update(epochs=epochs, lr_position=lr_position, lr_orientation=lr_orientation)
    elif objective == "trajectory":
        from .trajectory import fit_trajectory_weights  # scipy.signal: loaded when used
        end_weight = number(end_weight, "end_weight", nonneg=True)
        W_p, W_o, traj_info = fit_trajectory_weights(model, demo, params.ridge, Phi, end_weight, boundary)
        W = W_p if not ori else np.vstack([W_p, W_o])
        info.update(traj_info)
    else:
        W = fit_lstsq(Phi, F, params.ridge, _boundary_in_weights(model, demo, Phi) if boundary else None)
    if boundary and method == "gd":
        W = _project_boundary(model, demo, Phi, W)
    info["boundary"] = bool(boundary)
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


def _apply_preset(preset, method, n_basis, objective, boundary, dmp_params):
    """``n_basis, objective, boundary, dmp_params`` with the preset's values where not given. The
    preset's objective is for ``lstsq`` (the other methods regress the forcing term); ``nlp`` fits
    without boundary conditions unless asked (its own objective and constraints decide the weights)."""
    choice(preset, PRESETS, "preset")
    values = dict(PRESET_VALUES[preset])
    if method != "lstsq":
        values["objective"] = "forcing"
    if method == "nlp":
        values["boundary"] = False
    given = {"n_basis": n_basis, "objective": objective, "boundary": boundary}
    out = {k: values.pop(k) for k in given}                       # the fit's own options ...
    out.update({k: v for k, v in given.items() if v is not None})  # ... unless given
    if not isinstance(out["boundary"], (bool, np.bool_)):
        raise InvalidParameterError(f"boundary must be true or false, got {out['boundary']!r}")
    if method == "nlp" and out["boundary"]:
        raise InvalidParameterError("method='nlp' does not impose the boundary conditions (its QP/NLP has its own "
                                    "objective and constraints); leave boundary unset or False")
    return out["n_basis"], out["objective"], bool(out["boundary"]), {**values, **dmp_params}


def _boundary_in_weights(model, demo, Phi):
    """The boundary conditions as ``A w_i = b_i`` on the weights (``v = S w``, S diagonal at fit
    time)."""
    from .boundary import boundary_rows
    from .reproduction import reproduction
    rep = reproduction(model, demo, Phi)
    A, B = boundary_rows(rep, model)
    S = [np.asarray(m) for m in model.compiled("scaling")(rep.U[:, 0], rep.P)]
    s = np.concatenate([np.diag(S[0])] + ([np.diag(S[1])] if model.has_orientation else []))
    return A, B / s[None, :]


def _project_boundary(model, demo, Phi, W):
    """The smallest change of ``W`` (D, N) that meets the boundary conditions."""
    A, B = _boundary_in_weights(model, demo, Phi)
    corr = np.linalg.lstsq(A, A @ W.T - B, rcond=None)[0]
    return W - corr.T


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
