"""Inverse problems of certification: the fastest time scale and the largest envelope that certify.

Both bisect on a monotone verdict (peaks fall as the time scale grows; a bigger envelope
contains a smaller one) and call :func:`~cdmp.verification.certifier.certify` at every step.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from ..errors import InfeasibleLimitsError, InvalidParameterError
from ..limits import Envelope, Limits
from ..model.primitive import CompositeDMP
from ..validate import number
from .certificate import Certificate
from .certifier import certify

__all__ = ["smallest_certified_time_scale", "largest_certified_envelope", "scaled_envelope"]


def smallest_certified_time_scale(model: CompositeDMP, limits: Limits, envelope: Envelope | None = None,
                                  rtol: float = 1e-3, kappa_bounds: tuple[float, float] = (1e-3, 1e3),
                                  **certify_kw: Any) -> tuple[float, Certificate]:
    """The smallest time scale ``kappa`` (fastest motion) for which :func:`certify` holds.

    The envelope's time-scale range is replaced by ``(kappa, max(kappa, kappa_max))``. Peaks fall
    as kappa grows (exactly for static goals, see :mod:`cdmp.verification.certify`), so bisection
    on ``log kappa`` applies.

    Parameters
    ----------
    model, limits, envelope : as for :func:`certify` (None: the nominal task)
    rtol : relative accuracy of ``kappa``, in (0, 1)
    kappa_bounds : the smallest and largest ``kappa`` tried
    **certify_kw : further arguments of :func:`certify`

    Returns
    -------
    (kappa, Certificate) : ``kappa`` within ``rtol`` (relative) above the threshold.

    Raises
    ------
    InfeasibleLimitsError : when no kappa up to ``kappa_bounds[1]`` certifies.
    """
    env = Envelope() if envelope is None else envelope
    number(rtol, "rtol", lo=0.0, hi=1.0)
    if not (0 < rtol < 1):
        raise InvalidParameterError(f"rtol must be in (0, 1), got {rtol}")
    kmax = env.time_scale[1]

    def run(k: float) -> Certificate:
        return certify(model, limits, replace(env, time_scale=(k, max(k, kmax))), **certify_kw)

    k = env.time_scale[0]
    c = run(k)
    if c.holds:
        lo, hi, chi = _bracket_down(run, k, c, kappa_bounds[0])
        if lo is None:          # holds down to the smallest kappa tried
            return hi, chi
    else:
        lo, hi, chi = _bracket_up(run, k, c, kappa_bounds[1], limits)
    while hi / lo - 1 > rtol:   # bisection on log kappa
        mid = math.sqrt(lo * hi)
        cm = run(mid)
        if cm.holds:
            hi, chi = mid, cm
        else:
            lo = mid
    return hi, chi


def _bracket_down(run, k: float, c: Certificate, k_min: float):
    """Halve kappa while it holds: ``(lo failing or None, hi holding, its certificate)``."""
    hi, chi, lo = k, c, k / 2
    while lo >= k_min:
        cl = run(lo)
        if not cl.holds:
            return lo, hi, chi
        hi, chi, lo = lo, cl, lo / 2
    return None, hi, chi


def _bracket_up(run, k: float, c: Certificate, k_max: float, limits: Limits):
    """Double kappa until it holds: ``(lo failing, hi holding, its certificate)``."""
    lo, hi = k, 2 * k
    while True:
        if hi > k_max:
            raise InfeasibleLimitsError(
                f"no time scale up to {k_max:g} certifies {limits.to_dict()} over this "
                "envelope; relax the limits or shrink the envelope",
                smallest_feasible=dict(c.peak))
        chi = run(hi)
        if chi.holds:
            return lo, hi, chi
        lo, hi = hi, 2 * hi


def scaled_envelope(env: Envelope, s: float) -> Envelope:
    """``env`` with its boxes scaled by ``s`` about their centres, and ``goal_rotation``
    (capped at pi) and ``goal_speed`` scaled by ``s``; the time-scale range is kept."""
    def box(b: tuple | None) -> tuple | None:
        if b is None:
            return None
        lo, hi = np.asarray(b[0], float), np.asarray(b[1], float)
        c, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
        return (c - s * r, c + s * r)
    return replace(env, start_box=box(env.start_box), goal_box=box(env.goal_box),
                   goal_rotation=min(math.pi, env.goal_rotation * s), goal_speed=env.goal_speed * s)


def largest_certified_envelope(model: CompositeDMP, limits: Limits, envelope: Envelope, max_scale: float = 1.0,
                               rtol: float = 1e-2, **certify_kw: Any) -> tuple[float, Envelope, Certificate]:
    """The largest scaled copy of ``envelope`` over which :func:`certify` holds.

    The boxes are scaled about their centres by ``s``, and ``goal_rotation`` and ``goal_speed``
    by ``s`` (the time-scale range is kept; :func:`scaled_envelope`); ``s`` is found by bisection
    in ``[0, max_scale]`` (a bigger envelope contains a smaller one, so the verdict is monotone
    for proofs, and assumed so for searched parts).

    Returns
    -------
    (s, Envelope, Certificate)

    Raises
    ------
    InfeasibleLimitsError : when even the centre scenario (``s = 0``) does not certify.
    """
    if not isinstance(envelope, Envelope):
        raise InvalidParameterError("envelope must be a cdmp.Envelope")
    number(max_scale, "max_scale", positive=True)
    number(rtol, "rtol", lo=0.0, hi=1.0)
    if not (0 < rtol < 1):
        raise InvalidParameterError(f"need max_scale > 0 and 0 < rtol < 1, got {max_scale}, {rtol}")
    run = lambda s: certify(model, limits, scaled_envelope(envelope, s), **certify_kw)
    c = run(max_scale)
    if c.holds:
        return max_scale, scaled_envelope(envelope, max_scale), c
    c0 = run(0.0)
    if not c0.holds:
        raise InfeasibleLimitsError(
            "the limits fail even at the envelope's centre; relax them or slow the motion "
            "(smallest_certified_time_scale)", smallest_feasible=dict(c0.peak))
    lo, hi, clo = 0.0, max_scale, c0
    while hi - lo > rtol * max_scale:
        mid = 0.5 * (lo + hi)
        cm = run(mid)
        if cm.holds:
            lo, clo = mid, cm
        else:
            hi = mid
    return lo, scaled_envelope(envelope, lo), clo
