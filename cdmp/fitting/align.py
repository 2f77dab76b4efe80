"""Temporal alignment of several demonstrations of one skill to a common phase.

Demonstrations of one skill are performed at different paces: the same feature (the lid
lifted, the cup tilted) happens at different fractions of each recording. Averaging their
DMP weights as they are blurs such features. :func:`align_demonstrations` brings them to one
common timeline first:

1. **Features.** Each demonstration, on normalised time ``u = t / tau_i`` in [0, 1]
   (:data:`GRID` samples), as position with its start and goal offsets from the mean start and
   goal removed (blended along the path's arc-length progress: every feature path starts at the
   mean start and ends at the mean goal), and with orientation, the rotation vector from the
   demonstration's own goal ``2 log(q_g * conj(q))``. Each block is divided by its extent
   (largest range of the mean path), so metres and radians weigh alike.
2. **Dynamic time warping** (:func:`dtw_path`, symmetric step pattern, Sakoe-Chiba band of
   :data:`BAND` of the length) of each demonstration against a reference, which starts as the
   time-indexed mean and is then replaced by the mean of the aligned features (DBA-style,
   :data:`ITERATIONS` passes).
3. **A smooth monotone warp.** A DTW path is a staircase; differentiating a demonstration warped
   by a staircase gives velocity spikes. The path is averaged per reference sample and passed
   through a monotone C¹ interpolant (PCHIP) at :data:`KNOTS` knots, strictly increasing, with
   ``w(0) = 0`` and ``w(1) = 1``.
4. **The mean timeline.** Warps ``w_i`` map the reference's time to each demonstration's; the
   mean warp ``w̄ = mean_i w_i`` is the average pace. Demonstration ``i`` is resampled at
   ``w_i(w̄⁻¹(u))`` over the mean duration: every aligned demonstration shows each feature at
   the same time, and that time is the demonstrations' average (not the reference's).

``align="none"`` uses steps 1-3 only for the residual that tells skills apart; the
demonstrations are then only stretched to the mean duration.
Everything here is NumPy plus :class:`scipy.interpolate.PchipInterpolator` (loaded when used).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import quaternion as Q
from ..demonstration import Demonstration

__all__ = ["Alignment", "align_demonstrations", "dtw_path", "features", "GRID", "BAND", "KNOTS",
           "ITERATIONS"]

#: Samples of the normalised-time grid the warps are computed on.
GRID = 200
#: Half-width of the Sakoe-Chiba band, as a fraction of the grid (warps stay within it).
BAND = 0.25
#: Knots of the monotone interpolant that smooths a DTW path.
KNOTS = 16
#: Alignment passes (the reference is re-estimated from the aligned features after each).
ITERATIONS = 2


@dataclass
class Alignment:
    """Result of :func:`align_demonstrations`.

    Attributes
    ----------
    demos : the demonstrations resampled on the common timeline (``t`` from 0 to ``duration``)
    warps : (n, GRID) normalised demonstration time ``w_i(w̄⁻¹(u))`` at ``u = linspace(0, 1, GRID)``
    residual : (n,) RMS distance of each DTW-aligned feature path to the mean one, relative to
        the features' extent (0: identical up to pace, start and goal; 1: as far apart as the
        motion is long); computed with DTW whatever ``method`` (it tells skills apart)
    duration : s, the mean duration
    method : "dtw" or "none"
    """

    demos: list
    warps: np.ndarray
    residual: np.ndarray
    duration: float
    method: str


def _resample(demo: Demonstration, s: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Position (and orientation) of ``demo`` at normalised times ``s`` in [0, 1] (linear
    interpolation; quaternions normalised after interpolating their sign-continuous components)."""
    u = (demo.t - demo.t[0]) / demo.duration
    p = np.column_stack([np.interp(s, u, demo.position[:, k]) for k in range(3)])
    if not demo.has_orientation:
        return p, None
    q = np.column_stack([np.interp(s, u, demo.orientation[:, k]) for k in range(4)])
    return p, Q.normalize(q)


def features(demos: list, n: int = GRID) -> np.ndarray:
    """(n_demos, n, d) feature paths of step 1 of the module docstring."""
    s = np.linspace(0.0, 1.0, n)
    P, R = [], []
    for d in demos:
        p, q = _resample(d, s)
        P.append(p)
        if q is not None:
            R.append(Q.log_error(q[-1][None, :], q))
    P = np.array(P)
    p0, g = P[:, 0].mean(0), P[:, -1].mean(0)
    for i in range(len(P)):
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P[i], axis=0), axis=1))])
        lam = (arc / arc[-1] if arc[-1] > 0 else s)[:, None]
        P[i] = P[i] - (1 - lam) * (P[i, 0] - p0) - lam * (P[i, -1] - g)
    blocks = [P] + ([np.array(R)] if R else [])
    out = []
    for B in blocks:
        ext = float(np.ptp(B.mean(0), axis=0).max())
        out.append(B / max(ext, 1e-9))
    return np.concatenate(out, axis=2)


