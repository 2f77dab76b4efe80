"""DMP hyper-parameters (:class:`DMPParams`) and the presets of :func:`cdmp.fit`."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from ..choices import BASES, GATINGS, ORIENTATION_TARGETS, SPATIAL_SCALINGS, TAU_REFERENCES
from ..errors import InvalidParameterError
from ..validate import choice, number

__all__ = ["DMPParams", "MAX_BASIS", "PRESET_VALUES", "LEGACY_DEFAULTS"]

#: Largest number of basis functions per degree of freedom. It bounds the work a model can ask
#: for (generated code grows linearly with N; N = 200 compiles in under a minute) and is far above
#: what a demonstration needs (N = 100 reproduces 10 s RoboTasks9 recordings to 0.02 mm).
MAX_BASIS = 200


#: What each preset of :func:`cdmp.fit` sets (``preset=``, problem files' ``[dmp] preset``): DMP
#: fields and the fit's own options. ``"paper"`` is the paper exactly (its Table 1, diagonal
#: scaling, the forcing-term regression, no boundary conditions, no goal filter); ``"cdmp"`` (the
#: default) was chosen on measurements with held-out demonstrations (docs/defaults.md).
PRESET_VALUES: dict[str, dict] = {
    "paper": {"n_basis": 10, "spatial_scaling": "diagonal", "gating": "phase", "goal_filter": 0.0,
              "width_factor": 1.0, "objective": "forcing", "boundary": False, "tau_reference": "demonstration"},
    "cdmp": {"n_basis": 10, "spatial_scaling": "rotation", "gating": "finite", "goal_filter": 20.0,
             "width_factor": 1.0, "objective": "trajectory", "boundary": True, "tau_reference": "initial"},
}
#: Values of fields that model files written before those fields existed were fitted with.
LEGACY_DEFAULTS = {"gating": "phase", "goal_filter": 0.0, "tau_reference": "demonstration"}


@dataclass(frozen=True)
class DMPParams:
    """DMP hyper-parameters (gains: the paper's Table 1; the rest: the ``"cdmp"`` preset of
    :data:`PRESET_VALUES`).

    Parameters
    ----------
    n_basis : N, basis functions per degree of freedom (>= 2)
    alpha_z, beta_z : gains of the transformation systems (beta_z = alpha_z/4 is critical damping)
    alpha_x : canonical-system gain; default ``ln(100)`` so that ``x(tau) = 0.01``
    gamma : gain of the temporal-scaling law (paper eq. 20)
    rho : weight of radians against metres in ``W = diag(1,1,1,rho,rho,rho)`` (paper: 1)
    spatial_scaling : ``"diagonal"`` (the paper: ``diag(g - p_0)``, and Koutras'
        ``diag(2 log(q_g conj(q_0)))`` for orientation), ``"rotation"`` (the demonstrated
        displacement, and the demonstrated rotation vector, rotated and uniformly scaled onto
        the new ones: shapes are kept) or ``"none"``
    basis : ``"normalized"`` (``x sum w psi / sum psi``, convergent) or ``"plain"`` (eqs. 23-24)
    gating : the normalised basis' gate: ``"phase"`` (``x``, the paper; the forcing term decays
        with the phase and never reaches 0) or ``"finite"`` (``(x - x_e)/(1 - x_e)`` clipped at 0
        with ``x_e = exp(-alpha_x)``: no forcing from ``t = tau`` on)
    width_factor : RBF widths ``h_i = width_factor / (c_{i+1} - c_i)^2``
    goal_filter : gain ``a_g`` of the goal filter inside the model (0: none, the paper). The DMP
        then moves toward ``g_f``, the goal passed through a critically damped third-order filter
        with poles at ``-a_g / tau`` that feeds the goal's stated velocity forward (no lag behind a
        goal moving at constant velocity): a goal that jumps, starts or stops moves ``g_f`` with a
        continuous velocity and acceleration, so the motion has no velocity or acceleration step
    tau_adaptation : adapt tau to the goal distance (eqs. 20-22); False keeps ``tau = kappa tau_d``
    tau_reference : what the tau law divides ``|W e(t)|`` by: ``"demonstration"`` (``|W e_d|``, the
        paper's eq. 21: a static goal farther than the demonstrated one slows the motion and it
        arrives after ``kappa tau_d``) or ``"initial"`` (``max(|W e_d|, |W e(0)|)`` with ``e(0)``
        the task at the start: a static goal is reached by ``kappa tau_d``, earlier when nearer
        than the demonstrated one; a goal that moves away from where it was at the start slows
        the motion as in the paper)
    tau_min_ratio : floor of ``tau_a`` as a fraction of ``kappa tau_d`` (goal back at the start)
    tau_max_ratio : ceiling of ``tau_a`` as a multiple of ``kappa tau_d`` (a goal far away, or an
        outlier: the motion then takes at most this many times the demonstrated duration)
    orientation_target : ``"log"`` (derivatives of ``e_o``; exact) or ``"omega"`` (the
        paper's eq. 28: ``e_o' ~ -omega``, a small-error approximation)
    zero_displacement_tol : m (and rad) below which a demonstrated displacement axis is
        not spatially scaled (no division by ~0)
    ridge : relative ridge regularisation of ``lstsq`` (times ``trace(Phi^T Phi)/N``)
    """

    n_basis: int = 10
    alpha_z: float = 60.0
    beta_z: float = 15.0
    alpha_x: float | None = None
    gamma: float = 2.0
    rho: float = 1.0
    spatial_scaling: str = "rotation"
    basis: str = "normalized"
    gating: str = "finite"
    goal_filter: float = 20.0
    width_factor: float = 1.0
    tau_adaptation: bool = True
    tau_reference: str = "initial"
    tau_min_ratio: float = 0.1
    tau_max_ratio: float = 10.0
    orientation_target: str = "log"
    zero_displacement_tol: float = 1e-3
    ridge: float = 1e-10

    def __post_init__(self):
        if self.alpha_x is None:
            object.__setattr__(self, "alpha_x", math.log(100.0))
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731  (frozen dataclass)
        set_("n_basis", number(self.n_basis, "n_basis", integer=True, lo=2, hi=MAX_BASIS))
        for k in ("alpha_z", "beta_z", "alpha_x", "gamma", "rho", "width_factor", "tau_min_ratio",
                  "tau_max_ratio"):
            set_(k, number(getattr(self, k), k, positive=True))
        if self.tau_max_ratio < max(self.tau_min_ratio, 1.0):
            raise InvalidParameterError(f"tau_max_ratio must be >= max(1, tau_min_ratio), got "
                                        f"{self.tau_max_ratio} (tau_min_ratio {self.tau_min_ratio})")
        for k in ("zero_displacement_tol", "ridge", "goal_filter"):
            set_(k, number(getattr(self, k), k, nonneg=True))
        choice(self.spatial_scaling, SPATIAL_SCALINGS, "spatial_scaling")
        choice(self.basis, BASES, "basis")
        choice(self.gating, GATINGS, "gating")
        if self.gating == "finite" and self.basis == "plain":
            raise InvalidParameterError("gating='finite' gates the normalized basis; the plain network "
                                        "(basis='plain') is the paper's and has no gate: use gating='phase'")
        choice(self.orientation_target, ORIENTATION_TARGETS, "orientation_target")
        choice(self.tau_reference, TAU_REFERENCES, "tau_reference")
        if not isinstance(self.tau_adaptation, (bool, np.bool_)):
            raise InvalidParameterError(f"tau_adaptation must be true or false, got {self.tau_adaptation!r}")
        set_("tau_adaptation", bool(self.tau_adaptation))

    @property
    def x_end(self) -> float:
        """Phase below which the forcing term is 0 (``gating="finite"``), else 0."""
        return math.exp(-self.alpha_x) if self.gating == "finite" else 0.0

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

