"""Boundary conditions of the fit: the reproduction starts from rest without an acceleration
step and arrives at its goal, at rest, when the phase ends.

``fit(..., boundary=True)`` (the default preset; ``preset="paper"`` fits without them). The
reproduction of the demonstration (its start, goal and τ_d) is a linear system in the
weights (:mod:`cdmp.fitting.reproduction`), so each condition is one linear equation per
axis of ``v = S w`` (``S`` the reproduction's spatial scaling, diagonal at fit time):

1. ``e(τ_d) = 0`` and 2. ``z(τ_d) = 0``: at the goal and at rest at the last sample,
3. ``u(x(τ_d)) = 0``: no forcing there, so the acceleration is 0 too (with ``gating="finite"``
   the gate is 0 from ``t = τ`` on and this row is dropped: nothing pushes the motion off
   the goal afterwards; with the paper's phase gate the forcing decays with the phase from a
   zero, a small drift remains),
4. ``u(1) = -α_z β_z e(0)``: a start from rest has zero acceleration (no step of a/dt in the
   first sample).

Why these carry over to new goals: for a static goal the τ law gives a constant τ, and with
the ``rotation`` (or ``diagonal``) spatial scaling every new run is the reproduction mapped
by a similarity (per axis scaling) of its displacement and stretched in time by ``τ/τ_d``
(DESIGN §1: ``e(t) = s R e_d(t τ_d/τ)``). So a run toward any static goal is at that goal, at
rest, without forcing, at ``t = τ``, and starts without an acceleration step. The weights
minimise the chosen objective subject to the four equations (an equality-constrained ridge
regression, solved through its KKT system).
"""

from __future__ import annotations

import numpy as np

from ..errors import InvalidParameterError
from .reproduction import Reproduction

__all__ = ["boundary_rows", "solve_constrained", "MIN_BASIS"]

#: The four conditions leave ``N - 4`` degrees of freedom per axis to the objective.
MIN_BASIS = 6


def boundary_rows(rep: Reproduction, model) -> tuple[np.ndarray, np.ndarray]:
    """``A`` (4, N) and ``b`` (4, D) with ``A v_i = b_i`` for every axis ``i`` (module docstring)."""
    pr = model.params
    if pr.n_basis < MIN_BASIS:
        raise InvalidParameterError(
            f"boundary conditions need n_basis >= {MIN_BASIS} (4 of the weights per axis go to them), "
            f"got {pr.n_basis}; use more basis functions or boundary=False")
    fe, fz, Ge, Gz = rep.end_rows()
    phi_end = model.basis_matrix(np.array([rep.x_last]))[0]
    phi_start = model.basis_matrix(np.array([1.0]))[0]
    e0, _ = rep.initial()
    A = np.vstack([Ge, Gz, phi_end, phi_start])
    b = np.vstack([-fe, -fz, np.zeros_like(fe), -pr.alpha_z * pr.beta_z * e0])
    keep = [0, 1, 3] if pr.gating == "finite" else [0, 1, 2, 3]   # the gate is 0 at x_e already
    return A[keep], b[keep]


def solve_constrained(H: np.ndarray, C: np.ndarray, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``argmin ½ wᵀ H w - c_iᵀ w  s.t.  A w = b_i`` for every column ``i`` of ``C`` (N, D) and
    ``B`` (m, D); returns ``W`` (D, N). Rows of ``A`` are normalised first (their scales differ by
    orders of magnitude)."""
    s = np.linalg.norm(A, axis=1)
    s[s == 0] = 1.0
    A, B = A / s[:, None], B / s[:, None]
    N, m = H.shape[0], A.shape[0]
    h = np.trace(H) / N
    K = np.block([[H / h, A.T], [A, np.zeros((m, m))]])
    rhs = np.vstack([C / h, B])
    sol = np.linalg.lstsq(K, rhs, rcond=None)[0] if np.linalg.matrix_rank(K) < N + m else np.linalg.solve(K, rhs)
    return sol[:N].T
