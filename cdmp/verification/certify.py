"""Certify that the generated velocities (and accelerations) stay within limits over a task envelope.

The public face of the verification layer (``cdmp.certify`` and friends resolve here); the
parts live along their seams: :mod:`~cdmp.verification.certificate` (the result and its JSON),
:mod:`~cdmp.verification.probe` (the compiled probe), :mod:`~cdmp.verification.rollouts`
(batched rollouts and the inter-sample bound), :mod:`~cdmp.verification.scenarios` (nominal
task, envelope cube), :mod:`~cdmp.verification.exact`, :mod:`~cdmp.verification.search`,
:mod:`~cdmp.verification.statements`, :mod:`~cdmp.verification.certifier` (the driver) and
:mod:`~cdmp.verification.inverse` (bisections).

:func:`certify` returns a :class:`Certificate` whose every part says *how* it was decided:

``exact-vertex``
    For a fixed temporal scaling ``tau`` and a static goal the position DMP is affine in the
    displacement ``d = g - p_0`` (see "Why vertices" below), so ``|p'(t)|`` and ``|p''(t)|`` are
    convex in ``d`` at every time step and their maxima over a box of starts and goals sit at
    corners. The corners are rolled out with the model's compiled RK4 step; the verdict
    ``"proved"`` is a proof for the RK4-discretised system, plus the stated inter-sample bound.
``search``
    Parts that are not linear (orientation through ``exp``, adaptive ``tau`` with a moving goal,
    the ``rotation`` spatial scaling) get seeded sampling of the envelope, structured starts on
    the spheres of the goal-rotation and goal-velocity balls, and per limit a best-first batched
    compass (pattern) search (:mod:`~cdmp.verification.search`); ``effort`` scales its budget,
    which the certificate reports per limit. Its verdict is ``"no violation found"``, never
    ``"proved"``.
``sampling``
    Sampling only (``method="sampling"``).
``filter``
    With the planner's safety filter the bound holds by construction whenever its QP is feasible;
    the certificate states the feasibility argument.

Why vertices (diagonal or no spatial scaling, fixed ``tau``, static goal)
-------------------------------------------------------------------------
Per axis ``i`` the transformation system is ``tau e' = z``, ``tau z' = -alpha_z (beta_z e + z)
- S_ii f_i(x)`` with ``S_ii = m_i d_i + (1 - m_i)`` (``m_i`` = 1 where the axis is scaled), started
at ``e(0) = d_i``, ``z(0) = 0`` (at rest). The phase ``x`` does not depend on ``d``. One RK4 step
evaluates the right-hand side four times; each evaluation is affine in ``(e, z)`` plus
``S_ii`` times a function of the stage phase, so the step maps ``(e_k, z_k, S_ii)`` linearly to
``(e_{k+1}, z_{k+1})``, and by induction every sample ``v_k = -z_k / tau``, ``a_k``, ``j_k`` is
affine in ``d``. The start and the goal enter only through ``d`` (``init_state`` uses ``g - p``,
``S`` uses ``g - p_0``), and ``d`` ranges over the box ``D = [g_lo - p_hi, g_hi - p_lo]``; a convex
function of an affine map of ``d`` attains its maximum over ``D`` at one of the 8 corners of ``D``.
Each corner is realised by a vertex pair of ``start_box x goal_box`` (``g_hi`` with ``p_lo`` per
axis, or ``g_lo`` with ``p_hi``): so the 8 rolled-out pairs are 8 of the 64 vertices and their
maximum is the maximum over all 64 (``vertex_mode="all"`` rolls out all 64, for checking).

Rotation scaling (static goals). ``S = s R`` with ``s = |d|/|d_d|`` and ``R`` the rotation taking
``d_d`` onto ``d``, and the run starts at rest with ``e(0) = d = s R d_d``. Every RK4 stage is linear
in the state and the input ``S f``, so the whole sampled run is the reproduction toward ``d_d`` (same
tau, same phase) with every state mapped by ``s R``: ``v_k = s R v_k^d`` and likewise ``a_k``, ``j_k``.
``R`` is orthogonal, so ``|v_k| = s |v_k^d|`` with ``s`` a norm of ``d`` over a constant: convex in
``d``, maximal at a corner of ``D``. (A moving goal changes ``R`` along the run: no longer exact.)
The goal filter is constant for a static goal and linear in the goal for diagonal scaling.

Time scale. For a constant ``tau`` the flow is ``s' = F(s)/tau``: the trajectory at ``tau`` is
the one at ``tau_ref`` with time stretched by ``tau/tau_ref``, so ``v_tau(t) = (tau_ref/tau)
v_ref(t tau_ref/tau)`` and ``a`` scales with ``(tau_ref/tau)^2``. Peaks therefore fall as ``tau``
grows and the smallest ``tau`` of the envelope is the worst case (RK4 with step ``dt`` at ``tau``
is RK4 with the finer step ``dt tau_ref/tau`` at ``tau_ref``, which the inter-sample bound covers).
Without adaptation ``tau = kappa tau_d``: the worst case is ``kappa_min``. With adaptation and a
static goal ``tau`` stays at ``tau_a = kappa tau_d max(r_min, |W e|/|W e_d|)`` (with
``tau_reference="initial"``: ``min(1, |W e|/|W e_d|)`` in place of the ratio), which depends on
``d``; the certificate then rolls out the corners at the lower bound ``tau_lb = kappa_min tau_d
max(r_min, min |W e| / |W e_d|)`` (minimum over the envelope, computed in closed form). This
decouples ``d`` from ``tau`` and is conservative: when it fails, a search decides.

Inter-sample bound. Between samples ``k`` and ``k+1`` (``h = dt``, ``t = t_k + s``) two bounds
hold for a vector signal ``y``:

- first order: ``|y'| <= L`` on the interval gives ``|y(t)| <= min(|y_k| + L s, |y_{k+1}| +
  L (h - s)) <= max(|y_k|, |y_{k+1}|) + L h/2``;
- interpolation: with ``l`` the linear interpolant of ``y_k, y_{k+1}``, ``|l(t)| <=
  max(|y_k|, |y_{k+1}|)`` (convexity) and ``|y(t) - l(t)| <= s (h - s)/2 sup|y''| <= h^2/8
  sup|y''|`` (apply the scalar bound to ``u . y`` with ``u`` along ``y - l``).

For the velocity ``y' = a`` and ``y'' = j``, the jerk: the time derivative of the model's
acceleration output along its own dynamics, differentiated symbolically by CasADi. The certified
peak is ``max_k [max(|v_k|, |v_k+1|) + min(h/2 (A_k + h/2 J_k), h^2/8 J_k)]`` with
``A_k = max(|a_k|, |a_k+1|)``, ``J_k = max(|j_k|, |j_k+1|)``. The jerk itself is taken at the
samples, so the term neglected is of order ``h^3`` times the fourth derivative of the position.
Accelerations use the first-order bound with ``L = J_k`` (neglecting ``O(h^2)``). The RK4 local
error (``O(h^5)``) is not bounded: the proof is for the discretised system.

Horizon. Each scenario is rolled out over ``t in [0, horizon * tau]`` (plus the goal's motion
time); after that the forcing term is gated by ``x <= exp(-alpha_x horizon)`` and the
critically damped system only converges. This is an assumption, stated in the certificate.
"""

from __future__ import annotations

from .certificate import FORMAT, LIMIT_NAMES, VERDICTS_THAT_HOLD, VERSION, Certificate
from .certifier import certify
from .inverse import largest_certified_envelope, scaled_envelope, smallest_certified_time_scale
from .probe import probe_function

__all__ = ["Certificate", "certify", "smallest_certified_time_scale", "largest_certified_envelope",
           "scaled_envelope", "probe_function", "LIMIT_NAMES", "VERDICTS_THAT_HOLD", "FORMAT", "VERSION"]