def dtw_path(a: np.ndarray, b: np.ndarray, band: float = BAND) -> np.ndarray:
    """Dynamic-time-warping path between feature paths ``a`` (n, d) and ``b`` (m, d).

    Symmetric step pattern (diagonal, horizontal, vertical; Euclidean local cost), within a
    Sakoe-Chiba band of half-width ``band * max(n, m)`` around the diagonal. Each row of the
    cumulative cost is one vectorised min-plus scan
    (``D[i, j] = C_j + min_{k<=j}(a_k - C_{k-1})``), so the cost is O(n) NumPy operations.

    Returns
    -------
    (L, 2) int array of index pairs ``(i, j)`` from ``(0, 0)`` to ``(n-1, m-1)``.
    """
    n, m = a.shape[0], b.shape[0]
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    w = max(int(np.ceil(band * max(n, m))), abs(n - m) + 1)
    diag = np.arange(n) * (m - 1) / max(n - 1, 1)
    lo = np.clip(np.floor(diag - w).astype(int), 0, m - 1)
    hi = np.clip(np.ceil(diag + w).astype(int), 0, m - 1)
    D = np.full((n, m), np.inf)
    D[0, : hi[0] + 1] = np.cumsum(cost[0, : hi[0] + 1])
    for i in range(1, n):
        j0, j1 = lo[i], hi[i] + 1
        prev = D[i - 1]
        up = prev[j0:j1]
        dg = np.concatenate([[prev[j0 - 1] if j0 > 0 else np.inf], prev[j0:j1 - 1]])
        a_k = np.minimum(up, dg)
        C = np.cumsum(cost[i, j0:j1])
        Cm1 = np.concatenate([[0.0], C[:-1]])
        D[i, j0:j1] = C + np.minimum.accumulate(a_k - Cm1)
    i, j = n - 1, m - 1
    path = [(i, j)]
    while i > 0 or j > 0:
        if i == 0:
            j -= 1
        elif j == 0:
            i -= 1
        else:
            k = int(np.argmin([D[i - 1, j - 1], D[i - 1, j], D[i, j - 1]]))
            i, j = (i - 1, j - 1) if k == 0 else (i - 1, j) if k == 1 else (i, j - 1)
        path.append((i, j))
    return np.array(path[::-1])


def _smooth_warp(path: np.ndarray, n: int, m: int) -> np.ndarray:
    """Monotone C¹ warp (n,) in [0, 1] (reference -> demonstration time) through a DTW path."""
    from scipy.interpolate import PchipInterpolator  # loaded when used
    s = np.linspace(0.0, 1.0, n)
    mean_j = np.bincount(path[:, 0], weights=path[:, 1], minlength=n) / np.bincount(path[:, 0], minlength=n)
    w = mean_j / (m - 1)
    knots = np.linspace(0.0, 1.0, KNOTS)
    val = np.interp(knots, s, w)
    val[0], val[-1] = 0.0, 1.0
    eps = 0.05 / (KNOTS - 1)                 # every knot interval keeps >= 5 % of the mean pace
    val = np.maximum.accumulate(val)
    for k in range(1, KNOTS):
        val[k] = max(val[k], val[k - 1] + eps * (knots[k] - knots[k - 1]) * (KNOTS - 1))
    val = val / val[-1]
    return PchipInterpolator(knots, val)(s)


def _invert(w: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Inverse of a strictly increasing warp sampled at ``s``, at ``s``."""
    return np.interp(s, w, s)


def _warped(F: np.ndarray, warps: np.ndarray) -> np.ndarray:
    """Feature paths (n, GRID, d) resampled at the warped times (n, GRID)."""
    s = np.linspace(0.0, 1.0, F.shape[1])
    return np.array([np.column_stack([np.interp(w, s, f[:, k]) for k in range(f.shape[1])])
                     for f, w in zip(F, warps)])


def align_demonstrations(demos: list, method: str = "dtw") -> Alignment:
    """Bring ``demos`` (one skill, hemispheres made consistent) to a common timeline.

    Parameters
    ----------
    demos : list of Demonstration (all with or all without orientation)
    method : ``"dtw"`` (see the module docstring) or ``"none"`` (only stretched to the mean duration)

    Returns
    -------
    Alignment
    """
    n = len(demos)
    s = np.linspace(0.0, 1.0, GRID)
    F = features(demos)
    ref = F.mean(0)
    for _ in range(ITERATIONS):
        warps = np.array([_smooth_warp(dtw_path(ref, F[i]), GRID, GRID) for i in range(n)])
        # on the mean timeline: demonstration time w_i(mean_w^-1(u))
        warps = np.array([np.interp(_invert(warps.mean(0), s), s, w) for w in warps])
        aligned = _warped(F, warps)
        ref = aligned.mean(0)
    residual = np.sqrt(np.mean(np.sum((aligned - ref) ** 2, axis=2), axis=1))
    if method == "none":
        warps = np.tile(s, (n, 1))
    duration = float(np.mean([d.duration for d in demos]))
    T = max(d.n_samples for d in demos)
    u = np.linspace(0.0, 1.0, T)
    t = u * duration
    out = []
    for i, d in enumerate(demos):
        p, q = _resample(d, np.clip(np.interp(u, s, warps[i]), 0.0, 1.0))
        out.append(Demonstration(t, p, q, window=d.window))
    return Alignment(out, warps, residual, duration, method)
