"""Dense verification of constrained weights, the grid margin, and the reproduction error.

Between grid samples: for a C² quantity ``y(t)`` on ``[t_k, t_k + h]``,
``|y(t) - l(t)| <= h²/8 max|y''|`` with ``l`` the linear interpolant of the samples, and
``|l(t)| <= max(|y_k|, |y_{k+1}|)``, so ``|y(t)| <= max_k |y_k| + h²/8 max|y''|``.
:func:`grid_margins` is that term plus the measured grid-vs-dense integration difference,
times 2 (for the change of weights); :func:`dense_peaks` is the check that decides.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from ...errors import InvalidParameterError
from ...model.primitive import CompositeDMP
from ...model.trajectory import Trajectory
from ...validate import choice, vector
from .rollout import AffineRollout, PrefixRolls, dense_rollout
from .scenarios import LIMIT_OUTPUTS, NORMS, goal_motion

__all__ = ["VERIFY_RTOL", "with_weights", "dense_peaks", "grid_margins"]

#: Relative tolerance of the dense verification (a peak above ``bound * (1 + VERIFY_RTOL)`` fails).
VERIFY_RTOL = 1e-9


def with_weights(model: CompositeDMP, weights_position: ArrayLike, weights_orientation: ArrayLike | None,
                 fit_info: dict | None = None) -> CompositeDMP:
    """A copy of ``model`` with other weights ((3, N) each; orientation None for position-only)."""
    n = 3 * model.params.n_basis
    Wp = vector(weights_position, n, "weights_position", error=InvalidParameterError)
    Wo = None
    if model.has_orientation:
        Wo = vector(weights_orientation, n, "weights_orientation", error=InvalidParameterError)
    elif weights_orientation is not None:
        raise InvalidParameterError("weights_orientation given, but the model is position-only; pass None")
    return CompositeDMP(model.params, Wp, Wo, model.centers, model.widths,
                        model.tau_d, model.start_position, model.goal_position, model.start_orientation,
                        model.goal_orientation, model.mask_position, model.mask_orientation, fit_info or {})


#: The derivative of each limit's quantity on a trajectory (the second derivative of a velocity
#: is the finite difference of this one).
DERIVATIVE = {"linear_velocity": "acceleration", "angular_velocity": "angular_acceleration",
              "linear_acceleration": "acceleration", "angular_acceleration": "angular_acceleration"}


def dense_peaks(model: CompositeDMP, scen: dict, duration: float, dt: float, names: Sequence[str] | None = None,
                norm: str = "euclidean", bounded: bool = False, cache: PrefixRolls | None = None
                ) -> tuple[dict, Trajectory]:
    """Peaks of the bounded quantities on a rollout of ``scen`` at spacing ``dt``.

    Parameters
    ----------
    model : CompositeDMP; scen : scenario dict (:func:`~cdmp.fitting.constrained.scenarios`)
    duration, dt : s
    names : limit names (default every name of :data:`LIMIT_OUTPUTS` the model has)
    norm : ``"euclidean"`` (peak of ``|y|``) or ``"box"`` (peak of ``max_i |y_i|``)
    bounded : also bound the quantity *between* the samples, as :func:`cdmp.certify` does at
        this ``dt`` (Euclidean norm): velocities ``max(|v_k|, |v_k+1|) + min(dt/2 (A + dt/2 J),
        dt²/8 J)`` with ``A``, ``J`` the larger of ``|a|`` and ``|a'|`` at the two ends,
        accelerations ``max(|a_k|, |a_k+1|) + dt/2 J``; ``a'`` by finite differences (the
        larger of the two adjacent ones)
    cache : :class:`~cdmp.fitting.constrained.rollout.PrefixRolls` continuing an earlier
        rollout of the same beginning (the same numbers, fewer steps)

    Returns
    -------
    ``({limit name: peak}, trajectory)``
    """
    choice(norm, NORMS, "norm")
    names = [choice(k, tuple(LIMIT_OUTPUTS), "limit name") for k in (names or LIMIT_OUTPUTS)]
    tr = dense_rollout(model, scen, duration, dt, cache)
    _, T = goal_motion(model, scen)
    out = {}
    for name in names:
        v = getattr(tr, LIMIT_OUTPUTS[name])
        if v is None:
            continue
        if norm != "euclidean":
            out[name] = float(np.abs(v).max())
            continue
        n = np.linalg.norm(v, axis=1)
        if not bounded or n.size < 3:
            out[name] = float(n.max())
            continue
        a = getattr(tr, DERIVATIVE[name])
        fd = np.linalg.norm(np.diff(a, axis=0), axis=1) / dt             # |a'| between samples
        if T is not None:          # the goal's stop is a jump (of tau'), not a jerk: its neighbours'
            i0 = int(round(T / dt))
            lo, hi = max(0, i0 - 2), min(fd.size, i0 + 2)
            near = np.concatenate([fd[max(0, lo - 3):lo], fd[hi:hi + 3]])
            if near.size:
                fd[lo:hi] = near.max()
        jk = np.maximum(np.concatenate([[fd[0]], fd]), np.concatenate([fd, [fd[-1]]]))   # at the samples
        J = np.maximum(jk[1:], jk[:-1])
        y = np.maximum(n[1:], n[:-1])
        if name in ("linear_velocity", "angular_velocity"):
            na = np.linalg.norm(a, axis=1)
            A = np.maximum(na[1:], na[:-1])
            ex = np.minimum(0.5 * dt * (A + 0.5 * dt * J), 0.125 * dt * dt * J)
        else:
            ex = 0.5 * dt * J
        out[name] = float((y + ex).max())
    return out, tr


def _stop(ar: AffineRollout) -> float | None:
    """When the goal of the rollout's scenario stops (None: a still goal)."""
    gd = ar.scenario.get("goal_velocity")
    if gd is None or not np.any(gd):
        return None
    return float(ar.scenario["goal_motion_duration"])


def grid_margins(ar: AffineRollout, tr: Trajectory, names: Sequence[str], factor: int = 10) -> dict:
    """Grid-to-continuous margin per limit: ``2 (h²/8 max|y''| + eps_rk4)``.

    Parameters
    ----------
    ar : the grid rollout (spacing ``h = ar.dt``) of a scenario at the warm-start weights
    tr : the dense rollout of the same scenario and weights at spacing ``h / factor``
    names : limit names

    Returns
    -------
    {limit name: margin} in the limit's unit; ``y''`` is estimated by finite differences on
    ``tr``, ``eps_rk4`` is the largest grid-vs-dense difference of ``y`` at the grid samples.
    """
    O = ar.structure.output
    out = {}
    h = ar.dt
    for name in names:
        key = LIMIT_OUTPUTS[choice(name, tuple(LIMIT_OUTPUTS), "limit name")]
        y = getattr(tr, key)
        dtv = tr.t[1] - tr.t[0]
        ypp = np.gradient(np.gradient(y, dtv, axis=0), dtv, axis=0)
        T = _stop(ar)
        if T is not None:           # the velocity jumps where the goal stops: not a curvature
            ypp[np.abs(tr.t - T) <= 3 * dtv] = 0.0
        yg = ar.Y0[O[key]].T
        m = min(yg.shape[0], (y.shape[0] - 1) // factor + 1)
        eps = np.linalg.norm(yg[:m] - y[::factor][:m], axis=1).max()
        out[name] = 2.0 * (h * h / 8.0 * float(np.linalg.norm(ypp, axis=1).max()) + float(eps))
    return out
